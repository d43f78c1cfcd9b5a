"""Shared, lazily built inputs of one run of the checks (no module-level caches)."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

from workbench.model.parameters import axis_value, scalar
from workbench.paper.checks.loop import LoopModel
from workbench.resources import resolve_study
from workbench.simulation.result import Trajectory
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import load_study

PAPER_STUDY = Path("paper")  # the shipped study of that name (workbench.resources)


def default_study() -> Path:
    """The shipped ``paper`` study (package data), wherever the working directory is."""
    return resolve_study(PAPER_STUDY)


@dataclass(frozen=True)
class PaperRun:
    """The §4.1 scenario simulated once: the experiment (gains in ``p``) and its trajectory."""

    experiment: Experiment
    trajectory: Trajectory

    def gain(self, name: str) -> float | tuple[float, float, float]:
        return self.experiment.model.layout.values(self.experiment.p)[name]

    def scalar_gain(self, name: str) -> float:
        """A scalar entry of the run's ``p``."""
        return scalar(self.gain(name))

    def axis_gain(self, name: str, i: int) -> float:
        """Axis ``i`` of a per-axis entry of the run's ``p``."""
        return axis_value(self.gain(name), i)


@dataclass(frozen=True)
class Resources:
    """What checks share: the symbolic loop model and the paper run, each built on first use."""

    study_path: Path = field(default_factory=default_study)

    @cached_property
    def loop(self) -> LoopModel:
        return LoopModel()

    @cached_property
    def paper_run(self) -> PaperRun:
        exp = build_experiment(load_study(self.study_path))
        return PaperRun(exp, exp.simulation.run(exp.x0, exp.p, exp.w))
