"""Run one controller of a study: build, one warm timed evaluation, metrics, domain check."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from workbench.analysis.metrics import metrics_from_errors, tracking_errors
from workbench.control.registry import is_builtin
from workbench.errors import ControllerError, DivergenceError
from workbench.model.conditions import COMMAND_NAMES
from workbench.model.plant import CONTROL_NAMES
from workbench.simulation.domain import check_domain, first_exit
from workbench.simulation.result import Trajectory
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import Study

LAW_OUTPUTS = frozenset((*CONTROL_NAMES, *COMMAND_NAMES))  # what a law computes: named first when non-finite


@dataclass(frozen=True)
class RunResult:
    experiment: Experiment
    trajectory: Trajectory
    metrics: dict[str, dict[str, float]]
    build_s: float
    simulate_s: float
    diverged: DivergenceError | None

    @property
    def diverged_at(self) -> float | None:
        """Time (s) the run left the domain; its metrics cover [0, that time)."""
        return None if self.diverged is None else self.diverged.time

    def summary(self) -> dict:
        """The JSON record of one controller's run."""
        return {
            "controller": self.experiment.kind,
            "metrics": self.metrics,
            "timing": {"build_s": self.build_s, "simulate_s": self.simulate_s},
            "diverged": None
            if self.diverged is None
            else {"time": self.diverged.time, "message": str(self.diverged), "metrics_over_s": [0.0, self.diverged.time]},
        }


def run_study(study: Study, role: str = "controller") -> RunResult:
    """Build and run one controller of ``study``; a run that leaves the domain has its metrics over the
    grid points before it left (``diverged`` says when).  Example: ``run_study(study).metrics["rmse"]["z"]``."""
    t0 = time.perf_counter()
    exp = build_experiment(study, role)
    return run_experiment(exp, build_s=time.perf_counter() - t0)


def run_experiment(exp: Experiment, build_s: float = 0.0) -> RunResult:
    """One warm timed evaluation of a built experiment, its Table 1 metrics and its domain check."""
    exp.simulation.run(exp.x0, exp.p, exp.w)  # first evaluation: allocations
    t0 = time.perf_counter()
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    simulate_s = time.perf_counter() - t0
    errors = np.asarray(tracking_errors(exp.model.signal_names, tr.signals))
    exit_k = first_exit(tr)
    metrics = metrics_from_errors(errors if exit_k is None else errors[:, : max(exit_k, 1)])
    try:
        check_domain(tr)
        diverged = None
    except DivergenceError as exc:
        fault = plugin_fault(exp, tr, exp.p, exp.w)
        if fault is not None:
            raise fault from exc
        diverged = exc
    return RunResult(exp, tr, metrics, build_s, simulate_s, diverged)


def plugin_fault(exp: Experiment, tr: Trajectory, p: np.ndarray, w: np.ndarray) -> ControllerError | None:
    """A plug-in law's fault in a run ``tr`` (of ``p``, ``w``) that left the domain: the first signal the
    loop made non-finite while every state was finite and inside the domain, at a grid point (any loop)
    or inside the RK4 step before the exit (the idealised loop); None for a built-in law, a run that
    stayed in the domain, or one that diverged.  Example: ``plugin_fault(exp, tr, exp.p, exp.w)``
    may be ``ControllerError("mine", "the law's signal u1 is nan at t = 0.5 s, ...")``."""
    k = first_exit(tr)
    if not k or is_builtin(exp.kind):  # None: never left; 0: left from the start, no finite state to blame
        return None
    j = k - 1  # the last grid point inside the domain (first_exit), every state finite there
    y = tr.signals[:, j]
    bad = [int(i) for i in np.flatnonzero(~np.isfinite(y))]
    fault: tuple[str, float, float] | None = None
    if bad:
        first = min(bad, key=lambda i: tr.signal_names[i] not in LAW_OUTPUTS)  # the law's own output first
        fault = (tr.signal_names[first], float(y[first]), float(tr.t[j]))
    else:
        fault = exp.model.law_fault(float(tr.t[j]), exp.simulation.horizon.dt, tr.states[:, j], p, w)
    if fault is None:
        return None
    name, value, at = fault
    return ControllerError(exp.kind, f"the law's signal {name} is {value} at t = {at:.4g} s, with every state finite and inside the domain")


def replayed_fault(exp: Experiment, p: np.ndarray, w: np.ndarray, V: np.ndarray | None = None) -> ControllerError | None:
    """:func:`plugin_fault` of the run ``(p, w, V)`` simulated alone: what a batch that saw the run turn
    non-finite asks before it records a failed run (None at once for a built-in law)."""
    if is_builtin(exp.kind):
        return None
    return plugin_fault(exp, exp.simulation.run(exp.x0, p, w, V=V), p, w)
