"""Unit behaviour: the finite-time filter (32)/(61) differentiates a known signal and
the finite-time ESO (20)/(56) recovers a known constant disturbance."""

from __future__ import annotations

import casadi as ca
import numpy as np
from conftest import PAPER_STUDY, shortened

from workbench.control.ntsm_dsc import eso_rhs, filter_rhs
from workbench.simulation.rk4 import rk4_step
from workbench.study.build import build_experiment
from workbench.study.schema import load_study, parse_study

DT = 1e-3


def _integrate(rhs: ca.SX, x: ca.SX, t: ca.SX, duration: float, x0) -> tuple[np.ndarray, np.ndarray, ca.Function]:
    empty = ca.SX.sym("p", 0)
    ode = ca.Function("ode", [t, x, empty, empty], [rhs])
    n = round(duration / DT)
    grid = np.arange(n + 1) * DT
    X = np.asarray(rk4_step(ode, DT).mapaccum("roll", n)(x0, grid[None, :-1], np.zeros(0), np.zeros(0)))
    return grid, np.hstack([np.asarray(x0, float)[:, None], X]), ode


def test_filter_tracks_a_signal_and_its_derivative():
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 2)
    for p, lam_a, lam_b, tol_pos, tol_der in [(0.5, 2.1, 2.2, 1e-5, 5e-3), (0.6, 2.0, 3.0, 1e-2, 2e-2)]:
        xf_dot, varphi_dot = filter_rhs(x[0], x[1], ca.sin(t), lam_a, lam_b, p)
        grid, X, ode = _integrate(ca.vertcat(xf_dot, varphi_dot), x, t, 20.0, [0.0, 0.0])
        deriv = np.asarray(ode.map(grid.size)(grid[None, :], X, np.zeros(0), np.zeros(0)))[0]
        late = grid > 8.0
        assert np.max(np.abs(X[0, late] - np.sin(grid[late]))) < tol_pos
        assert np.max(np.abs(deriv[late] - np.cos(grid[late]))) < tol_der
        assert np.max(np.abs(X[0, grid < 0.5] - np.sin(grid[grid < 0.5]))) > 0  # it started off the signal


def test_eso_recovers_a_constant_disturbance():
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 3)  # measured, zhat, dhat
    d = 0.7
    zhat_dot, dhat_dot = eso_rhs(x[1], x[2], x[0], ca.cos(t), 2.0, 0.02, 0.9, 1.0, 0.2)  # §4.1 altitude gains
    grid, X, _ = _integrate(ca.vertcat(ca.cos(t) + d, zhat_dot, dhat_dot), x, t, 30.0, [0.0, 0.0, 0.0])
    err = np.abs(X[2] - d)
    assert err[grid >= 25].max() < 1e-4
    assert err[0] == d


def test_closed_loop_esos_recover_constant_disturbances(write_study):
    """In the loop: with constant d3..d6 and no inertia error each ESO estimate
    converges to d3 and d_j / J_i (the lumped disturbance of (50)), up to the
    chattering band of its sign term."""
    data = {
        "simulation": {"duration": 15.0, "dt": DT},
        "reference": {"z": "1"},
        "disturbance": {"d3": "0.3", "d4": "0.2", "d5": "-0.25", "d6": "0.1"},
        "controller": {
            "kind": "ntsm-dsc",
            "gains": {"L1": 3.0, "L2": 2.0, "L3": 3.0, "L4": 2.0, "lambda1": 3.0, "lambda2": 2.0, "lambda3": 3.0, "lambda4": 2.0},
        },
    }
    exp = build_experiment(parse_study(data))
    tr = exp.simulation.run(exp.x0, exp.p)
    late = tr.t > 10.0
    expected = {"z": 0.3, "phi": 0.2 / 1.22, "theta": -0.25 / 1.22, "psi": 0.1 / 2.2}
    for ch, value in expected.items():
        est = tr[f"est_{ch}"][late]
        assert abs(est.mean() - value) < 1e-3, ch
        assert np.max(np.abs(est - value)) < 1e-2, ch  # chattering of the r4 sign(.) term: O(r4 * dt * steps)
        np.testing.assert_allclose(tr[f"dist_{ch}"][late], value, atol=1e-12)


def test_paper_study_observation_errors_shrink():
    exp = build_experiment(shortened(load_study(PAPER_STUDY), 20.0))
    tr = exp.simulation.run(exp.x0, exp.p)
    for ch in ("phi", "theta", "psi"):
        err = np.abs(tr[f"obs_err_{ch}"])
        assert err[tr.t > 15].max() < 0.05 * max(err[tr.t < 2].max(), 1e-3)
