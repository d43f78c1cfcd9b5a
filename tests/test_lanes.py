"""The SIMD lane kernel against the scalar kernel: every run of a batch, diverging lanes,
batch sizes that are not a multiple of the lane count, the cost, and the cache key."""

from __future__ import annotations

import dataclasses
import tomllib

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY
from needs import needs_compiler

from workbench.analysis.montecarlo import ROWS, draws, run_draws, run_montecarlo, run_seeds
from workbench.analysis.requirements import hover_thrust_of, requirements, with_rotor_limits
from workbench.simulation import lanes as L
from workbench.simulation.batch import Batch
from workbench.simulation.compile import JitConfig
from workbench.simulation.rk4 import step_function
from workbench.study.build import build_experiment
from workbench.study.schema import parse_study
from workbench.study.tuning_spec import Constraint, RobustSpec
from workbench.tuning.objective import CostModel

pytestmark = [needs_compiler(jit=True), pytest.mark.skipif(L.LaneConfig.from_env().lanes < 2, reason="no SIMD lanes")]

SHORT = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 0.5")
# rand1 > 0.5 makes a run diverge to non-finite states within ~20 steps (a disturbance of e^100)
DIVERGING = '\n[montecarlo.disturbance]\nd5 = "max(rand1 - 0.5, 0)*exp(min(2000*t, 100))"\n'


def _experiment(extra: str = "", montecarlo: bool = True):
    return build_experiment(parse_study(tomllib.loads(SHORT + extra)), montecarlo=montecarlo)


def _draws(exp, runs: int, seed: int = 3) -> np.ndarray:
    n = exp.model.scenario.w.numel()
    return np.column_stack([draws(s, n) for s in run_seeds(seed, runs)])


def _assert_agree(lane: np.ndarray, scalar: np.ndarray) -> None:
    """Healthy points agree to AGREEMENT_RTOL; from a run's first non-finite point on, the lane reads NaN."""
    for a, b in zip(lane, scalar):
        bad = np.flatnonzero(~np.all(np.isfinite(b), axis=0))
        k = int(bad[0]) if bad.size else b.shape[1]
        scale = np.maximum(1.0, np.abs(b[:, :k]))
        assert np.all(np.abs(a[:, :k] - b[:, :k]) <= L.AGREEMENT_RTOL * scale)
        assert np.all(np.isnan(a[:, k + 1 :]))


def test_every_run_agrees_with_the_scalar_kernel_including_diverging_lanes():
    exp = _experiment(DIVERGING)
    lanes = L.LaneConfig.from_env().lanes
    W = _draws(exp, lanes + 3)  # not a multiple of the lane count
    k = exp.model.scenario.w_names.index("rand1")
    diverging = W[k] > 0.5
    assert 0 < diverging.sum() < W.shape[1]
    lane = Batch(exp.simulation, ROWS).evaluate(exp.x0, exp.p, W, threads=2)
    scalar = Batch(exp.simulation, ROWS, lanes=False).evaluate(exp.x0, exp.p, W, threads=2)
    assert lane.shape == scalar.shape
    _assert_agree(lane, scalar)
    failed = ~np.all(np.isfinite(scalar), axis=(1, 2))
    assert np.array_equal(failed, ~np.all(np.isfinite(lane), axis=(1, 2)))
    assert np.array_equal(failed, diverging)
    res = run_montecarlo(exp, 5, seed=3)  # the reports: the same failed runs as the scalar kernel
    assert {f["run"] for f in res.failed} == set(np.flatnonzero(diverging[:5]).tolist())


@pytest.mark.parametrize("runs", [2, 3])
def test_small_batches_and_one_thread(runs):
    exp = _experiment()
    W = _draws(exp, runs, seed=5)
    lane = Batch(exp.simulation, ROWS).evaluate(exp.x0, exp.p, W, threads=1)
    _assert_agree(lane, Batch(exp.simulation, ROWS, lanes=False).evaluate(exp.x0, exp.p, W, threads=1))


def test_scalar_vector_math_is_bit_identical():
    """With the scalar libm in each lane only IEEE arithmetic remains: bit for bit."""
    exp = _experiment()
    sim = exp.simulation
    rows = L.selection(exp.model.state_names, exp.model.signal_names, ROWS)
    machine = L.LaneConfig.from_env()
    config = dataclasses.replace(machine, vector_math="scalar")
    kernel = L.lane_kernel(step_function(exp.model, sim.horizon.dt), sim.horizon.steps, rows, lanes=config)
    W = _draws(exp, kernel.lanes - 1)
    lane = L.LaneBatch(kernel, sim.horizon.grid)(exp.x0, exp.p[:, None], W, threads=2)
    scalar = Batch(sim, ROWS, lanes=False).evaluate(exp.x0, exp.p, W, threads=2)
    np.testing.assert_array_equal(lane, scalar)


@pytest.mark.parametrize("constrained", ["none", "graph", "mixed"])
def test_cost_model_over_lanes_equals_the_scalar_map(monkeypatch, constrained):
    """The cost, and with [tuning.constraints] (the paper study's, under its [tuning.actuators] rotor
    limits; "mixed": also a settling time and an overshoot, which have no graph form and are computed
    from trajectory rows) the constrained requirements, on lanes and on the scalar kernel's map; the
    requirements also against their numpy definitions on a simulated trajectory."""
    study = parse_study(tomllib.loads(SHORT))
    exp = build_experiment(study.for_tuning(), montecarlo=False)
    rng = np.random.default_rng(0)
    n = 5
    P = np.repeat(exp.p[:, None], n, axis=1) * np.exp(rng.uniform(-0.05, 0.05, (exp.p.size, n)))
    P[exp.model.layout.slice("T_max"), 0] = 2.0  # a trial with tuned rotor limits that saturate
    base = exp.study.tuning
    extra = (Constraint("overshoot.z", max=1.0), Constraint("settling_time.z", max=10.0))
    spec = {
        "none": dataclasses.replace(base, constraints=()),
        "graph": base,
        "mixed": dataclasses.replace(base, constraints=base.constraints + extra),
    }[constrained]
    cost = CostModel(exp, spec, exp.w[:, None])
    assert set(cost.graphed) == ({c.name for c in base.constraints} if constrained != "none" else set())
    assert bool(cost.rows) == (constrained == "mixed")
    lane = cost.evaluate(P, threads=2)
    monkeypatch.setenv(L.ENV_LANES, "0")
    scalar = CostModel(exp, spec, exp.w[:, None]).evaluate(P, threads=2)
    for a, b in zip(lane, scalar):
        assert a.reason == b.reason
        assert abs(a.value - b.value) <= L.AGREEMENT_RTOL * max(1.0, abs(b.value))
        assert abs(a.effort - b.effort) <= L.AGREEMENT_RTOL * max(1.0, abs(b.effort))
        assert a.requirements.keys() == b.requirements.keys()
        for k, v in a.requirements.items():
            w = b.requirements[k]
            assert (v is None and w is None) or abs(v - w) <= L.AGREEMENT_RTOL * max(1.0, abs(w)), k
    if constrained != "none":
        rotor = [c.name for c in base.constraints].index("saturation.rotor")
        assert lane[0].requirements["saturation.rotor"] > 0 and lane[0].violations[rotor] > 0
        for j in (0, 1):  # numpy definitions, the trial's own rotor limits and hover thrust
            tr = exp.simulation.run(exp.x0, P[:, j], exp.w)
            layout = exp.model.layout
            ref = requirements(tr.t, tr, hover_thrust_of(layout, P[:, j]), with_rotor_limits(spec.requirements, layout, P[:, j]))
            for k, v in lane[j].requirements.items():
                assert (v is None and ref[k].value is None) or v == pytest.approx(ref[k].value, rel=1e-9, abs=1e-12), k


FLIGHT_SHORT = (PAPER_STUDY.parent / "flight.toml").read_text().replace("duration = 30.0", "duration = 0.5")
# Under rotor limits a large finite disturbance leaves the states finite (and chaotic); this one
# overflows to inf after ~0.01 s where rand1 > 0.5, and is 0 elsewhere.
DIVERGING_FLIGHT = '\n[montecarlo.disturbance]\nd4 = "max(rand1 - 0.5, 0)*1e300*exp(min(2000*t, 100))"\n'


def test_per_step_inputs_over_lanes_agree_with_the_scalar_kernel():
    """Sampled control and seeded sensor noise (per-step inputs V, one per run) on lanes: every run of
    a batch that is not a multiple of the lane count, diverging lanes among them, against the scalar kernel."""
    exp = build_experiment(parse_study(tomllib.loads(FLIGHT_SHORT + DIVERGING_FLIGHT)), montecarlo=True)
    assert exp.model.nv > 0
    # not a multiple of the lane count, and at least 7: the first 5 runs of seed 4 all diverge (K = 2, NEON)
    seeds = run_seeds(4, max(L.LaneConfig.from_env().lanes + 3, 7))
    d = run_draws(exp, seeds)
    k = exp.model.scenario.w_names.index("rand1")
    assert 0 < (d.W[k] > 0.5).sum() < seeds.size
    assert np.ptp(d.V[:, :, 5], axis=0).max() > 0  # the runs' noise differs
    lane_batch = Batch(exp.simulation, ROWS)
    assert lane_batch.lane is not None
    lane = lane_batch.evaluate(exp.x0, d.P, d.W, threads=2, V=d.V)
    scalar = Batch(exp.simulation, ROWS, lanes=False).evaluate(exp.x0, d.P, d.W, threads=2, V=d.V)
    diverging = d.W[k] > 0.5
    _assert_agree(lane[~diverging], scalar[~diverging])
    assert np.array_equal(~np.all(np.isfinite(scalar), axis=(1, 2)), diverging)
    assert np.array_equal(~np.all(np.isfinite(lane), axis=(1, 2)), diverging)
    # A diverging run's disturbance is ~1e299 from t = 0, where libmvec's and libm's sin/cos of its
    # states differ (measured): it is compared by its outcome, NaN from its divergence on.
    for a in lane[diverging]:
        assert np.isnan(a[:, -1]).all()


def test_robust_cost_with_noise_and_plant_draws_over_lanes(monkeypatch):
    """Robust tuning under [sensors] and [uncertainty]: each draw column carries its disturbances,
    plant deviations and noise V; the lane kernel receives the deviated p and the V of each column,
    and the cost equals the scalar kernel's map on every trial."""
    study = parse_study(tomllib.loads(FLIGHT_SHORT)).for_tuning()
    exp = build_experiment(study, montecarlo=True)
    spec = dataclasses.replace(study.tuning, robust=RobustSpec(3, "mean"))
    runs = run_draws(exp, run_seeds(1, 3))
    rng = np.random.default_rng(2)
    P = np.repeat(exp.p[:, None], 4, axis=1) * np.exp(rng.uniform(-0.03, 0.03, (exp.p.size, 4)))
    cost = CostModel.from_runs(exp, spec, runs)
    assert cost.columns is not None and cost.columns.deviations and cost.columns.inputs
    lane = cost.evaluate(P, threads=2)
    assert cost.kernel == "lanes"  # the lane path ran
    monkeypatch.setenv(L.ENV_LANES, "0")
    scalar = CostModel.from_runs(exp, spec, runs).evaluate(P, threads=2)
    assert len({round(e.value, 9) for e in scalar}) == len(scalar)  # the trials differ
    for a, b in zip(lane, scalar):
        assert a.value == pytest.approx(b.value, rel=L.AGREEMENT_RTOL)


def test_cache_key_changes_with_lanes_isa_and_vector_math():
    cfg = JitConfig.from_env()
    base = L.LaneConfig(8, "libmvec", L.ISAS["avx512"])
    keys = {
        L.lane_key("same source", cfg, c)
        for c in (
            base,
            dataclasses.replace(base, lanes=4),
            dataclasses.replace(base, vector_math="scalar"),
            dataclasses.replace(base, vector_math="sleef"),
            dataclasses.replace(base, isa=L.ISAS["avx2"]),
            dataclasses.replace(base, isa=dataclasses.replace(L.ISAS["avx512"], name="neon")),  # the name alone
        )
    }
    assert len(keys) == 6


def test_lane_kernel_is_generic_over_a_per_step_input():
    """A step with a per-step input v (column k of each run's V) and a per-run w, on K lanes."""
    x, t, w, v = ca.SX.sym("x", 2), ca.SX.sym("t"), ca.SX.sym("w"), ca.SX.sym("v")
    step = ca.Function(
        "s", [x, t, w, v], [ca.vertcat(x[0] + ca.exp(-x[1]) * v, x[1] + w * ca.sin(t)), x[0] * 2], ["x", "t", "w", "v"], ["x_next", "y"]
    )
    n = 5
    kernel = L.lane_kernel(step, n, L.Selection((("x", 0), ("y", 0))))
    K = kernel.lanes
    rng = np.random.default_rng(1)
    x0, ws, V = rng.uniform(size=(K, 2)), rng.uniform(size=(K, 1)), rng.uniform(size=(K, n + 1, 1))
    T = np.linspace(0, 1, n + 1)
    out = np.empty((K, 2, n + 1))
    kernel.chunk([x0, T, ws, np.ascontiguousarray(V)], out)
    for lane in range(K):
        xk = x0[lane]
        for k in range(n + 1):
            x_next, y = (np.asarray(o).ravel() for o in step(xk, T[k], ws[lane], V[lane, k]))
            assert abs(out[lane, 0, k] - xk[0]) <= L.AGREEMENT_RTOL * max(1, abs(xk[0]))
            assert abs(out[lane, 1, k] - y[0]) <= L.AGREEMENT_RTOL * max(1, abs(y[0]))
            xk = x_next


def test_lane_adjoint_equals_the_scalar_adjoint():
    """K reverse sweeps at once against the scalar kernel's adjoint (CasADi's reverse of ``sim``)."""
    exp = _experiment()
    sim = exp.simulation
    step = step_function(exp.model, sim.horizon.dt)
    adjoint = L.lane_adjoint(step, sim.horizon.steps)
    K, points = adjoint.lanes, sim.horizon.grid.size
    W = _draws(exp, K)
    rng = np.random.default_rng(2)
    nx, ny = step.nnz_out(0), step.nnz_out(1)
    adj_X, adj_Y = rng.normal(size=(K, points, nx)), rng.normal(size=(K, points, ny))
    P = np.repeat(exp.p[None, :], K, axis=0)
    gx0, gp, gw = adjoint.chunk(np.repeat(exp.x0[None, :], K, axis=0), sim.horizon.grid, P, W.T, adj_X, adj_Y)
    reverse = sim.kernel.reverse(1)
    for lane in range(K):
        args = [exp.x0, sim.horizon.grid, exp.p, W[:, lane]]
        X, Y = sim.kernel(*args)
        ref = reverse(*args, X, Y, adj_X[lane].T, adj_Y[lane].T)
        for got, want in ((gx0[lane], ref[0]), (gp[lane], ref[2]), (gw[lane], ref[3])):
            want = np.asarray(want).ravel()
            assert np.all(np.abs(got - want) <= 1e-9 * np.maximum(1.0, np.abs(want)))


def test_lane_adjoint_with_per_step_inputs_equals_the_scalar_adjoint():
    """Under sampled control and sensor noise (each lane its own V), K reverse sweeps against the scalar
    kernel's reverse, including the adjoint of every step's V."""
    exp = build_experiment(parse_study(tomllib.loads(FLIGHT_SHORT)), montecarlo=True)
    sim = exp.simulation
    step = step_function(exp.model, sim.horizon.dt)
    adjoint = L.lane_adjoint(step, sim.horizon.steps)
    assert adjoint is not None and adjoint.per_step
    K, points = adjoint.lanes, sim.horizon.grid.size
    d = run_draws(exp, run_seeds(6, K))
    rng = np.random.default_rng(3)
    nx, ny, nv = step.nnz_out(0), step.nnz_out(1), exp.model.nv
    adj_X, adj_Y = rng.normal(size=(K, points, nx)), rng.normal(size=(K, points, ny))
    V = np.ascontiguousarray(d.V.transpose(0, 2, 1))  # (K, N+1, nv)
    adj_V = np.zeros((K, points, nv))
    gx0, gp, gw = adjoint.chunk(np.repeat(exp.x0[None, :], K, axis=0), sim.horizon.grid, d.P.T, d.W.T, adj_X, adj_Y, V=V, adj_V=adj_V)
    reverse = sim.kernel.reverse(1)
    for lane in range(K):
        args = [exp.x0, sim.horizon.grid, d.P[:, lane], d.W[:, lane], d.V[lane]]
        X, Y = sim.kernel(*args)
        ref = reverse(*args, X, Y, adj_X[lane].T, adj_Y[lane].T)
        for got, want in ((gx0[lane], ref[0]), (gp[lane], ref[2]), (gw[lane], ref[3]), (adj_V[lane].T, ref[4])):
            want = np.asarray(want).reshape(np.shape(got))
            assert np.all(np.abs(got - want) <= 1e-9 * np.maximum(1.0, np.abs(want)))
    assert np.abs(adj_V).max() > 0


def test_lane_tangent_equals_the_scalar_tangent():
    """K tangent sweeps at once against the scalar kernel's forward derivative (CasADi's forward of ``sim``)."""
    exp = _experiment()
    sim, model = exp.simulation, exp.model
    step = step_function(model, sim.horizon.dt)
    rows = L.selection(model.state_names, model.signal_names, ROWS)
    tangent = L.lane_tangent(step, sim.horizon.steps, rows)
    K = tangent.lanes
    W = _draws(exp, K)
    rng = np.random.default_rng(4)
    dP = rng.normal(size=(K, exp.p.size)) * np.abs(exp.p)
    dS = tangent.chunk(np.repeat(exp.x0[None, :], K, axis=0), sim.horizon.grid, np.repeat(exp.p[None, :], K, axis=0), W.T, (None, dP, None))
    forward = sim.kernel.forward(1)
    for lane in range(K):
        args = [exp.x0, sim.horizon.grid, exp.p, W[:, lane]]
        X, Y = sim.kernel(*args)
        dX, dY = (np.asarray(v) for v in forward(*args, X, Y, 0, 0, dP[lane], 0))
        want = np.vstack([dX[i] if kind == "x" else dY[i] for kind, i in rows.rows])
        assert np.all(np.abs(dS[lane] - want) <= 1e-9 * np.maximum(1.0, np.abs(want)))


def test_the_callgrind_annotation_splits_into_the_total_and_libm():
    """The instruction-count row's parser (the lane row itself: tests/test_isa.py, the documented command)."""
    from benchmarks.measure_process import _callgrind_split

    annotation = """--------
100,000 (100.0%)  PROGRAM TOTALS
 60,000 (60.00%)  ???:wb_step [/cache/step-1.so]
 40,000 (40.00%)  ./e_exp.c:__ieee754_exp_fma [/usr/lib/x86_64-linux-gnu/libm.so.6]
"""
    assert _callgrind_split(annotation) == {"total": 100_000.0, "libm": 40_000.0}
