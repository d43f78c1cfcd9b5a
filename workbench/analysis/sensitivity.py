"""Exact sensitivities of the tracking metrics and of the tuning cost to every gain.

Metric gradients are reverse-mode AD through the whole simulation: one
compiled :class:`~workbench.analysis.gradients.MetricGradients` function, one
adjoint sweep per weight vector ``v`` over METRIC_KEYS (never one simulation
per gain).  The tuning cost is ``J = rmse.z + rmse.phi + rmse.theta + rmse.psi``
(z in m, angles in deg): its gradient is *one* sweep with the weight vector of
ones on those four entries.  ``effort`` is the sum of the ``effort.*`` channels
(exact: the gradient is linear in ``v``).

Elasticities ``∂ln J/∂ln p = p/J · ∂J/∂p`` make gains of different units
comparable; where ``J = 0`` or ``p = 0`` the elasticity is undefined (``None``).

Time series ``∂y(t)/∂p`` of the tracked states (z, φ, θ, ψ; the reference does
not depend on ``p``, so they are also the sensitivities of err_z … err_psi) are
forward-mode AD (``Function.forward`` of the simulation, one direction per
seeded slot of ``p``): one compiled function, evaluated once for all seeds.

Exact gradients and finite differences.  The closed loop has ``sign()`` terms
(ESO (20)/(56), sliding-mode laws) and ``|x|^b`` with ``b < 1`` (terminal
sliding surface; the finite-time filters (32)/(61) use ``sig^{2p-1}``, i.e.
``|x|^0.2`` for p = 0.6, whose slope is unbounded at 0).  The simulated cost is
therefore piecewise smooth: wherever an RK4 stage value of an ESO or filter
error changes sign as a gain moves, the discrete map has a kink or a small
jump, and once those errors reach their chattering band the number of sign
switches over the horizon changes with the gain, so kinks are dense.
The exact gradient is the derivative of the simulated (discrete) map on the
smooth piece that contains ``p``; a central finite difference whose step spans
one or several kinks measures a secant across them instead.  Measured (tests/
test_sensitivity.py, paper gains with well-damped filters lambda1 = lambda3 = 3,
lambda2 = lambda4 = 2):

- 1.5 s (the transient): every gain tested agrees to 5e-10 .. 4e-6 relative
  with a central FD of relative step 1e-6;
- 1.5 s, r4[theta]: a jump of the cost lies 4e-6 (relative) below the gain,
  so a step of 1e-5 gives a secant 150 % off while 1e-6 agrees to 1e-8;
- 3 s: the ψ filter error switches sign 54, 56 or 58 times for relative
  changes of l2[psi] of -1e-7, 0, -1e-6; the central FD is a stable secant
  (the same for steps 1e-8 .. 1e-5) that differs from the exact derivative by
  2.4e-4 relative, while l2[theta] (its channel not chattering) agrees to 7e-8.

- 30 s paper study (printed lambda1, lambda2: the altitude limit cycle switches
  sign every cycle): altitude gains are rough, the FD of step 1e-6 is 2-5 %
  off (lambda1, c1, m1) and of step 1e-4 20-180 % off; the top attitude gains
  agree to 5e-9 .. 1.7e-4 with step 1e-6 (r4[theta]: 1.2e-3), and with step
  1e-4 r4[theta] is 520 % off.

Neither number is wrong: the exact gradient is the local slope of the map that
is simulated; for tuning across a rough surface the secant over the scale of
interest may be the more useful one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.analysis.gradients import METRIC_KEYS, MetricGradients
from workbench.analysis.metrics import DISPLAY_SCALE, METRICS, TrackingMetrics
from workbench.model.plant import PLANT_SPECS, TRACKED
from workbench.simulation.rk4 import Simulation
from workbench.study.build import Experiment

COST = "cost"
EFFORT = "effort"
COST_KEYS: tuple[str, ...] = tuple(f"rmse.{c}" for c in TRACKED)
EFFORT_KEYS: tuple[str, ...] = tuple(f"effort.{c}" for c in TRACKED)
# every reported key: the 16 metrics, the total effort, the tuning cost
KEYS: tuple[str, ...] = METRIC_KEYS + (EFFORT, COST)
# time-series seeds: this many top gains of the cost, plus each channel's top RMSE gain (no panel stays empty)
TIME_SERIES_COST_GAINS = 4

FD_NOTE = ("exact gradients are derivatives of the simulated (discrete) map; sign() and |x|^b (b<1) terms make "
           "the cost piecewise smooth with many kinks (the number of sign switches of the ESO/filter errors "
           "changes with a gain), so a central finite difference whose step spans several kinks can disagree")


def weight_vector(keys: Sequence[str]) -> np.ndarray:
    """``v`` over METRIC_KEYS with weight 1 on ``keys``: ``v · metrics`` is their sum."""
    v = np.zeros(len(METRIC_KEYS))
    for key in keys:
        v[METRIC_KEYS.index(key)] += 1.0
    return v


def elasticity(value: float, J: float, gradient: float) -> float | None:
    """``∂ln J/∂ln p = p/J · ∂J/∂p``; ``None`` where ``J = 0``, ``p = 0`` or a term is not finite."""
    if J == 0.0 or value == 0.0 or not all(math.isfinite(x) for x in (value, J, gradient)):
        return None
    return value / J * gradient


def undefined_reason(value: float, J: float) -> str:
    """Why :func:`elasticity` is ``None`` (for the notes)."""
    if J == 0.0:
        return "J = 0"
    if value == 0.0:
        return "p = 0"
    return "not finite"


def elasticities(values: np.ndarray, J: float, gradients: np.ndarray) -> np.ndarray:
    """Vectorised :func:`elasticity`; NaN where undefined."""
    out = [elasticity(float(p), float(J), float(g)) for p, g in zip(values, gradients)]
    return np.array([np.nan if e is None else e for e in out])


def ranking(names: Sequence[str], elast: np.ndarray) -> tuple[tuple[str, float | None], ...]:
    """``(name, elasticity)`` by decreasing ``|elasticity|`` (stable), undefined ones last as ``None``."""
    defined = [j for j in range(len(names)) if np.isfinite(elast[j])]
    order = sorted(defined, key=lambda j: -abs(float(elast[j])))
    rest = [j for j in range(len(names)) if not np.isfinite(elast[j])]
    return tuple((names[j], float(elast[j])) for j in order) + tuple((names[j], None) for j in rest)


def reported_slots(experiment: Experiment, plant: bool = False) -> tuple[str, ...]:
    """Slot names of the controller gains (``name[phi]`` … for per-axis ones), then the plant's if ``plant``."""
    specs = tuple(experiment.model.controller.gain_specs) + (PLANT_SPECS if plant else ())
    return tuple(n for s in specs for n in s.slot_names())


@dataclass(frozen=True)
class MetricSensitivities:
    """Metric values, exact gradients and elasticities over the reported ``slots``."""

    slots: tuple[str, ...]
    values: np.ndarray  # p at the slots
    metrics: Mapping[str, float]  # key -> J
    gradients: Mapping[str, np.ndarray]  # key -> dJ/dp over slots
    cost_gradient_s: float  # the cost's one adjoint sweep
    gradient_s: float  # every gradient (cost sweep included)
    elasticities: Mapping[str, np.ndarray] = field(init=False)  # key -> p/J dJ/dp, NaN where undefined

    def __post_init__(self) -> None:
        e = {k: elasticities(self.values, self.metrics[k], g) for k, g in self.gradients.items()}
        object.__setattr__(self, "elasticities", e)

    def ranking(self, key: str = COST) -> tuple[tuple[str, float | None], ...]:
        return ranking(self.slots, self.elasticities[key])

    def top(self, n: int, key: str = COST, nonzero: bool = False) -> tuple[str, ...]:
        """The ``n`` slots of largest ``|elasticity|`` of ``key`` (defined ones; with ``nonzero`` not exactly 0)."""
        ranked = [s for s, e in self.ranking(key) if e is not None and (e != 0.0 or not nonzero)]
        return tuple(ranked[:n])

    def undefined(self) -> tuple[tuple[str, str, str], ...]:
        """``(key, slot, reason)`` of every undefined elasticity."""
        return tuple((k, s, undefined_reason(float(self.values[j]), self.metrics[k]))
                     for k, e in self.elasticities.items() for j, s in enumerate(self.slots) if not np.isfinite(e[j]))


def time_series_slots(ms: MetricSensitivities, top: int = TIME_SERIES_COST_GAINS) -> tuple[str, ...]:
    """Seeds of the forward sweep: the ``top`` gains of the cost, then the top gain of each ``rmse.*`` not yet in."""
    seeds = list(ms.top(top, COST, nonzero=True))
    for key in COST_KEYS:
        best = ms.top(1, key, nonzero=True)
        if best and best[0] not in seeds:
            seeds.append(best[0])
    return tuple(seeds)


@dataclass(frozen=True)
class TrajectorySensitivities:
    """``∂y(t)/∂p_j`` of the tracked states y = (z, φ, θ, ψ), display units (m, deg) per unit of ``p_j``."""

    t: np.ndarray  # N+1
    slots: tuple[str, ...]  # k seeded slots
    values: np.ndarray  # k
    nominal: np.ndarray  # 4 x N+1
    derivative: np.ndarray  # k x 4 x N+1
    forward_build_s: float
    forward_run_s: float

    @property
    def scaled(self) -> np.ndarray:
        """``p_j ∂y/∂p_j`` (k x 4 x N+1): change of y per relative change of the gain, comparable across gains."""
        return self.values[:, None, None] * self.derivative


def trajectory_sensitivity_function(simulation: Simulation, k: int, threads: int = 1) -> ca.Function:
    """``(x0, p, w, S[np x k]) -> (Y[4 x N+1], dY[4 x k(N+1)])``: the tracked states (SI units: m, rad) and
    their forward derivatives along the ``k`` columns of ``S``; direction ``j`` is the column block
    ``j (N+1) .. (j+1)(N+1)``.

    ``Function.forward(1)`` of the simulation, mapped over the ``k`` seeds inside one Function: with the
    native loop its tangent recursion is compiled; on the VM's block chain it is several times slower to
    build and to evaluate (``forward(k)`` slower still: CasADi's MX forward sweep costs per direction and
    per call node)."""
    sim, model = simulation.function, simulation.model
    rows = [model.state_names.index(c) for c in TRACKED]
    x0, p, w = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p", "w"))
    tracked = ca.Function("tracked", [x0, p, w], [simulation.symbolic(x0, p, w)[0][rows, :]], ["x0", "p", "w"], ["Y"])
    forward = tracked.forward(1)
    seed = ca.MX.sym("seed", p.numel())
    one = ca.Function("direction", [x0, p, w, seed],
                      [forward(x0, p, w, tracked(x0, p, w), ca.MX.zeros(x0.numel()), seed, ca.MX.zeros(w.numel()))],
                      ["x0", "p", "w", "seed"], ["dY"])
    batched = one.map(k, "thread", threads) if threads > 1 else one.map(k)
    S = ca.MX.sym("S", p.numel(), k)
    f = ca.Function("trajectory_sensitivity", [x0, p, w, S], [tracked(x0, p, w), batched(x0, p, w, S)],
                    ["x0", "p", "w", "S"], ["Y", "dY"])
    assert not f.has_free()
    return f


@dataclass(frozen=True)
class SensitivityAnalysis:
    """The compiled metrics and their gradient function for one experiment."""

    experiment: Experiment
    metrics: TrackingMetrics = field(init=False)
    gradients: MetricGradients = field(init=False)
    build_s: float = field(init=False)

    def __post_init__(self) -> None:
        t0 = time.perf_counter()
        metrics = TrackingMetrics(self.experiment.simulation)
        object.__setattr__(self, "metrics", metrics)
        object.__setattr__(self, "gradients", MetricGradients(metrics))
        object.__setattr__(self, "build_s", time.perf_counter() - t0)

    def slot_indices(self, slots: Sequence[str]) -> list[int]:
        names = self.experiment.model.layout.slot_names()
        return [names.index(s) for s in slots]

    def metric_values(self) -> dict[str, float]:
        """Every key of KEYS at the experiment's ``p``."""
        exp = self.experiment
        out = self.metrics.function(x0=exp.x0, p=exp.p, w=exp.w)
        flat = np.concatenate([np.asarray(out[m]).ravel() for m in METRICS])
        values = {k: float(v) for k, v in zip(METRIC_KEYS, flat)}
        values[EFFORT] = sum(values[k] for k in EFFORT_KEYS)
        values[COST] = sum(values[k] for k in COST_KEYS)
        return values

    def metric_sensitivities(self, slots: Sequence[str], threads: int = 1) -> MetricSensitivities:
        """Exact gradients of every key of KEYS: the cost in one sweep, then the 16 metrics batched."""
        exp, idx = self.experiment, self.slot_indices(slots)
        t0 = time.perf_counter()
        cost = np.asarray(self.gradients.function(exp.x0, exp.p, exp.w, weight_vector(COST_KEYS))).ravel()
        cost_s = time.perf_counter() - t0
        rows = self.gradients.jacobian(exp.x0, exp.p, exp.w, keys=METRIC_KEYS, threads=min(threads, len(METRIC_KEYS)))
        total_s = time.perf_counter() - t0
        grads = {k: rows[i, idx] for i, k in enumerate(METRIC_KEYS)}
        grads[EFFORT] = sum(grads[k] for k in EFFORT_KEYS)
        grads[COST] = cost[idx]
        return MetricSensitivities(slots=tuple(slots), values=exp.p[idx].copy(), metrics=self.metric_values(),
                                   gradients=grads, cost_gradient_s=cost_s, gradient_s=total_s)

    def trajectory_sensitivities(self, slots: Sequence[str], threads: int = 1) -> TrajectorySensitivities:
        """Forward-mode ``∂y(t)/∂p`` seeded with the unit vectors of ``slots``: one evaluation for all."""
        exp, idx = self.experiment, self.slot_indices(slots)
        k = len(idx)
        if k == 0:
            raise ValueError("no slot to seed")
        t0 = time.perf_counter()
        f = trajectory_sensitivity_function(exp.simulation, k, min(threads, k))
        build_s = time.perf_counter() - t0
        S = np.zeros((exp.p.size, k))
        S[idx, range(k)] = 1.0
        t0 = time.perf_counter()
        Y, dY = (np.asarray(v) for v in f(exp.x0, exp.p, exp.w, S))
        run_s = time.perf_counter() - t0
        n, scale = Y.shape[1], np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
        derivative = scale * dY.reshape(len(TRACKED), k, n).transpose(1, 0, 2)
        return TrajectorySensitivities(t=exp.simulation.horizon.grid, slots=tuple(slots), values=exp.p[idx].copy(),
                                       nominal=scale * Y, derivative=derivative, forward_build_s=build_s,
                                       forward_run_s=run_s)

