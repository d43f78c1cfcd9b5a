"""Two independent implementations must agree: the CasADi closed loop against a
plain-numpy RK4 of the paper's printed formulas (tests/reference_numpy.py,
with the two-branch closed forms of f2 (17), (38), (53), (66))."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import reference_numpy as ref
from conftest import PAPER_STUDY, shortened

from workbench.model.conditions import FlightConditions, Sampling
from workbench.model.plant import PLANT_SPECS, STATE_NAMES
from workbench.simulation.rk4 import rk4_step
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

TOLERANCE = 1e-9

SECOND_STUDY = """
name = "agreement-b"
[simulation]
duration = 6.0
dt = 0.001
[initial]
z = 0.4
zdot = -0.2
phi = -0.1
theta = 0.05
psi = 0.2
psidot = 0.1
xdot = 0.3
[reference]
z = "1 + 0.5*sin(0.4*t)"
phi = "0.05*cos(t)"
theta = "-0.1*sin(0.7*t)"
psi = "0.3*(1 - exp(-t))"
[disturbance]
d1 = "0.05"
d2 = "-0.05*sin(t)"
d3 = "0.2*sin(0.3*t)"
d4 = "0.3*cos(0.2*t)"
d5 = "-0.4*sin(0.6*t)"
d6 = "0.1 + 0.1*cos(t)"
dJ1 = "0.05*sin(0.4*t)"
dJ2 = "-0.1*cos(0.3*t)"
dJ3 = "0.15*sin(0.5*t)"
[plant]
m = 1.3
J2 = 1.0
k3 = 0.05
[controller]
kind = "ntsm-dsc"
[controller.gains]
zeta = 0.01
rho = 0.02
L1 = 3.0
L2 = 1.5
lambda1 = 4.0
lambda2 = 3.0
p1 = 0.7
c1 = 0.75
r3 = [1.5, 0.8, 1.0]
r4 = [0.1, 0.3, 0.2]
b3 = [0.7, 0.8, 0.9]
L3 = [2.0, 1.5, 1.8]
L4 = [0.5, 0.4, 0.6]
l2 = [1.2, 0.9, 1.1]
c2 = [0.85, 0.7, 0.75]
lambda3 = [3.0, 2.5, 4.0]
lambda4 = [2.0, 1.5, 3.0]
p3 = [0.7, 0.6, 0.8]
eps2 = [3.0, 4.0, 2.0]
m2 = [0.2, 0.1, 0.3]
n2 = [0.1, 0.2, 0.15]
"""


def paper_signals():
    """Hand-written numpy twins of studies/paper.toml's [reference] and [disturbance]."""

    def reference(t):
        return (
            np.array([2.0, 0.1 * np.sin(0.5 * t), 0.1 * np.sin(0.5 * t), 0.1 * np.sin(0.3 * t)]),
            np.array([0.0, 0.05 * np.cos(0.5 * t), 0.05 * np.cos(0.5 * t), 0.03 * np.cos(0.3 * t)]),
        )

    def disturbance(t):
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


def second_signals():
    def reference(t):
        return (
            np.array([1 + 0.5 * np.sin(0.4 * t), 0.05 * np.cos(t), -0.1 * np.sin(0.7 * t), 0.3 * (1 - np.exp(-t))]),
            np.array([0.2 * np.cos(0.4 * t), -0.05 * np.sin(t), -0.07 * np.cos(0.7 * t), 0.3 * np.exp(-t)]),
        )

    def disturbance(t):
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


def _numpy_inputs(exp):
    values = exp.model.layout.values(exp.p)
    plant = {s.name: values.pop(s.name) for s in PLANT_SPECS}
    gains = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return gains, plant


def _scaled_difference(X, X_ref):
    return np.abs(X - X_ref) / np.maximum(1.0, np.abs(X_ref))


def _compare(exp, reference, disturbance):
    gains, plant = _numpy_inputs(exp)
    h = exp.simulation.horizon
    X_ref = ref.simulate_reference(exp.x0, gains, plant, reference, disturbance, h.duration, h.dt)
    tr = exp.simulation.run(exp.x0, exp.p)
    X = tr.states.T
    assert X.shape == X_ref.shape
    worst = _scaled_difference(X, X_ref).max()
    assert worst <= TOLERANCE, f"max scaled state difference {worst:.3e}"
    k = h.steps // 2
    u_ref = ref.controls(tr.t[k], X_ref[k], gains, plant, reference, disturbance)
    u = np.array([tr[n][k] for n in ("uF", "u1", "u2", "u3")])
    np.testing.assert_allclose(u, u_ref, rtol=1e-9, atol=1e-9)
    return X


def test_paper_study_agrees_with_numpy():
    """2 s: up to the point where the phi filter error reaches its finite-time sliding
    regime (t ~ 2.0 s), after which round-off is amplified (see the next test)."""
    exp = build_experiment(shortened(load_study(PAPER_STUDY), 2.0))
    X = _compare(exp, *paper_signals())
    assert np.ptp(X[:, 2]) > 0.5  # the run actually moved


@pytest.mark.slow
def test_second_study_agrees_with_numpy(write_study):
    exp = build_experiment(load_study(write_study(SECOND_STUDY)))
    X = _compare(exp, *second_signals())
    assert np.ptp(X[:, 8]) > 0.05


@pytest.mark.slow
def test_one_step_map_agrees_along_the_paper_trajectory():
    """Same discrete map everywhere: our RK4 step from every numpy state x_k gives the
    numpy x_{k+1}.  Immune to the amplification of round-off that whole-trajectory
    comparisons suffer once sig^{2p-1} (unbounded slope at 0) is in its sliding regime."""
    exp = build_experiment(shortened(load_study(PAPER_STUDY), 5.0))
    gains, plant = _numpy_inputs(exp)
    h = exp.simulation.horizon
    X_ref = ref.simulate_reference(exp.x0, gains, plant, *paper_signals(), h.duration, h.dt)
    step = rk4_step(exp.model.ode, h.dt).map(h.steps)
    X_next = np.asarray(step(X_ref[:-1].T, h.grid[:-1][None, :], exp.p, np.zeros(0))).T
    worst = _scaled_difference(X_next, X_ref[1:]).max()
    assert worst <= 1e-12, f"one-step difference {worst:.3e}"
    # and the whole trajectories stay within the chattering band (round-off amplified, bounded)
    X = exp.simulation.run(exp.x0, exp.p).states.T
    assert _scaled_difference(X, X_ref).max() < 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("field", ["lambda3", "eps2"])
def test_agreement_detects_a_changed_axis_gain(field, write_study):
    """The comparison is sensitive: perturbing one axis of one gain on one side breaks it."""
    exp = build_experiment(load_study(write_study(SECOND_STUDY)))
    reference, disturbance = second_signals()
    gains, plant = _numpy_inputs(exp)
    gains[field][2] *= 1.01
    X_ref = ref.simulate_reference(exp.x0, gains, plant, reference, disturbance, 1.0, exp.simulation.horizon.dt)
    X = exp.simulation.run(exp.x0, exp.p).states.T[: X_ref.shape[0]]
    assert np.max(np.abs(X - X_ref)) > 1e-6


SAMPLE_STEPS = 3  # a sample every 3 steps of dt, one sample of measurement delay


def test_hold_steps_report_the_signals_of_the_law_in_force():
    """Sampled control: at every grid point k the controller's signals and the command are those of the law
    evaluated at the last sample j = 3 floor(k / 3), computed here in numpy from what that law read (the delay
    line and the controller states at j, the reference at t_j); ``obs_err`` is the ESO's state at k minus the
    truth at k."""
    study = shortened(load_study(PAPER_STUDY), 0.3)
    dt = study.simulation.dt
    conditions = FlightConditions(sampling=Sampling(1 / (SAMPLE_STEPS * dt), delay=1))
    exp = build_experiment(dataclasses.replace(study, conditions=conditions))
    tr = exp.simulation.run(exp.x0, exp.p)
    gains, plant = _numpy_inputs(exp)
    reference, disturbance = paper_signals()
    delayed = [exp.model.state_names.index(f"delayed1[{n}]") for n in STATE_NAMES]
    k = np.arange(tr.t.size)
    j = SAMPLE_STEPS * (k // SAMPLE_STEPS)
    assert np.any(j != k)
    law_input = np.vstack([tr.states[delayed], tr.states[ref.N_PLANT : ref.N_STATE]])[:, j]  # what the law read
    zeta, rho = gains["zeta"], gains["rho"]
    l_gain, c_gain = np.array([gains["l1"], *gains["l2"]]), np.array([gains["c1"], *gains["c2"]])
    channels, commands = ("z", "phi", "theta", "psi"), ("uF_cmd", "u1_cmd", "u2_cmd", "u3_cmd")
    for col in range(k.size):
        x, t = law_input[:, col], tr.t[j[col]]
        yd, yd_dot = reference(t)
        y1, y2, filt = x[[2, 6, 7, 8]], x[[5, 9, 10, 11]], x[[14, 23, 24, 25]]
        e1 = y1 - yd
        expected = {
            **dict(zip((f"s_{c}" for c in channels), y2 - filt + ref.G(e1, zeta, rho))),
            **dict(zip((f"virtual_{c}" for c in channels), yd_dot - l_gain * ref.sig(e1, c_gain))),
            **dict(zip(commands, ref.controls(t, x, gains, plant, reference, disturbance))),
        }
        got = [tr[name][col] for name in expected]
        np.testing.assert_allclose(got, list(expected.values()), rtol=1e-9, atol=1e-12, err_msg=f"step {col}")
    for c, est in zip(("z", "phi", "theta", "psi"), (13, 20, 21, 22)):
        np.testing.assert_allclose(tr[f"obs_err_{c}"], tr.states[est] - tr[f"dist_{c}"], rtol=1e-12, atol=1e-12)
    rows = list(exp.model.flight.controller_rows)
    np.testing.assert_array_equal(tr.signals[rows][:, k], tr.signals[rows][:, j])  # held bit for bit
