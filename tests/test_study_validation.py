"""Every validation rule of the study contract has a failing example with its message."""

from __future__ import annotations

import pytest
from conftest import PAPER_STUDY

from workbench.study.build import build_experiment
from workbench.study.schema import StudyError, load_study

BASE = """
[simulation]
duration = 0.01
dt = 0.001
[controller]
kind = "ntsm-dsc"
"""


def _with(extra: str = "", base: str = BASE) -> str:
    return base + extra


CASES = [
    # (study text, field named, rule fragment)
    ("", "", "empty study"),
    ("[simulation\nduration = 1", "", "malformed TOML"),
    (_with("[tuning2]\nx = 1\n"), "tuning2", "unknown section"),
    (_with("[refrence]\nz = '1'\n"), "refrence", "did you mean 'reference'"),
    ('[controller]\nkind = "ntsm-dsc"\n', "simulation", "missing section"),
    ("[simulation]\nduration = 1.0\ndt = 0.001\n", "controller", "missing section"),
    ("[simulation]\nduration = 1.0\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.dt", "required"),
    ("[simulation]\nduration = 1.0\ndt = 0.0\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.dt", "0 < dt"),
    ("[simulation]\nduration = 1.0\ndt = -1e-3\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.dt", "0 < dt"),
    ("[simulation]\nduration = 10.0\ndt = 0.5\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.dt", "dt <= 0.1"),
    ("[simulation]\nduration = 1.0005\ndt = 0.001\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.duration", "whole multiple"),
    ("[simulation]\nduration = -1.0\ndt = 0.001\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.duration", "> 0"),
    ("[simulation]\nduration = '1'\ndt = 0.001\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.duration", "finite number"),
    ("[simulation]\nduration = 1.0\ndt = 0.001\nsteps = 3\n[controller]\nkind = 'ntsm-dsc'\n", "simulation.steps", "unknown field"),
    ("[simulation]\nduration = 1.0\ndt = 0.001\n[controller]\nkind = 'ntsm-dcs'\n", "controller.kind", "did you mean 'ntsm-dsc'"),
    ("[simulation]\nduration = 1.0\ndt = 0.001\n[controller]\n", "controller.kind", "required string"),
    (_with("[initial]\nzz = 1.0\n"), "initial.zz", "did you mean 'z'"),
    (_with("[initial]\nz = 'high'\n"), "initial.z", "finite number"),
    (_with("[reference]\nx = '1'\n"), "reference.x", "unknown field"),
    (_with("[reference]\nz = true\n"), "reference.z", "expression string"),
    (_with("[reference]\nz = \"__import__('os')\"\n"), "reference.z", "not allowed"),
    (_with("[reference]\nphi = 'sine(t)'\n"), "reference.phi", "did you mean 'sin'"),
    (_with("[disturbance]\nd3 = 'cos(tt)'\n"), "disturbance.d3", "did you mean 't'"),
    (_with("[disturbance]\nd7 = '1'\n"), "disturbance.d7", "unknown field"),
    (_with("[plant]\nmass = 1.0\n"), "plant.mass", "unknown name"),
    (_with("[plant]\nm = -1.0\n"), "plant.m", "0 < m"),
    (_with("[plant]\nk3 = -0.1\n"), "plant.k3", "0 <= k3"),
    (_with("\n[controller.gains]\nlamda1 = 1.0\n"), "controller.gains.lamda1", "did you mean 'lambda1'"),
    (_with("\n[controller.gains]\nm = 1.0\n"), "controller.gains.m", "unknown name"),
    (_with("\n[controller.gains]\nb1 = 1.2\n"), "controller.gains.b1", "0 < b1 < 1"),
    (_with("\n[controller.gains]\nc1 = 0.0\n"), "controller.gains.c1", "0 < c1 < 1"),
    (_with("\n[controller.gains]\np1 = 0.4\n"), "controller.gains.p1", "0.5 <= p1 < 1"),
    (_with("\n[controller.gains]\np3 = [0.6, 1.0, 0.6]\n"), "controller.gains.p3", "p3[theta] = 1"),
    (_with("\n[controller.gains]\neps = 0.0\n"), "controller.gains.eps", "0 < eps"),
    (_with("\n[controller.gains]\nL2 = 0.3\n"), "controller.gains.L2", "L1^2 >= 4*L2"),
    (_with("\n[controller.gains]\nL4 = [0.2, 0.25, 0.2]\n"), "controller.gains.L4", "L3^2 > 4*L4"),
    (_with("\n[controller.gains]\nc2 = [0.9, 0.9]\n"), "controller.gains.c2", "list of 3 numbers"),
    (_with("\n[controller.gains]\nc1 = [0.9, 0.9, 0.9]\n"), "controller.gains.c1", "scalar"),
    (_with("\n[controller.gains]\neps = 'big'\n"), "controller.gains.eps", "must be a number"),
    (_with("\n[controller.gains]\neps = nan\n"), "controller.gains.eps", "violates"),
    ("name = 3\n" + BASE, "name", "must be a string"),
]


@pytest.mark.parametrize("text, field, rule", CASES, ids=[c[1] or c[2] for c in CASES])
def test_bad_study_is_refused_with_file_field_and_rule(text, field, rule, write_study):
    path = write_study(text)
    with pytest.raises(StudyError) as info:
        build_experiment(load_study(path))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(str(path))
    assert info.value.field == field
    assert rule in message, message


def test_missing_file(tmp_path):
    with pytest.raises(StudyError, match="file not found"):
        load_study(tmp_path / "nope.toml")


def test_equality_boundary_of_22_is_admissible(write_study):
    """(22) uses >=: L1^2 = 4 L2 is allowed, (58) uses > and refuses equality."""
    build_experiment(load_study(write_study(_with("\n[controller.gains]\nL1 = 1.0\nL2 = 0.25\n"))))
    with pytest.raises(StudyError, match="L3\\^2 > 4\\*L4"):
        build_experiment(load_study(write_study(_with("\n[controller.gains]\nL3 = 1.0\nL4 = 0.25\n"))))


def test_paper_study_is_valid_and_states_its_choices():
    study = load_study(PAPER_STUDY)
    assert study.name == "paper-4.1"
    text = PAPER_STUDY.read_text()
    for open_value in ("L3", "L4", "l2", "lambda3", "lambda4", "p3", "m2", "n2"):
        assert f"\n{open_value} =" in text
    assert text.count("[chosen]") >= 6


def test_defaults_follow_section_4_1():
    exp = build_experiment(load_study(PAPER_STUDY))
    defaults = exp.model.layout.vector()
    assert (defaults == exp.p).all()  # the study restates the documented defaults
    values = exp.model.layout.values(exp.p)
    assert values["r3"] == (2.0, 1.0, 0.6) and values["eps2"] == (2.0, 5.0, 1.0) and values["m"] == 1.1
