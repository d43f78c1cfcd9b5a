"""``simulate``: one controller of a study, its Table 1 metrics, requirements and discretisation error."""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.analysis.discretisation import Estimate, estimate_study
from workbench.analysis.memory import check_horizon, check_simulate
from workbench.analysis.requirements import Requirement, notes, of_run, values
from workbench.analysis.run import RunResult, run_experiment
from workbench.errors import DivergenceError
from workbench.provenance import provenance
from workbench.simulation.result import Trajectory
from workbench.study.build import build_experiment
from workbench.study.discretisation_spec import wanted
from workbench.study.overrides import with_duration
from workbench.study.schema import Study


@dataclass(frozen=True)
class SimulationResult:
    """One simulated run: every named state and signal as a numpy array over :attr:`t`.

    ``result["z"]`` (m), ``result["phi"]`` (rad), ``result["uF"]`` (N) …; :attr:`names` lists them.
    :attr:`metrics` is Table 1's ``{"mae"|"rmse": {channel: value}}``, z in m and the angles in deg.
    :meth:`to_json` is the record of ``workbench simulate --json``.
    """

    study: Study  # as run: the horizon applied
    run: RunResult
    requirements: Mapping[str, Requirement]
    discretisation: Estimate | None  # None: not asked for, or the run diverged

    def __getitem__(self, name: str) -> np.ndarray:
        return self.run.trajectory[name]

    @property
    def t(self) -> np.ndarray:
        """The time grid (s), ``k dt`` for ``k = 0..N``."""
        return self.run.trajectory.t

    @property
    def names(self) -> tuple[str, ...]:
        """Every name ``result[...]`` accepts."""
        return self.run.trajectory.names

    @property
    def metrics(self) -> dict[str, dict[str, float]]:
        """Table 1's MAE and RMSE per channel (z m; phi, theta, psi deg)."""
        return self.run.metrics

    @property
    def kind(self) -> str:
        """The controller kind that ran."""
        return self.run.experiment.kind

    @property
    def trajectory(self) -> Trajectory:
        """The underlying trajectory (``.write("run.csv")`` exports it)."""
        return self.run.trajectory

    @property
    def diverged(self) -> DivergenceError | None:
        """Why the run left the model's domain, or None."""
        return self.run.diverged

    def to_json(self) -> dict[str, Any]:
        """The record of ``workbench simulate --json``."""
        record = {
            "study": self.study.name,
            **self.run.summary(),
            "requirements": values(self.requirements),
            "requirement_notes": notes(self.requirements),
            "provenance": provenance(self.study.sha256),
        }
        if self.discretisation is not None:
            record["discretisation"] = self.discretisation.record()
        return record


def simulate(study: Study, *, baseline: bool = False, discretisation: bool = False, duration: float | None = None) -> SimulationResult:
    """Build and run the ``[controller]`` (or ``[baseline]``) of ``study`` on ``duration`` s (default: its own).

    ``discretisation``: also estimate the error of the metrics (as the study's ``[discretisation] check``).

    >>> from workbench.study.schema import load_study
    >>> result = simulate(load_study("paper"), duration=0.2)
    >>> float(result.t[-1]), result.to_json()["controller"]
    (0.2, 'ntsm-dsc')
    """
    study = with_duration(study, duration)
    check_horizon(study, "simulate")
    t0 = time.perf_counter()
    exp = build_experiment(study, "baseline" if baseline else "controller")
    build_s = time.perf_counter() - t0
    check_simulate([exp], wanted(discretisation, study.discretisation))
    return simulation_result(study, run_experiment(exp, build_s), discretisation)


def simulation_result(study: Study, run: RunResult, discretisation: bool = False) -> SimulationResult:
    """The result of a finished ``run`` of ``study``: its requirements and, if asked, its discretisation error."""
    estimate = wanted(discretisation, study.discretisation) and run.diverged is None
    return SimulationResult(
        study,
        run,
        of_run(run.experiment, run.trajectory.t, run.trajectory),
        estimate_study(study, run.experiment.role, run.metrics) if estimate else None,
    )
