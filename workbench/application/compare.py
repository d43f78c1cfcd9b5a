"""``compare``: the ``[controller]`` and the ``[baseline]`` of a study on the same scenario, beside Table 1."""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

from workbench.analysis import comparison
from workbench.analysis.memory import check_horizon, check_simulate
from workbench.analysis.requirements import notes, values
from workbench.analysis.run import run_experiment
from workbench.application.simulate import SimulationResult, simulation_result
from workbench.paper.numbers import TABLE1
from workbench.study.build import build_experiment
from workbench.study.discretisation_spec import wanted
from workbench.study.overrides import with_duration
from workbench.study.schema import Study


@dataclass(frozen=True)
class ComparisonResult(Mapping[str, SimulationResult]):
    """Both runs by key (the controller kinds; the baseline's suffixed when both are one kind).

    ``result["ftdsc"].metrics``, ``for key, run in result.items()``; :meth:`to_json` is the record of
    ``workbench compare --json`` (with Table 1 of the paper and our ratios to it).
    """

    study: Study  # as run: the horizon applied
    runs: Mapping[str, SimulationResult]

    def __getitem__(self, key: str) -> SimulationResult:
        return self.runs[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.runs)

    def __len__(self) -> int:
        return len(self.runs)

    def to_json(self) -> dict[str, Any]:
        """The record of ``workbench compare --json``."""
        record = comparison.compare_record(self.study, {k: r.run for k, r in self.runs.items()}, TABLE1)
        record["requirements"] = {k: values(r.requirements) for k, r in self.runs.items()}
        record["requirement_notes"] = {k: notes(r.requirements) for k, r in self.runs.items()}
        estimates = {k: r.discretisation.record() for k, r in self.runs.items() if r.discretisation is not None}
        if estimates:
            record["discretisation"] = estimates
        return record


def compare(study: Study, *, discretisation: bool = False, duration: float | None = None) -> ComparisonResult:
    """Run both controllers of ``study`` on ``duration`` s (default: its own); ``discretisation`` as for simulate.

    >>> from workbench.study.schema import load_study
    >>> result = compare(load_study("paper"), duration=0.2)
    >>> list(result), sorted(result.to_json()["ratio"])
    (['ntsm-dsc', 'ftdsc'], ['ftdsc', 'ntsm-dsc'])
    """
    study = with_duration(study, duration)
    check_horizon(study, "compare", experiments=2)
    built = {}
    for key, role in zip(comparison.run_keys(study), ("controller", "baseline")):
        t0 = time.perf_counter()
        built[key] = (build_experiment(study, role), time.perf_counter() - t0)
    check_simulate([exp for exp, _ in built.values()], wanted(discretisation, study.discretisation), command="compare")
    runs = {key: run_experiment(exp, build_s) for key, (exp, build_s) in built.items()}
    return ComparisonResult(study, {key: simulation_result(study, run, discretisation) for key, run in runs.items()})
