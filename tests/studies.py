"""The small tuning studies the tuning tests share: one scenario, each test's own [tuning] section.

A 2 s altitude step with a tilted start and a rolling reference, the paper's controller: short enough
for a test, long enough that the gains matter.  :func:`tuning_study` writes the TOML text;
:func:`tuning_parts` builds what a search needs from a parsed study.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass

from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import Study, parse_study
from workbench.tuning.objective import CostModel
from workbench.tuning.space import SearchSpace

SCENARIO = """[simulation]
duration = 2.0
dt = 0.001
[initial]
theta = 0.2
[reference]
z = "1"
phi = "0.1*sin(0.5*t)"
[controller]
kind = "ntsm-dsc"
"""


def tuning_study(name: str, tuning: str, gains: str) -> str:
    """The TOML text of a study named ``name`` on :data:`SCENARIO` with ``[tuning]`` and ``[tuning.gains]``.

    >>> tuning_study("t", "trials = 2\\n", "L1 = { low = 0.5, high = 3.0 }\\n").splitlines()[-2:]
    ['[tuning.gains]', 'L1 = { low = 0.5, high = 3.0 }']
    """
    return f'name = "{name}"\n{SCENARIO}[tuning]\n{tuning}[tuning.gains]\n{gains}'


@dataclass(frozen=True)
class TuningParts:
    """A parsed study's experiment, search space and compiled cost (nominal scenario, one draw)."""

    study: Study
    exp: Experiment
    space: SearchSpace
    cost: CostModel


def tuning_parts(text: str) -> TuningParts:
    """Parse ``text`` and build the experiment, the search space over its [tuning.gains] and the cost."""
    study = parse_study(tomllib.loads(text))
    exp = build_experiment(study)
    space = SearchSpace.build(study.tuning.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))
    return TuningParts(study, exp, space, CostModel(exp, study.tuning, exp.w[:, None]))


# A one-trial tune of a 0.2 s step: for the tests of the tune command itself (storage, folders, faults).
TINY_TUNE = """
name = {name!r}
[simulation]
duration = 0.2
dt = 0.001
[reference]
z = "1"
[controller]
kind = "ntsm-dsc"
[tuning]
trials = 1
seed = 3
refine = false
holdout = 0
[tuning.gains]
eps = {{ low = 0.1, high = 5.0, log = true }}
"""
