"""``montecarlo``: the random disturbances of (68)-(69), seeded, one batched run, mean/std/worst metrics."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.analysis import montecarlo as mc
from workbench.analysis.certificate import RequirementCertificate, certify_runs
from workbench.analysis.discretisation import Estimate, estimate_montecarlo
from workbench.analysis.memory import check_horizon, discretisation_memory
from workbench.provenance import provenance
from workbench.simulation.batch import Progress, default_threads
from workbench.study.build import build_experiment
from workbench.study.discretisation_spec import wanted
from workbench.study.overrides import with_duration
from workbench.study.schema import Study


@dataclass(frozen=True)
class MonteCarloResult:
    """The runs of one controller under seeded random disturbances (and, under flight conditions, plants and noise).

    :attr:`metrics` is the mean, std and worst of Table 1's metrics over the runs that finished;
    :attr:`runs` holds each run and the envelopes of the figures.  :meth:`to_json` is the record of
    ``workbench montecarlo --json``.
    """

    study: Study  # as run: the horizon applied
    controller: str  # the controller kind
    seed: int
    random_inputs: tuple[str, ...]  # the disturbance inputs drawn per run
    runs: mc.MonteCarloRuns
    wall_s: float  # the batched runs, without building
    threads: int
    discretisation: Estimate | None  # None: not asked for, or no run finished

    @property
    def metrics(self) -> dict[str, dict[str, dict[str, float]]]:
        """``{"rmse"|"mae": {channel: {"mean", "std", "worst"}}}`` over the runs that finished."""
        return self.runs.summary()

    @property
    def failed(self) -> list[dict[str, Any]]:
        """The runs that left the domain: run, run seed, draws and ``failure`` (time, reason)."""
        return self.runs.failed

    @property
    def constraint_rates(self) -> tuple[RequirementCertificate, ...]:
        """Each ``[tuning.constraints]`` requirement's passes over the runs (a failed run does not pass)."""
        t = self.study.tuning
        if t is None or not t.constraints or not self.runs.per_run:
            return ()
        return certify_runs(self.runs.per_run, t.constraints).requirements

    def to_json(self) -> dict[str, Any]:
        """The record of ``workbench montecarlo --json``."""
        return {
            "study": self.study.name,
            "controller": self.controller,
            "runs": len(self.runs.per_run),
            "seed": self.seed,
            "random_inputs": list(self.random_inputs),
            "metrics": self.metrics,
            "requirements": self.runs.requirements_summary(),
            "failed": self.failed,
            "constraints": [
                {"name": r.constraint.name, "bound": r.constraint.describe(), "passes": r.passes, "runs": r.draws, "rate": r.rate}
                for r in self.constraint_rates
            ],
            "per_run": self.runs.per_run,
            "timing": {"wall_s": self.wall_s, "threads": self.threads},
            "provenance": provenance(self.study.sha256, gains_file=self.study.gains_file),
            **({} if self.discretisation is None else {"discretisation": self.discretisation.record()}),
        }


def montecarlo(
    study: Study,
    *,
    runs: int | None = None,
    seed: int | None = None,
    baseline: bool = False,
    threads: int | None = None,
    only_seeds: Sequence[int] | None = None,
    discretisation: bool = False,
    duration: float | None = None,
    progress: Progress | None = None,
) -> MonteCarloResult:
    """``runs`` seeded runs (default ``[montecarlo] runs``, seed ``[montecarlo] seed``) on ``duration`` s.

    ``only_seeds``: only the runs with these run seeds (as reported); ``threads``: default all cores;
    ``progress(done, total)`` is called as runs finish; ``discretisation`` as for simulate (on 3 runs).

    >>> from workbench.study.schema import load_study
    >>> result = montecarlo(load_study("paper"), runs=2, seed=0, duration=0.2)
    >>> result.to_json()["runs"], sorted(result.metrics)
    (2, ['mae', 'rmse'])
    """
    study = with_duration(study, duration)
    runs = study.montecarlo.runs if runs is None else runs
    seed = study.montecarlo.seed if seed is None else seed
    role = "baseline" if baseline else "controller"
    check_horizon(study, "montecarlo")
    exp = build_experiment(study, role, montecarlo=True)
    estimate = wanted(discretisation, study.discretisation)
    total = runs if only_seeds is None else len(only_seeds)
    mc.check_draws_memory(exp, total, threads, extra=discretisation_memory(exp) if estimate else 0)
    t0 = time.perf_counter()
    res = mc.run_montecarlo(
        exp,
        runs,
        seed,
        threads=threads,
        progress=progress,
        only_seeds=None if only_seeds is None else np.asarray(only_seeds, dtype=np.uint64),
    )
    wall = time.perf_counter() - t0
    finished = [r["run_seed"] for r in res.per_run if r["metrics"] is not None]
    disc = estimate_montecarlo(study, role, seed, finished, threads=threads) if estimate and finished else None
    return MonteCarloResult(study, exp.kind, seed, tuple(exp.model.scenario.w_names), res, wall, threads or default_threads(), disc)
