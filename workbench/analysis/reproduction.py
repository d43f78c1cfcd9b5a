"""The finished result of ``workbench reproduce``: frozen records, what the report renders.

The pipeline that fills them is :mod:`workbench.application.reproduce`; the page that renders
them is :mod:`workbench.reports.paper_report`.  The records sit here, below both, so that the
presentation layer reads a result without importing the layer that runs it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

from workbench.analysis.comparison import run_keys
from workbench.analysis.discretisation import Estimate
from workbench.analysis.filter_sweep import FilterSweep
from workbench.analysis.flight_check import GainSetUnderConditions
from workbench.analysis.montecarlo import MonteCarloResult
from workbench.analysis.requirements import of_run, values
from workbench.analysis.run import RunResult
from workbench.study.schema import Study

SWEEP_TOLERANCE = 0.05  # m: "converged" if max |e_z| after the transient is below this
TIMINGS_FILE = "timings.json"  # beside the report, not committed (.gitignore): it changes with every run


class ChecksRun(Protocol):
    """What the report needs of the derivation checks' run (:class:`workbench.checks.ReportedRun`)."""

    @property
    def page(self) -> Path: ...

    def summary(self) -> str: ...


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
    montecarlo: dict[str, MonteCarloResult]  # gain-set label -> result
    sweep: FilterSweep | None  # None: the controller has no (lambda1, lambda2) filter
    checks: ChecksRun | None
    timings: dict[str, float]
    seed: int
    montecarlo_discretisation: dict[str, Estimate] = field(default_factory=dict)  # gain-set label -> estimate
    flight: tuple[GainSetUnderConditions, ...] = ()  # the gain sets under flight conditions
    flight_notes: tuple[str, ...] = ()  # why a gain set is missing from them


def requirement_values(gs: GainSet) -> dict[str, dict[str, float | None]]:
    """Run key -> every requirement of that run (nominal scenario), the values ``simulate --json`` reports.

    >>> requirement_values(reproduction.gain_sets[0])["ntsm-dsc"]["peak.uF"]  # doctest: +SKIP
    13.96...
    """
    return {k: values(of_run(r.experiment, r.trajectory.t, r.trajectory)) for k, r in gs.runs.items()}
