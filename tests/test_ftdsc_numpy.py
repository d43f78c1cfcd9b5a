"""Two independent implementations of the reconstructed FTDSC baseline must agree:
the CasADi closed loop (``kind = "ftdsc"``) against a plain-numpy RK4 of the
written equations (tests/reference_ftdsc_numpy.py)."""

from __future__ import annotations

import tomllib
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
import reference_ftdsc_numpy as rf
from conftest import PAPER_STUDY

from workbench.model.plant import PLANT_SPECS
from workbench.simulation.rk4 import rk4_step
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import parse_study

TOLERANCE = 1e-9
CONTROL_NAMES = ("uF", "u1", "u2", "u3")

Signals = tuple[Callable[[float], tuple[np.ndarray, np.ndarray]], Callable[[float], np.ndarray]]


def paper_baseline_study(duration: float = 5.0) -> dict[str, Any]:
    """studies/paper.toml with its [baseline] (kind = "ftdsc") as the [controller], shortened."""
    data = tomllib.loads(PAPER_STUDY.read_text())
    data["controller"] = data.pop("baseline")
    assert data["controller"]["kind"] == "ftdsc"
    data["simulation"]["duration"] = duration
    return data


SECOND_STUDY: dict[str, Any] = {
    "name": "ftdsc-agreement-b",
    "simulation": {"duration": 6.0, "dt": 0.001},
    "initial": {"z": 0.4, "zdot": -0.2, "phi": -0.1, "theta": 0.05, "psi": 0.2, "psidot": 0.1, "phidot": -0.05, "xdot": 0.3},
    "reference": {"z": "1 + 0.5*sin(0.4*t)", "phi": "0.05*cos(t)", "theta": "-0.1*sin(0.7*t)", "psi": "0.3*(1 - exp(-t))"},
    "disturbance": {
        "d1": "0.05",
        "d2": "-0.05*sin(t)",
        "d3": "0.2*sin(0.3*t)",
        "d4": "0.3*cos(0.2*t)",
        "d5": "-0.4*sin(0.6*t)",
        "d6": "0.1 + 0.1*cos(t)",
        "dJ1": "0.05*sin(0.4*t)",
        "dJ2": "-0.1*cos(0.3*t)",
        "dJ3": "0.15*sin(0.5*t)",
    },
    "plant": {"m": 1.3, "J2": 1.0, "k3": 0.05, "c": 1.2},
    "controller": {
        "kind": "ftdsc",
        "gains": {
            "l1": 1.5,
            "c1": 0.7,
            "tau1": 0.08,
            "eps": 0.9,
            "omega1": 4.0,
            "l2": [1.2, 0.9, 1.1],
            "c2": [0.85, 0.7, 0.75],
            "tau2": [0.04, 0.06, 0.03],
            "eps2": [3.0, 4.0, 2.0],
            "omega2": [2.5, 3.5, 5.0],
        },
    },
}


def paper_signals() -> Signals:
    """Hand-written numpy twins of studies/paper.toml's [reference] and [disturbance]."""

    def reference(t: float) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array([2.0, 0.1 * np.sin(0.5 * t), 0.1 * np.sin(0.5 * t), 0.1 * np.sin(0.3 * t)]),
            np.array([0.0, 0.05 * np.cos(0.5 * t), 0.05 * np.cos(0.5 * t), 0.03 * np.cos(0.3 * t)]),
        )

    def disturbance(t: float) -> np.ndarray:
        return np.array(
            [
                0,
                0,
                0.1 * np.cos(0.2 * t),
                0.5 * np.sin(0.1 * t),
                0.6 * np.cos(0.5 * t),
                0.2 * np.sin(0.2 * t),
                0.1 * np.cos(0.2 * t),
                0.2 * np.sin(0.3 * t),
                0.2 * np.cos(0.5 * t),
            ]
        )

    return reference, disturbance


def second_signals() -> Signals:
    def reference(t: float) -> tuple[np.ndarray, np.ndarray]:
        return (
            np.array([1 + 0.5 * np.sin(0.4 * t), 0.05 * np.cos(t), -0.1 * np.sin(0.7 * t), 0.3 * (1 - np.exp(-t))]),
            np.array([0.2 * np.cos(0.4 * t), -0.05 * np.sin(t), -0.07 * np.cos(0.7 * t), 0.3 * np.exp(-t)]),
        )

    def disturbance(t: float) -> np.ndarray:
        return np.array(
            [
                0.05,
                -0.05 * np.sin(t),
                0.2 * np.sin(0.3 * t),
                0.3 * np.cos(0.2 * t),
                -0.4 * np.sin(0.6 * t),
                0.1 + 0.1 * np.cos(t),
                0.05 * np.sin(0.4 * t),
                -0.1 * np.cos(0.3 * t),
                0.15 * np.sin(0.5 * t),
            ]
        )

    return reference, disturbance


def _numpy_inputs(exp: Experiment) -> tuple[dict[str, Any], dict[str, float]]:
    values = exp.model.layout.values(exp.p)
    plant = {s.name: values.pop(s.name) for s in PLANT_SPECS}
    gains = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return gains, plant


def _scaled_difference(X: np.ndarray, X_ref: np.ndarray) -> np.ndarray:
    return np.abs(X - X_ref) / np.maximum(1.0, np.abs(X_ref))


def _compare(exp: Experiment, reference, disturbance) -> np.ndarray:
    gains, plant = _numpy_inputs(exp)
    h = exp.simulation.horizon
    assert h.duration >= 5.0 and h.dt == 1e-3
    X_ref = rf.simulate_reference(exp.x0, gains, plant, reference, disturbance, h.duration, h.dt)
    tr = exp.simulation.run(exp.x0, exp.p)
    X = tr.states.T
    assert X.shape == X_ref.shape == (h.steps + 1, rf.N_STATE)
    worst = _scaled_difference(X, X_ref).max()
    assert worst <= TOLERANCE, f"max scaled state difference {worst:.3e}"
    for k in (0, h.steps // 2, h.steps):
        u_ref = rf.controls(tr.t[k], X_ref[k], gains, plant, reference, disturbance)
        u = np.array([tr[n][k] for n in CONTROL_NAMES])
        np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9, err_msg=f"controls at t = {tr.t[k]}")
    return X


def test_state_layout_matches_the_reference():
    exp = build_experiment(parse_study(paper_baseline_study(1.0)))
    names = exp.model.state_names
    assert len(names) == rf.N_STATE
    assert [names[i] for i in rf.Z1_INDEX] == ["Z1hat", "Z3hat[phi]", "Z3hat[theta]", "Z3hat[psi]"]
    assert [names[i] for i in rf.Z2_INDEX] == ["Z2hat", "Z4hat[phi]", "Z4hat[theta]", "Z4hat[psi]"]
    assert [names[i] for i in rf.XF_INDEX] == ["beta_f", "alpha_f[phi]", "alpha_f[theta]", "alpha_f[psi]"]
    assert np.all(exp.x0[rf.N_PLANT :] == 0.0)


def test_paper_baseline_agrees_with_numpy():
    exp = build_experiment(parse_study(paper_baseline_study(5.0)))
    X = _compare(exp, *paper_signals())
    assert np.ptp(X[:, 2]) > 0.5  # the climb happened


@pytest.mark.slow
def test_second_study_agrees_with_numpy():
    exp = build_experiment(parse_study(SECOND_STUDY))
    gains, _ = _numpy_inputs(exp)
    assert len(set(gains["tau2"])) == 3 and len(set(gains["omega2"])) == 3  # per-axis values really differ
    X = _compare(exp, *second_signals())
    assert np.ptp(X[:, 8]) > 0.05


@pytest.mark.slow
def test_one_step_map_agrees_along_the_second_trajectory():
    """Same discrete map at every numpy state (immune to any amplification of round-off)."""
    exp = build_experiment(parse_study(SECOND_STUDY))
    gains, plant = _numpy_inputs(exp)
    h = exp.simulation.horizon
    X_ref = rf.simulate_reference(exp.x0, gains, plant, *second_signals(), h.duration, h.dt)
    step = rk4_step(exp.model.ode, h.dt).map(h.steps)
    X_next = np.asarray(step(X_ref[:-1].T, h.grid[:-1][None, :], exp.p, np.zeros(0))).T
    worst = _scaled_difference(X_next, X_ref[1:]).max()
    assert worst <= 1e-12, f"one-step difference {worst:.3e}"


@pytest.mark.parametrize("field", ["tau2", "omega2", "c2"])
def test_agreement_detects_a_changed_axis_gain(field):
    """The comparison is sensitive: a 1 % change of one axis of one gain on the numpy side breaks it."""
    exp = build_experiment(parse_study(SECOND_STUDY))
    reference, disturbance = second_signals()
    gains, plant = _numpy_inputs(exp)
    gains[field][2] *= 1.01
    X_ref = rf.simulate_reference(exp.x0, gains, plant, reference, disturbance, 1.0, exp.simulation.horizon.dt)
    X = exp.simulation.run(exp.x0, exp.p).states.T[: X_ref.shape[0]]
    assert _scaled_difference(X, X_ref).max() > 1e-6
