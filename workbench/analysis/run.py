"""Run one controller of a study: build, one warm timed evaluation, metrics, domain check."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from workbench.analysis.metrics import metrics_from_errors, tracking_errors
from workbench.errors import DivergenceError
from workbench.simulation.domain import check_domain
from workbench.simulation.result import Trajectory
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import Study


@dataclass(frozen=True)
class RunResult:
    experiment: Experiment
    trajectory: Trajectory
    metrics: dict[str, dict[str, float]]
    build_s: float
    simulate_s: float
    diverged: DivergenceError | None

    def summary(self) -> dict:
        """The JSON record of one controller's run."""
        return {
            "controller": self.experiment.kind,
            "metrics": self.metrics,
            "timing": {"build_s": self.build_s, "simulate_s": self.simulate_s},
            "diverged": None if self.diverged is None else {"time": self.diverged.time, "message": str(self.diverged)},
        }


def run_study(study: Study, role: str = "controller") -> RunResult:
    """Build the ``role`` controller of ``study`` and run it (:func:`run_experiment`)."""
    t0 = time.perf_counter()
    exp = build_experiment(study, role)
    return run_experiment(exp, build_s=time.perf_counter() - t0)


def run_experiment(exp: Experiment, build_s: float = 0.0) -> RunResult:
    """One warm timed evaluation of a built experiment, its Table 1 metrics and its domain check."""
    exp.simulation.run(exp.x0, exp.p, exp.w)  # first evaluation: allocations
    t0 = time.perf_counter()
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    simulate_s = time.perf_counter() - t0
    metrics = metrics_from_errors(np.asarray(tracking_errors(exp.model.signal_names, tr.signals)))
    try:
        check_domain(tr)
        diverged = None
    except DivergenceError as exc:
        diverged = exc
    return RunResult(exp, tr, metrics, build_s, simulate_s, diverged)
