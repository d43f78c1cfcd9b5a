"""Hold steps of a sampled loop (workbench/simulation/hold.py): the adjoint without the control law where the
clock is 0.  Checked structurally (nothing of the hold step depends on a controller gain), against the VM's AD
of the unmodified chain, against the copied loop without hold steps, and the driver's dispatch rule itself
(a deliberately wrong hold adjoint shows on exactly the steps and seeds the rule gives it)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from conftest import ROOT, shortened
from needs import needs_compiler

from workbench.sensitivity.gradients import cost_weights
from workbench.sensitivity.linearised import LinearisedSimulation
from workbench.sensitivity.sweeps import linearised_cost_function
from workbench.simulation import compile as jit
from workbench.simulation.hold import CLOCK, HoldAdjoint, hold_step, law_rows
from workbench.simulation.native import horizon_kernel
from workbench.simulation.rk4 import step_function
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

FLIGHT_STUDY = ROOT / "studies" / "flight.toml"
native = needs_compiler()


@pytest.fixture(scope="module")
def flight():
    return build_experiment(shortened(load_study(FLIGHT_STUDY), 0.05))


def _gains(exp) -> int:
    return sum(s.size for s in exp.model.controller.gain_specs)


def test_on_a_hold_step_nothing_depends_on_a_controller_gain(flight):
    """The full step reads the gains (the law runs in every step); the hold step with the law's rows dropped
    reads none: its adjoint has no law in it.  Every row that reads them is one of the law's."""
    step = step_function(flight.model, flight.simulation.horizon.dt)
    rows = law_rows(flight.model)
    assert rows is not None and [flight.model.signal_names[i] for i in rows[:2]] == ["obs_err_z", "obs_err_phi"]
    x, t, p, w, v = step.sx_in()
    gains = p[: _gains(flight)]
    x_next, y = step(x, t, p, w, v)
    assert ca.depends_on(x_next, gains)
    hx, hy = hold_step(step, rows)(x, t, p, w, v)
    assert not ca.depends_on(hx, gains) and not ca.depends_on(hy, gains)
    held_y = step(x, t, p, w, ca.vertcat(ca.SX(1, 1) * 0, v[1:]))[1]
    reads = [i for i in range(y.numel()) if ca.depends_on(held_y[i], gains)]
    assert reads and set(reads) <= set(rows)  # some law rows are states (the estimates): they read no gain
    assert hold_step(step, rows).n_instructions() < step.n_instructions()


def _sweep(exp, weights, kernel=None):
    """``(d J/d p, d J/d V)`` of ``J = sum(Y * weights) + sum(X^2)`` through ``kernel`` (default: the experiment's)."""
    h = exp.simulation.horizon
    p, V = ca.MX.sym("p", exp.p.size), ca.MX.sym("V", exp.model.nv, h.steps + 1)
    if kernel is None:
        X, Y = exp.simulation.symbolic(ca.MX(ca.DM(exp.x0)), p, ca.MX(0, 1), V)
    else:
        X, Y = kernel(ca.DM(exp.x0), ca.DM(h.grid).T, p, ca.MX(0, 1), V)
    J = ca.sum1(ca.sum2(Y * ca.DM(weights))) + ca.sumsqr(X)
    f = ca.Function("f", [p, V], [ca.gradient(J, p), ca.gradient(J, V)])
    return [np.array(r) for r in f(exp.p, exp.V)]


@native
def test_native_adjoint_with_hold_steps_matches_the_vm(flight, monkeypatch):
    """Seeds on every row but the law's (the cost's case: the hold adjoint runs on every other step) and on the
    law's rows too (the full adjoint everywhere): both agree with CasADi's AD of the VM chain."""
    monkeypatch.setenv(jit.ENV_JIT, "0")
    vm = build_experiment(shortened(load_study(FLIGHT_STUDY), 0.05))
    assert flight.simulation.backend == "native" and vm.simulation.backend == "vm"
    assert (flight.V[CLOCK] == 0).sum() > 10  # hold steps on this horizon
    rng = np.random.default_rng(3)
    weights = rng.normal(size=(len(flight.model.signal_names), flight.simulation.horizon.steps + 1))
    outside = weights.copy()
    outside[list(law_rows(flight.model)), :] = 0.0
    for wts in (outside, weights):
        for a, b in zip(_sweep(flight, wts), _sweep(vm, wts)):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max()))


@native
def test_the_driver_takes_the_hold_adjoint_exactly_where_the_rule_says(flight):
    """A hold adjoint that returns zeros: with seeds on the law's rows at every step the driver never takes
    it (the gradient is the true one); with seeds outside them it takes it on the hold steps, and the gradient
    in V is then zero on exactly those columns."""
    step = step_function(flight.model, flight.simulation.horizon.dt)
    rows = law_rows(flight.model)
    assert rows is not None
    ref = step.reverse(1)
    zero = ca.Function(
        "zero_adj", ref.sx_in(), [ca.SX.zeros(ref.sparsity_out(i)) for i in range(ref.n_out())], ref.name_in(), ref.name_out()
    )
    wrong = horizon_kernel(step, flight.simulation.horizon.steps, jit.JitConfig.from_env(), hold=HoldAdjoint(zero, rows))
    rng = np.random.default_rng(4)
    weights = rng.normal(size=(len(flight.model.signal_names), flight.simulation.horizon.steps + 1))
    true = _sweep(flight, weights)
    for a, b in zip(_sweep(flight, weights, wrong), true):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(b).max()))
    outside = weights.copy()
    outside[list(rows), :] = 0.0
    _, dV = _sweep(flight, outside, wrong)
    _, dV_true = _sweep(flight, outside)
    hold = flight.V[CLOCK] == 0
    assert np.all(dV[:, hold] == 0.0) and np.any(dV_true[1:, hold] != 0.0)  # the noise rows move the low-pass
    np.testing.assert_allclose(dV[:, ~hold][:, -1], dV_true[:, ~hold][:, -1], rtol=1e-12, atol=1e-15)


@native
def test_copied_loop_with_hold_steps_is_the_copied_loop_without():
    """The linearised copies under flight conditions: the cost's blocks with hold steps are, to round-off, those
    of the same loop with the full adjoint at every step."""
    exp = build_experiment(shortened(load_study(FLIGHT_STUDY), 0.3))
    widths = (3e-3, 3e-4)
    v = cost_weights(None)
    out = []
    for hold in (True, False):
        lin = LinearisedSimulation(exp.simulation, copies=2, exact_copy=False, hold_steps=hold)
        out.append([np.asarray(a) for a in linearised_cost_function(lin, v)(exp.x0, lin.stacked(exp.p, widths), exp.w)])
    (G, rmse, J), (G0, rmse0, J0) = out
    assert np.array_equal(rmse, rmse0) and np.array_equal(J, J0)
    np.testing.assert_allclose(G, G0, rtol=1e-10, atol=1e-12 * np.abs(G0).max())
    assert np.abs(G0).max() > 0
