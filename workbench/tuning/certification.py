"""Gains on held-out draws: the runs of a certificate and its result, for ``certify``, ``tune`` and ``reproduce``.

The draws are Monte Carlo runs of the study as tuned (its ``[tuning.*]`` flight conditions merged):
each run draws its disturbances, plant and noise from a run seed that is neither one of the
tuning's robust draws nor one of its held-out comparison draws.  Reference: docs/certification.md.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.analysis.certificate import DEFAULT_CONFIDENCE, DEFAULT_DRAWS, Certificate, certify_runs, held_out_seeds
from workbench.analysis.montecarlo import MonteCarloRuns, run_montecarlo, run_seeds
from workbench.model.plant import TRACKED
from workbench.provenance import provenance
from workbench.simulation.batch import Progress, default_threads
from workbench.simulation.result import Trajectory
from workbench.study.build import Experiment
from workbench.study.flight import conditions_toml
from workbench.study.schema import Study
from workbench.study.tuning_spec import TuningSpec
from workbench.tuning.report import HOLDOUT_SEED_OFFSET


@dataclass(frozen=True)
class CertifyResult:
    """The certificate of one gain set, with the runs behind it (for the figures).

    :attr:`certificate` holds the verdict; :meth:`to_json` is ``certify --json`` and the ``certificate``
    entry of ``tune``'s ``result.json``.
    """

    study: Study  # as certified: the tuning conditions merged, the gains applied
    certificate: Certificate
    runs: MonteCarloRuns
    nominal: Trajectory  # the nominal plant and noise under the same conditions
    wall_s: float
    threads: int

    @property
    def rotor_limits(self) -> tuple[float, float] | None:
        """(T_min, T_max) in N of the conditions certified under (None: no rotor limits)."""
        a = None if self.study.conditions is None else self.study.conditions.actuators
        return None if a is None else (a.T_min, a.T_max)

    def to_json(self) -> dict[str, Any]:
        """The record of ``certify --json``: the study, the conditions, :meth:`certificate_json`, timing, provenance."""
        return {
            "study": self.study.name,
            "gains_file": self.study.gains_file,
            "conditions": None if self.study.conditions is None else conditions_toml(self.study.conditions),
            **self.certificate_json(),
            "timing": {"wall_s": self.wall_s, "threads": self.threads},
            "provenance": provenance(self.study.sha256, seed=self.certificate.seed, gains_file=self.study.gains_file),
        }

    @property
    def sum_rmse(self) -> float:
        """Table 1's RMSE summed over z (m) and the angles (deg), mean over the draws that finished."""
        summary = self.runs.summary()["rmse"]
        return float(sum(summary[c]["mean"] for c in TRACKED))

    def certificate_json(self) -> dict[str, Any]:
        """The certificate (``Certificate.record``), the Table-1 metrics over the draws, and each draw's
        run seed and constrained values."""
        names = [r.constraint.name for r in self.certificate.requirements]
        return {
            **self.certificate.record(),
            "metrics": self.runs.summary(),
            "sum_rmse_mean": self.sum_rmse,
            "per_run": [
                {
                    "run_seed": r["run_seed"],
                    "requirements": None if r["requirements"] is None else {n: r["requirements"].get(n) for n in names},
                    **({"failure": r["failure"]} if "failure" in r else {}),
                }
                for r in self.runs.per_run
            ],
        }


def tuning_seeds(spec: TuningSpec) -> np.ndarray:
    """The run seeds the tuning itself used: its robust draws and its held-out comparison draws."""
    robust = run_seeds(spec.seed, spec.robust.draws) if spec.robust is not None else np.zeros(0, dtype=np.uint64)
    holdout = run_seeds(spec.seed + HOLDOUT_SEED_OFFSET, spec.holdout) if spec.holdout else np.zeros(0, dtype=np.uint64)
    return np.concatenate([robust, holdout])


def certify_experiment(
    mc: Experiment,
    nominal: Experiment,
    spec: TuningSpec,
    p: np.ndarray,
    *,
    draws: int = DEFAULT_DRAWS,
    probability: float | None = None,
    confidence: float = DEFAULT_CONFIDENCE,
    threads: int | None = None,
    progress: Progress | None = None,
) -> CertifyResult:
    """The certificate of the parameters ``p`` on ``draws`` held-out runs of ``mc`` (a Monte Carlo experiment
    of the study as tuned), against ``spec.constraints``; ``nominal``: the same study without random draws."""
    seeds = held_out_seeds(spec.seed, draws, exclude=tuning_seeds(spec))
    exp = dataclasses.replace(mc, p=np.asarray(p, dtype=float))
    t0 = time.perf_counter()
    runs = run_montecarlo(exp, draws, spec.seed, threads=threads, progress=progress, only_seeds=seeds)
    wall = time.perf_counter() - t0
    cert = certify_runs(runs.per_run, spec.constraints, confidence=confidence, probability=probability, seed=spec.seed)
    trajectory = nominal.simulation.run(nominal.x0, np.asarray(p, dtype=float), nominal.w)
    return CertifyResult(exp.study, cert, runs, trajectory, wall, threads or default_threads())
