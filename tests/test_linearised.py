"""The linearised loop (workbench/sensitivity/linearised.py): the unmodified trajectory in every copy, copy 0
differentiated exactly, the other copies as the smoothed loop at the unmodified states.

Checked against independent computations: the exact loop's own simulation and adjoint sweep, and a plain
numpy tangent recursion over the smoothed step's Jacobians evaluated at the unmodified states."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import ROOT, shortened
from needs import no_compiler

from workbench.model.plant import TRACKED
from workbench.sensitivity.analysis import SensitivityAnalysis
from workbench.sensitivity.linearised import SITE_WIDTH_GAIN, LinearisedSimulation, site_loop, view
from workbench.sensitivity.smoothed import smoothed_model
from workbench.sensitivity.trajectory import trajectory_sensitivity_function
from workbench.simulation.rk4 import step_function
from workbench.study.build import build_experiment
from workbench.study.schema import load_study
from workbench.study.sensitivity_spec import LINEARISED

SETPOINT = ROOT / "tools" / "sensitivity_audit" / "studies" / "setpoint.toml"  # of the sensitivity audit's corpus
DURATION = 4.0  # s: the theta filter error reaches round-off by 2-3 s, and the exact derivative overflows
WIDTHS = (1e-3, 3e-4)
GAINS = ("p3[theta]", "c2[theta]", "l1")


@pytest.fixture(scope="module")
def setup():
    exp = build_experiment(shortened(load_study(SETPOINT), DURATION))
    lin = LinearisedSimulation(exp.simulation, copies=len(WIDTHS))
    if not lin.available:
        no_compiler()
    return exp, lin


def test_every_copy_is_the_unmodified_trajectory(setup):
    exp, lin = setup
    x0, P, w = ca.MX.sym("x0", exp.model.nx), ca.MX.sym("P", lin.block * 3), ca.MX.sym("w", exp.w.size)
    f = ca.Function("copies", [x0, P, w], [c for XY in lin.symbolic(x0, P, w) for c in XY])
    out = [np.asarray(o) for o in f(exp.x0, lin.stacked(exp.p, WIDTHS), exp.w)]
    traj = exp.simulation.run(exp.x0, exp.p, exp.w)
    for i in range(3):
        assert np.array_equal(out[2 * i], traj.states) and np.array_equal(out[2 * i + 1], traj.signals)


@pytest.mark.slow
def test_copy_zero_is_the_exact_gradient_and_the_others_are_the_smoothed_tangent(setup):
    """Copy 0's cost gradient is the exact adjoint sweep's; copy i's forward tangent is the numpy recursion
    ``dx_{k+1} = A_k dx_k + B_k e_j`` with ``A_k, B_k`` the site-width step's Jacobians at the unmodified
    state ``x_k``, every site at ``sqrt(d^2 + (K da)^2)`` (``d = WIDTHS[i - 1]``, ``da`` its argument's
    change over the step, computed here from the trajectory, the sites at the last copy's width)."""
    exp, lin = setup
    analysis = SensitivityAnalysis(exp, method=LINEARISED, widths=WIDTHS)
    names = exp.model.layout.slot_names()
    idx = [names.index(g) for g in GAINS]
    G, _, _ = (np.asarray(a) for a in analysis.linearised_sweeps[0](exp.x0, lin.stacked(exp.p, WIDTHS), exp.w))
    exact, _, _ = analysis.cost_sweep(analysis.cost_sweeps[0], exp.p)
    finite = np.isfinite(exact[idx])
    assert np.allclose(G[idx, 0][finite], exact[idx][finite], rtol=1e-9, atol=0)
    p3 = GAINS.index("p3[theta]")
    assert not (np.isfinite(exact[idx[p3]]) and abs(exact[idx[p3]]) < 1e6)  # the premise: the exact one overflows
    assert np.all(np.abs(G[idx, 1:]) < 10.0)  # the linearised ones do not

    dt, traj = exp.simulation.horizon.dt, exp.simulation.run(exp.x0, exp.p, exp.w)
    sites = site_loop(exp.model)
    step = step_function(sites.model, dt)
    x, t, p, w = step.sx_in()
    jac = ca.Function("step_jacobians", [x, t, p, w], [ca.jacobian(step(x, t, p, w)[0], x), ca.jacobian(step(x, t, p, w)[0], p)])
    rows = [exp.model.state_names.index(c) for c in TRACKED]
    pad = np.zeros(sites.capacity - sites.sites)
    at_width = np.concatenate([exp.w, np.full(sites.sites, WIDTHS[-1]), pad])  # the sites' arguments: at the last width
    for copy, width in enumerate(WIDTHS, start=1):
        dX = np.zeros((exp.model.nx, len(idx)))
        reference = [dX[rows].copy()]
        for k in range(traj.t.size - 1):
            a0, a1 = (np.asarray(sites.arguments(traj.t[j], traj.states[:, j], exp.p, at_width)).ravel() for j in (k, k + 1))
            widths = np.sqrt(width**2 + (SITE_WIDTH_GAIN * (a1 - a0)) ** 2)  # the law of the module, written anew
            A, B = (np.asarray(m) for m in jac(traj.states[:, k], traj.t[k], exp.p, np.concatenate([exp.w, widths, pad])))
            dX = A @ dX + B[:, idx]
            reference.append(dX[rows].copy())
        ref = np.stack(reference, axis=-1)  # 4 x gains x N+1
        f = trajectory_sensitivity_function(view(lin, copy, WIDTHS), len(idx))
        S = np.zeros((exp.p.size, len(idx)))
        S[idx, range(len(idx))] = 1.0
        _, dY = f(exp.x0, exp.p, exp.w, S)
        got = np.asarray(dY).reshape(len(TRACKED), len(idx), -1)
        scale = np.max(np.abs(ref), axis=(0, 2), keepdims=True)  # per gain, over the channels and the horizon
        assert np.max(np.abs(got - ref) / scale) < 1e-8, (copy, width)
        assert np.all(np.isfinite(got)) and np.max(np.abs(got)) < 1e3  # bounded where the exact one overflows


def test_site_widths_at_one_width_are_the_smoothed_loop(setup):
    """Every site at the width ``d`` is the smoothed loop at ``d`` (variant ``Smoothed``): the site-width
    plumbing of control/primitives.py changes no expression, for the idealised loop and under flight conditions."""
    exp, _ = setup
    flight = build_experiment(shortened(load_study(ROOT / "studies" / "flight.toml"), 0.05))
    for e in (exp, flight):
        dt = e.simulation.horizon.dt
        sites = site_loop(e.model)
        assert 0 < sites.sites <= sites.capacity
        site, smooth = step_function(sites.model, dt), step_function(smoothed_model(e), dt)
        rng = np.random.default_rng(3)
        extra = [np.asarray(e.simulation.inputs)[:, 1]] if e.model.nv else []
        for _ in range(3):
            x, d = e.x0 + 0.01 * rng.normal(size=e.model.nx), 10 ** rng.uniform(-5, -2)
            widths = np.concatenate([e.w, np.full(sites.sites, d), np.zeros(sites.capacity - sites.sites)])
            a = site(x, 0.3, e.p, widths, *extra)
            b = smooth(x, 0.3, np.append(e.p, d), e.w, *extra)
            for u, v in zip(a, b):
                assert np.allclose(np.asarray(u), np.asarray(v), rtol=1e-13, atol=1e-15)


def test_linearised_adjoint_agrees_with_its_tangent(setup):
    """The dot-product test of the copied loop's two derivative drivers: for a direction ``s`` over the
    gains, ``G_i . s`` (adjoint) equals the forward derivative of copy i's cost along ``s``."""
    exp, lin = setup
    analysis = SensitivityAnalysis(exp, method=LINEARISED, widths=WIDTHS)
    from workbench.sensitivity.sweeps import weighted_metrics

    cost = analysis.linearised_sweeps[0]
    rng = np.random.default_rng(7)
    s = np.zeros(lin.block * 3)
    names = exp.model.layout.slot_names()
    for g in GAINS:
        s[lin.block + names.index(g)] = rng.normal()  # copy 1's block only
    Pv = lin.stacked(exp.p, WIDTHS)
    G = np.asarray(cost(exp.x0, Pv, exp.w)[0])
    x0, P, w = ca.MX.sym("x0", exp.model.nx), ca.MX.sym("P", lin.block * 3), ca.MX.sym("w", exp.w.size)
    total, first, _ = weighted_metrics(lin, x0, P, w, analysis.cost_vector)
    along = ca.Function("along", [x0, P, w], [ca.jtimes(total, P, ca.DM(s)), ca.jtimes(first, P, ca.DM(s))])
    forward, copy0 = (float(v) for v in along(exp.x0, Pv, exp.w))
    assert forward == pytest.approx(float(G[:, 1] @ s[lin.block : 2 * lin.block]), rel=1e-9)
    assert copy0 == 0.0  # copy 0's cost does not move along copy 1's block


def test_without_the_exact_copy_the_smoothed_copies_are_the_same():
    """Under flight conditions the loop carries only smoothed copies (``exact_copy=False``): its blocks are,
    to round-off, the smoothed blocks of the loop with the exact copy at the same widths (two builds of the
    copied step, one with the exact block and one without), and its trajectory is the unmodified loop's."""
    from workbench.sensitivity.gradients import cost_weights
    from workbench.sensitivity.sweeps import linearised_cost_function

    exp = build_experiment(shortened(load_study(ROOT / "studies" / "flight.toml"), 0.5))
    widths = (3e-3, 3e-4)
    without = LinearisedSimulation(exp.simulation, copies=2, exact_copy=False)
    with_exact = LinearisedSimulation(exp.simulation, copies=2)
    if not (without.available and with_exact.available):
        no_compiler()
    assert (without.blocks, without.reported_copy, with_exact.blocks) == (2, 1, 3)
    v = cost_weights(None)
    G0, rmse0, J0 = (np.asarray(a) for a in linearised_cost_function(without, v)(exp.x0, without.stacked(exp.p, widths), exp.w))
    G1, rmse1, J1 = (np.asarray(a) for a in linearised_cost_function(with_exact, v)(exp.x0, with_exact.stacked(exp.p, widths), exp.w))
    assert G0.shape[1] == 2 and G1.shape[1] == 3
    assert np.allclose(G0, G1[:, 1:], rtol=1e-10, atol=1e-14) and np.all(np.isfinite(G0))
    assert not np.allclose(G0[:, 1], G0[:, 0], rtol=1e-3)  # the two widths give two estimates
    assert np.array_equal(rmse0, rmse1) and J0.item() == J1.item()
    x0, P, w = ca.MX.sym("x0", exp.model.nx), ca.MX.sym("P", without.block * 2), ca.MX.sym("w", exp.w.size)
    (X, _), _ = without.symbolic(x0, P, w)
    traj = exp.simulation.run(exp.x0, exp.p, exp.w)
    X0 = np.asarray(ca.Function("X", [x0, P, w], [X])(exp.x0, without.stacked(exp.p, widths), exp.w))
    assert np.array_equal(X0, traj.states)


def test_without_the_native_loop_the_default_method_falls_back_to_smoothed(monkeypatch, capsys):
    """No C compiler (here: compilation disabled): the linearised loop cannot be built, and the default
    method becomes the smoothed surrogate on the VM, with one warning line, and still reports verdicts."""
    from workbench.simulation import compile as jit

    monkeypatch.setenv(jit.ENV_JIT, "0")
    monkeypatch.setattr(jit, "_warned", set())
    exp = build_experiment(shortened(load_study(SETPOINT), 0.05))
    analysis = SensitivityAnalysis(exp)
    assert analysis.method == "smoothed" and analysis.widths == (1e-3,) and analysis.linearised is None
    ms = analysis.metric_sensitivities(("c2[theta]", "l2[psi]"), cost_only=True)
    assert all(v.reason for v in ms.verdicts["cost"]) and ms.method["method"] == "smoothed"
    err = capsys.readouterr().err
    assert err.count("using method 'smoothed'") == 1
