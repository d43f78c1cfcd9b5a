"""Flight conditions: the mixer, saturation, sampled control with ZOH,
seeded sensor noise with exact gradients, plant uncertainty, and the idealised loop unchanged.

Every check compares against an independent number: a hand-derived closed form, the idealised
loop, finite differences, or numpy statistics."""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT, shortened
from needs import needs_compiler

from workbench.loop.closed_loop import ClosedLoop
from workbench.model import actuators as act
from workbench.model.conditions import Actuators, FlightConditions, Sampling, Sensors, Uncertainty
from workbench.model.plant import PLANT_SPECS, STATE_NAMES
from workbench.simulation import compile as jit
from workbench.simulation.batch import Batch
from workbench.simulation.native import step_key_source
from workbench.simulation.rk4 import rk4_step, step_function
from workbench.study.build import build_experiment
from workbench.study.schema import StudyError, load_study, parse_study

FLIGHT_STUDY = ROOT / "studies" / "flight.toml"
DURATION = 1.0  # s: 1 000 steps of the paper's dt


def _paper(duration: float = DURATION):
    return shortened(load_study(PAPER_STUDY), duration)


def _with(conditions: FlightConditions, duration: float = DURATION):
    return build_experiment(dataclasses.replace(_paper(duration), conditions=conditions))


# ---- the mixer ---------------------------------------------------------------------------------


def test_mixer_and_inverse_match_the_hand_derived_closed_form():
    rng = np.random.default_rng(0)
    for _ in range(5):
        u, arm, c = rng.normal(size=4), rng.uniform(0.2, 2.0), rng.uniform(0.01, 2.0)
        uF, u1, u2, u3 = u
        # "+" frame: F = sum T, roll l (T2 - T4), pitch l (T3 - T1), yaw c (T1 - T2 + T3 - T4); torques l u1, l u2, c u3
        hand = np.array([uF / 4 - u2 / 2 + u3 / 4, uF / 4 + u1 / 2 - u3 / 4, uF / 4 + u2 / 2 + u3 / 4, uF / 4 - u1 / 2 - u3 / 4])
        T = np.array(ca.DM(act.rotor_thrusts(ca.SX(u), ca.SX(arm), ca.SX(c)))).ravel()
        np.testing.assert_allclose(T, hand, rtol=1e-13, atol=1e-13)
        t1, t2, t3, t4 = T
        wrench = np.array(ca.DM(act.allocation(ca.SX(arm), ca.SX(c)) @ ca.SX(T))).ravel()
        np.testing.assert_allclose(
            wrench, [t1 + t2 + t3 + t4, arm * (t2 - t4), arm * (t3 - t1), c * (t1 - t2 + t3 - t4)], rtol=1e-13, atol=1e-13
        )
        back = np.array(ca.DM(act.generalised_inputs(ca.SX(T), ca.SX(arm), ca.SX(c)))).ravel()
        np.testing.assert_allclose(back, u, rtol=1e-12, atol=1e-12)


def test_saturation_is_active_where_it_must_be_and_never_with_wide_limits():
    ideal = build_experiment(_paper())
    reference = ideal.simulation.run(ideal.x0, ideal.p)
    exp = _with(FlightConditions(actuators=Actuators(0.0, 1e3)))
    wide = exp.simulation.run(exp.x0, exp.p)
    cmd = np.array([wide[n] for n in act.ROTOR_CMD_NAMES])
    applied = np.array([wide[n] for n in act.ROTOR_NAMES])
    assert cmd.min() > 0.0 and np.array_equal(cmd, applied)  # never saturated
    np.testing.assert_allclose(wide.states, reference.states, atol=1e-12)  # the mixer round trip is exact
    # the same compiled loop with T_max below the transient's peak demand (~4.4 N a rotor): p only
    t_max = 0.5 * (cmd.max() + exp.model.layout.values(exp.p)["m"] * 9.81 / 4)
    p = exp.p.copy()
    p[exp.model.layout.slice("T_max")] = t_max
    tight = exp.simulation.run(exp.x0, p)
    cmd = np.array([tight[n] for n in act.ROTOR_CMD_NAMES])
    applied = np.array([tight[n] for n in act.ROTOR_NAMES])
    over = cmd > t_max
    assert over.any() and np.all(applied[over] == t_max) and np.all(applied[~over] == cmd[~over])
    assert applied.max() <= t_max
    uF = np.array([tight[n] for n in ("uF", "u1", "u2", "u3")])
    np.testing.assert_allclose(uF[0], applied.sum(axis=0), rtol=1e-12)  # the plant sees the saturated thrusts
    assert np.abs(tight.states - reference.states).max() > 1e-3


# ---- sampled-data control ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def sampled():
    return _with(FlightConditions(sampling=Sampling(500.0)))


def test_zoh_holds_the_control_within_each_sample(sampled):
    exp = sampled
    h = exp.simulation.horizon
    for ratio in (2, 5):
        V = FlightConditions(sampling=Sampling(1 / (ratio * h.dt))).inputs(h.steps, h.dt)
        tr = exp.simulation.run(exp.x0, exp.p, V=V)
        for name in ("uF", "u1", "u2", "u3"):
            u = tr[name][: (h.steps // ratio) * ratio].reshape(-1, ratio)
            assert np.all(u == u[:, :1]), name  # constant within a sample, bit for bit
            assert np.any(np.diff(u[:, 0]) != 0)  # and it does change between samples
        held = np.array([tr[f"held[{n}]"] for n in ("uF", "u1", "u2", "u3")])
        changes = np.flatnonzero(np.any(np.diff(held, axis=1) != 0, axis=0))
        assert np.all(changes % ratio == 0)  # the held control only jumps on a sample step


def test_sampled_control_converges_to_the_continuous_loop_at_first_order(sampled):
    """Ts -> dt: the sampled loop's deviation from the continuous one falls like Ts (forward Euler of
    the controller and a zero-order hold are both first order); measured on the whole 1 s trajectory."""
    ideal = build_experiment(_paper())
    continuous = ideal.simulation.run(ideal.x0, ideal.p).states[: len(STATE_NAMES)]
    exp, h = sampled, sampled.simulation.horizon
    ratios = np.array([16, 8, 4, 2])
    errors = []
    for ratio in ratios:
        V = FlightConditions(sampling=Sampling(1 / (ratio * h.dt))).inputs(h.steps, h.dt)
        X = exp.simulation.run(exp.x0, exp.p, V=V).states[: len(STATE_NAMES)]
        errors.append(np.abs(X - continuous).max())
    errors = np.array(errors)
    assert np.all(np.diff(errors) < 0)
    rates = np.diff(np.log(errors)) / np.diff(np.log(ratios * h.dt))
    assert np.all((rates > 0.7) & (rates < 1.4)), rates


# ---- sensor noise: seeds, independence, exact gradients ---------------------------------------


def test_noise_draws_are_reproducible_and_independent():
    sensors = Sensors({"z": 0.01, "phi": 0.002, "psidot": 0.01}, seed=4)
    c = FlightConditions(sampling=Sampling(500.0), sensors=sensors)
    steps, dt = 20_000, 0.001
    V = c.inputs(steps, dt)
    np.testing.assert_array_equal(V, c.inputs(steps, dt))
    np.testing.assert_array_equal(V, c.inputs(steps, dt, seed=4))
    other = c.inputs(steps, dt, seed=5)
    np.testing.assert_array_equal(V[0], other[0])  # the clock is not random
    noise = np.vstack([V[1:], other[1:]])  # 3 channels x 2 runs
    bound = 5 / np.sqrt(steps + 1)  # 5 standard errors of a sample correlation
    corr = np.corrcoef(noise)
    assert np.all(np.abs(corr[~np.eye(6, dtype=bool)]) < bound)
    assert np.all(np.abs(noise.mean(axis=1)) < bound) and np.all(np.abs(noise.std(axis=1) - 1) < bound)


@pytest.fixture(scope="module")
def flight():
    """The study file's conditions, all four on (1 s)."""
    return build_experiment(shortened(load_study(FLIGHT_STUDY), DURATION))


def _cost(exp):
    """Sum of squared z and phi errors over the run, a function of p at the experiment's fixed draws."""
    x0, p, w = ca.MX(ca.DM(exp.x0)), ca.MX.sym("p", exp.p.size), ca.MX(exp.w.size, 1)
    _, Y = exp.simulation.symbolic(x0, p, w)
    names = exp.model.signal_names
    J = ca.sumsqr(Y[names.index("err_z"), :]) + ca.sumsqr(Y[names.index("err_phi"), :])
    d = ca.MX.sym("d", exp.p.size)
    return ca.Function("J", [p, d], [J, ca.gradient(J, p), ca.jtimes(J, p, d)])


def test_gradient_with_noise_on_matches_central_differences(flight):
    exp = flight
    assert exp.V is not None and exp.model.nv == 9
    layout = exp.model.layout
    J = _cost(exp)
    value, grad, _ = J(exp.p, 0)
    grad = np.array(grad).ravel()
    for name in ("sigma_z", "sigma_phi", "f_lowpass", "delta_m", "tau_motor", "lambda1", "m"):
        k = layout.slice(name).start
        step = 1e-6 * max(1.0, abs(exp.p[k]))
        up, down = exp.p.copy(), exp.p.copy()
        up[k] += step
        down[k] -= step
        fd = (float(J(up, 0)[0]) - float(J(down, 0)[0])) / (2 * step)
        assert grad[k] == pytest.approx(fd, rel=1e-4, abs=1e-9 * abs(float(value))), name
        d = np.zeros(exp.p.size)
        d[k] = 1.0
        assert float(J(exp.p, d)[2]) == pytest.approx(grad[k], rel=1e-9), name  # tangent sweep = adjoint sweep


@needs_compiler()
def test_native_derivatives_in_p_and_V_match_the_vm(flight, monkeypatch):
    """The driver indexes V like T in the tangent and the adjoint sweep: its derivatives agree with
    CasADi's AD of the VM chain, in the directions of p and of V."""
    study = shortened(load_study(FLIGHT_STUDY), 0.05)
    native = build_experiment(study)
    monkeypatch.setenv(jit.ENV_JIT, "0")
    vm = build_experiment(study)
    assert native.simulation.backend == "native" and vm.simulation.backend == "vm"
    h = native.simulation.horizon
    rng = np.random.default_rng(1)
    weights = rng.normal(size=(len(native.model.signal_names), h.steps + 1))
    seeds = (rng.normal(size=native.p.size), rng.normal(size=(native.model.nv, h.steps + 1)))
    results = []
    for exp in (native, vm):
        p, V = ca.MX.sym("p", exp.p.size), ca.MX.sym("V", exp.model.nv, h.steps + 1)
        X, Y = exp.simulation.symbolic(ca.MX(ca.DM(exp.x0)), p, ca.MX(0, 1), V)
        J = ca.sum1(ca.sum2(Y * ca.DM(weights))) + ca.sumsqr(X)
        dp, dV = ca.MX.sym("dp", exp.p.size), ca.MX.sym("dV", *V.shape)
        tangent = ca.jtimes(J, ca.vertcat(p, ca.vec(V)), ca.vertcat(dp, ca.vec(dV)))
        f = ca.Function("f", [p, V, dp, dV], [J, ca.gradient(J, p), ca.gradient(J, V), tangent])
        results.append([np.array(r) for r in f(exp.p, exp.V, *seeds)])
    for a, b in zip(*results):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * max(1.0, np.abs(b).max()))


def test_batch_takes_one_V_per_run(flight):
    exp = flight
    seeds = np.array([11, 12])
    V = exp.run_inputs(seeds)
    P = exp.parameter_draws(seeds)
    assert not np.array_equal(V[0], V[1]) and not np.array_equal(P[:, 0], P[:, 1])
    batch = Batch(exp.simulation, ("z", "uF", "rotor1"))
    S = batch.evaluate(exp.x0, P, np.zeros((0, 2)), V=V)
    for k in range(2):
        tr = exp.simulation.run(exp.x0, P[:, k], V=V[k])
        np.testing.assert_array_equal(S[k], np.array([tr["z"], tr["uF"], tr["rotor1"]]))


# ---- plant uncertainty -------------------------------------------------------------------------


def test_uncertainty_draws_follow_their_distributions_and_reach_only_the_plant():
    spread = Uncertainty({"m": ("uniform", 10.0), "J1": ("normal", 5.0)})
    draws = np.array([[spread.deviations(s)[f"delta_{n}"] for n in ("m", "J1")] for s in range(4000)])
    assert draws[:, 0].min() >= -0.1 and draws[:, 0].max() <= 0.1
    assert draws[:, 0].std() == pytest.approx(0.1 / np.sqrt(3), rel=0.05)  # uniform on [-a, a]: a / sqrt(3)
    assert np.abs(draws[:, 1]).max() <= 0.05 * 3 and draws[:, 1].std() == pytest.approx(0.05, rel=0.05)
    assert spread.deviations(7) == spread.deviations(7)
    exp = _with(FlightConditions(uncertainty=spread))
    ideal = build_experiment(_paper())
    P = exp.parameter_draws(np.array([1, 2]))
    base = exp.simulation.run(exp.x0, exp.p)
    np.testing.assert_allclose(base.states, ideal.simulation.run(ideal.x0, ideal.p).states, atol=1e-12)
    # a heavier true plant: the controller keeps the nominal m, so z sags below the idealised loop
    p = exp.p.copy()
    p[exp.model.layout.slice("delta_m")] = 0.1
    heavy = exp.simulation.run(exp.x0, p)
    assert heavy["z"][-1] < base["z"][-1]
    np.testing.assert_array_equal(P[exp.model.layout.slice("m")], np.full((1, 2), exp.p[exp.model.layout.slice("m")]))


# ---- conditions off: the idealised loop, unchanged ----------------------------------------------


def test_without_conditions_the_step_is_the_idealised_one():
    exp = build_experiment(_paper())
    m = exp.model
    assert m.conditions is None and m.flight is None and m.nv == 0 and exp.V is None
    assert m.layout.specs == m.controller.gain_specs + PLANT_SPECS
    step = step_function(m, exp.simulation.horizon.dt)
    # the step as it was built before flight conditions existed: RK4 of the ODE and the outputs, cse'd
    rk = rk4_step(m.ode, exp.simulation.horizon.dt)
    x, t, p, w = rk.sx_in()
    outs = ca.cse([ca.densify(rk(x, t, p, w)), ca.densify(m.outputs(t, x, p, w))])
    before = ca.Function("rk4_step_y", [x, t, p, w], outs, ["x", "t", "p", "w"], ["x_next", "y"])
    assert step.n_in() == 4 and step_key_source(step) == step_key_source(before)
    assert ClosedLoop(m.controller, m.scenario).signal_names == m.signal_names


@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ("[sampling]\nrate = 300.0\n", "sampling.rate"),
        ("[sampling]\nrate = 500.0\ndelay = -1\n", "sampling.delay"),
        ("[actuators]\nT_min = 5.0\nT_max = 4.0\n", "actuators.T_max"),
        ("[actuators]\nT_max = 4.0\n", "actuators.T_min"),
        ("[actuators]\nT_min = 0.0\nT_max = 4.0\ntua = 0.1\n", "actuators.tua"),
        ("[sensors]\nstd = { zz = 0.1 }\n", "sensors.std.zz"),
        ("[uncertainty]\nm = { uniform = 120.0 }\n", "uncertainty.m.uniform"),
        ("[uncertainty]\ng = { uniform = 1.0 }\n", "uncertainty.g"),
    ],
)
def test_bad_flight_sections_name_the_field(extra, field):
    import tomllib

    data = tomllib.loads(PAPER_STUDY.read_text() + "\n" + extra)
    with pytest.raises(StudyError) as err:
        parse_study(data, path="s.toml")
    assert err.value.field == field and "\n" not in str(err.value) and str(err.value).startswith("s.toml: ")


def test_bench_row_of_the_reported_gradient_under_flight_conditions():
    """The bench's reported gradient under flight conditions: the linearised method there (two smoothed copies),
    its ratio to a forward run as the row prints it, and a share reported within [0, 1]."""
    from benchmarks import measure
    from benchmarks.runner import format_table
    from workbench.study.build import build_experiment

    study = measure.with_flight(shortened(load_study(PAPER_STUDY), 0.05))
    assert study.conditions is not None and study.conditions.sampling is not None
    row = measure.reported_gradient(build_experiment(study), repeats=1)
    assert row["method"] == "linearised" and row["widths"] == [3e-3, 3e-4] and 0.0 <= row["share_reported"] <= 1.0
    assert row["forward_runs"] > 0 and np.isfinite(row["forward_runs"])
    res = {
        "simulation": {"warm_s": 1.0, "build_s": 0.0},
        "simulation_vm": {"warm_s": 1.0, "build_s": 0.0},
        "reported_gradient_flight": row,
        "duration_s": 0.05,
        "dt_s": 0.001,
        "repeats": 1,
        "study": "s",
        "machine": {"platform": "p", "cpu_count": 2},
        "versions": {},
        "jit": {"compiler_version": None, "flags": [], "vm_block_steps": 20, "cache_dir": "c"},
    }
    line = next(x for x in format_table(res).splitlines() if "flight conditions (linearised" in x)
    assert "width 0.003/0.0003" in line and f"= {row['forward_runs']:.1f} forward runs" in line


def test_bench_row_times_flight_conditions_against_the_idealised_loop():
    from benchmarks import measure
    from benchmarks.runner import format_table

    row = measure.flight_conditions(shortened(load_study(PAPER_STUDY), 0.05), repeats=1)
    assert row["ratio"] == pytest.approx(row["flight_s"] / row["ideal_s"]) and np.isfinite(row["ratio"])
    assert row["gradient_ratio"] == pytest.approx(row["flight_gradient_s"] / row["ideal_gradient_s"])
    assert row["inputs"][0] == "clock" and "500 Hz" in row["conditions"]
    res = {
        "simulation": {"warm_s": 1.0, "build_s": 0.0},
        "simulation_vm": {"warm_s": 1.0, "build_s": 0.0},
        "flight": row,
        "duration_s": 30.0,
        "dt_s": 0.001,
        "repeats": 1,
        "study": "s",
        "machine": {"platform": "p", "cpu_count": 2},
        "versions": {},
        "jit": {"compiler_version": None, "flags": [], "vm_block_steps": 20, "cache_dir": "c"},
    }
    table = format_table(res)
    assert "flight conditions on: 30 s simulation" in table and "flight conditions on: exact gradient" in table


def test_cli_refuses_a_rate_that_is_not_a_whole_number_of_steps(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.toml"
    bad.write_text(FLIGHT_STUDY.read_text().replace("rate = 500.0", "rate = 300.0"))
    out = subprocess.run(
        [sys.executable, "-m", "workbench", "simulate", str(bad)], check=False, capture_output=True, text=True, cwd=ROOT, timeout=120
    )
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2 and len(lines) == 1 and "sampling.rate" in lines[0] and str(bad) in lines[0]


def test_the_delay_line_feeds_the_controller_the_previous_sample(flight):
    """delay = 1: after sample step k the line holds the measurement taken at k (the controller uses it at
    the next sample); between samples it is held."""
    exp = flight
    tr = exp.simulation.run(exp.x0, exp.p)
    clock = exp.V[0] > 0
    k = np.flatnonzero(clock[:-1])
    np.testing.assert_array_equal(tr["delayed1[x]"][k + 1], tr["x"][k])  # x: not a noisy channel
    np.testing.assert_array_equal(tr["delayed1[z]"][k + 1], tr["lowpass[z]"][k])  # z: measured through the low-pass
    held = np.flatnonzero(~clock[:-1])
    np.testing.assert_array_equal(tr["delayed1[z]"][held + 1], tr["delayed1[z]"][held])


def test_monte_carlo_draws_noise_and_plant_per_run_seed(flight):
    from workbench.analysis.montecarlo import run_draws, run_montecarlo, run_seeds

    seeds = run_seeds(3, 3)
    d = run_draws(flight, seeds)
    again = run_draws(flight, seeds[1:2])
    np.testing.assert_array_equal(d.V[1], again.V[0])
    np.testing.assert_array_equal(d.P[:, 1], again.P[:, 0])
    mc = run_montecarlo(flight, runs=3, seed=3)
    alone = run_montecarlo(flight, runs=1, seed=3, only_seeds=seeds[2:3])  # --run-seed reproduces a run alone
    assert mc.per_run[2]["plant_deviations"] == alone.per_run[0]["plant_deviations"]
    np.testing.assert_array_equal(mc.signals[2], alone.signals[0])
