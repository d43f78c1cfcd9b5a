"""The native horizon loop: its C driver called directly (ctypes) on the paths CasADi may take
(NULL outputs, NULL nominal outputs, NULL seeds), and its derivatives against the VM chain's AD
in every input direction (x0, p, w)."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest
from conftest import PAPER_STUDY, shortened
from needs import needs_compiler

from workbench.analysis.metrics import METRICS, TrackingMetrics
from workbench.sensitivity.gradients import METRIC_KEYS, MetricGradients
from workbench.simulation import compile as jit
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

DURATION = 0.2  # 200 steps

pytestmark = needs_compiler()

Int = ctypes.c_longlong  # casadi_int


@pytest.fixture
def native(tmp_path, monkeypatch):
    monkeypatch.setenv(jit.ENV_CACHE, str(tmp_path / "cache"))
    monkeypatch.setenv(jit.ENV_JIT, "1")
    monkeypatch.setenv(jit.ENV_CFLAGS, "-O0")
    first = len(jit.EVENTS)
    exp = build_experiment(shortened(load_study(PAPER_STUDY), DURATION), montecarlo=True)
    (event,) = jit.EVENTS[first:]
    assert exp.simulation.backend == "native" and event.outcome == "compiled"
    return exp, ctypes.CDLL(str(event.path))


def _call(lib, name: str, args: list[np.ndarray | None], n_res: int, sizes: list[int]) -> list[np.ndarray | None]:
    """``name(arg, res, iw, w, 0)`` with column-major flat arrays; None is a NULL pointer in ``args``,
    and ``sizes[i] == 0`` a NULL result pointer."""
    sz = [Int() for _ in range(4)]
    getattr(lib, f"{name}_work")(*(ctypes.byref(s) for s in sz))
    arg = (ctypes.c_void_p * sz[0].value)()
    res = (ctypes.c_void_p * sz[1].value)()
    keep = [None if a is None else np.ascontiguousarray(a, dtype=float) for a in args]
    for i, a in enumerate(keep):
        arg[i] = None if a is None else a.ctypes.data
    outs = [np.zeros(n) if n else None for n in sizes[:n_res]]
    for i, o in enumerate(outs):
        res[i] = None if o is None else o.ctypes.data
    iw = (Int * max(1, sz[2].value))()
    w = (ctypes.c_double * max(1, sz[3].value))()
    f = getattr(lib, name)
    f.restype = ctypes.c_int
    assert f(arg, res, iw, w, ctypes.c_int(0)) == 0
    return outs


def _flat(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=float).ravel(order="F")


def test_the_driver_gives_the_same_numbers_on_every_null_path(native):
    exp, lib = native
    sim = exp.simulation
    grid = sim.horizon.grid
    nx, ny, n1 = exp.model.nx, len(exp.model.signal_names), grid.size
    ins = [exp.x0, grid, exp.p, exp.w]
    X, Y = _call(lib, "sim", ins, 2, [nx * n1, ny * n1])
    tr = sim.run(exp.x0, exp.p, exp.w)
    assert np.array_equal(X, _flat(tr.states)) and np.array_equal(Y, _flat(tr.signals))
    assert X[:nx].tolist() == list(exp.x0)
    _, Y_only = _call(lib, "sim", ins, 2, [0, ny * n1])  # X not requested: scratch state
    assert np.array_equal(Y_only, Y)

    rng = np.random.default_rng(1)
    aX, aY = rng.normal(size=nx * n1), rng.normal(size=ny * n1)
    sizes = [nx, n1, exp.p.size, exp.w.size]
    given = _call(lib, "adj1_sim", ins + [X, Y, aX, aY], 4, sizes)
    recomputed = _call(lib, "adj1_sim", ins + [None, None, aX, aY], 4, sizes)  # trajectory recomputed
    for a, b in zip(given, recomputed):
        assert np.array_equal(a, b)
    no_state_seed = _call(lib, "adj1_sim", ins + [X, Y, None, aY], 4, sizes)
    zero_state_seed = _call(lib, "adj1_sim", ins + [X, Y, np.zeros_like(aX), aY], 4, sizes)
    for a, b in zip(no_state_seed, zero_state_seed):
        assert np.array_equal(a, b)

    seeds = [rng.normal(size=nx), np.zeros(n1), rng.normal(size=exp.p.size), rng.normal(size=exp.w.size)]
    fwd_given = _call(lib, "fwd1_sim", ins + [X, Y] + seeds, 2, [nx * n1, ny * n1])
    fwd_recomputed = _call(lib, "fwd1_sim", ins + [None, None] + seeds, 2, [nx * n1, ny * n1])
    for a, b in zip(fwd_given, fwd_recomputed):
        assert np.array_equal(a, b)
    # adjoint and tangent are transposes of each other: <aX, dX> + <aY, dY> = <adj_in, seed>
    lhs = aX @ fwd_given[0] + aY @ fwd_given[1]
    rhs = sum(g @ s for g, s in zip(given, seeds))
    assert abs(lhs - rhs) <= 1e-10 * max(1.0, abs(lhs))


def test_native_derivatives_equal_the_vm_chain_in_x0_p_and_w(native, monkeypatch):
    import casadi as ca

    v = np.array([1.0 if k.startswith("rmse.") else 0.0 for k in METRIC_KEYS])
    out = []
    for flag in ("1", "0"):
        monkeypatch.setenv(jit.ENV_JIT, flag)
        exp = build_experiment(shortened(load_study(PAPER_STUDY), DURATION), montecarlo=True)
        metrics = TrackingMetrics(exp.simulation).function
        x0, p, w = (ca.MX.sym(n, metrics.size_in(i)) for i, n in enumerate(("x0", "p", "w")))
        named = metrics(x0=x0, p=p, w=w)
        cost = ca.dot(ca.DM(v), ca.vertcat(*(named[m] for m in METRICS)))
        g = ca.Function("g", [x0, p, w], [ca.gradient(cost, x0), ca.gradient(cost, p), ca.gradient(cost, w)])
        out.append([np.asarray(a).ravel() for a in g(exp.x0, exp.p, exp.w)])
        out[-1].append(np.asarray(MetricGradients(TrackingMetrics(exp.simulation)).function(exp.x0, exp.p, exp.w, v)).ravel())
    assert out[0][2].size > 0  # the Monte Carlo scenario has draws w
    for native_g, vm_g in zip(*out):
        assert np.max(np.abs(native_g - vm_g) / np.maximum(1.0, np.abs(vm_g))) <= 1e-9
