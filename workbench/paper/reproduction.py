"""The finished result of ``workbench reproduce``: frozen records, what the report renders.

:mod:`workbench.paper.reproduce` fills them, :mod:`workbench.paper.report` renders them and
:mod:`workbench.paper.records` writes their JSON.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from workbench.analysis.comparison import run_keys
from workbench.analysis.discretisation import Estimate
from workbench.analysis.montecarlo import MonteCarloRuns
from workbench.analysis.requirements import of_run, values
from workbench.analysis.run import RunResult
from workbench.paper.checks import ReportedRun
from workbench.paper.filter_sweep import FilterSweep
from workbench.paper.flight_conditions import GainSetUnderConditions
from workbench.study.schema import Study

SWEEP_TOLERANCE = 0.05  # m: "converged" if max |e_z| after the transient is below this
RESULTS_FILE = "results.json"  # every number of the report, committed: the same on every machine
TIMINGS_FILE = "timings.json"  # beside the report, not committed (.gitignore): it changes with every run


@dataclass(frozen=True)
class GainSet:
    """One gain set's comparison: its study, the runs by kind, the residuals and the discretisation errors."""

    label: str
    study: Study
    runs: dict[str, RunResult]
    residuals: dict[str, dict[str, float]]  # kind -> channel -> max |e| after the transient
    discretisation: dict[str, Estimate] = field(default_factory=dict)  # kind -> error estimate of its metrics

    @property
    def controller_run(self) -> RunResult:
        """The run of the study's [controller] (the first key of :func:`run_keys`)."""
        return self.runs[run_keys(self.study)[0]]


@dataclass(frozen=True)
class Reproduction:
    """Everything ``workbench reproduce`` computed, in the folder ``out`` it reports into."""

    out: Path
    gain_sets: tuple[GainSet, ...]
    montecarlo: dict[str, MonteCarloRuns]  # gain-set label -> result
    sweep: FilterSweep | None  # None: the controller has no (lambda1, lambda2) filter
    checks: ReportedRun | None  # None: run without the derivation checks
    timings: dict[str, float]
    seed: int
    montecarlo_discretisation: dict[str, Estimate] = field(default_factory=dict)  # gain-set label -> estimate
    flight: tuple[GainSetUnderConditions, ...] = ()  # the gain sets under flight conditions
    flight_notes: tuple[str, ...] = ()  # why a gain set is missing from them
    gains_file: str | None = None  # the second gain set's file as given (--gains), None without one


def requirement_values(gs: GainSet) -> dict[str, dict[str, float | None]]:
    """Run key -> every requirement of that run (nominal scenario), the values ``simulate --json`` reports."""
    return {k: values(of_run(r.experiment, r.trajectory.t, r.trajectory)) for k, r in gs.runs.items()}
