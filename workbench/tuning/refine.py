"""Gradient refinement of the tuning cost: L-BFGS-B on the smoothed surrogate, judged by the unsmoothed cost.

A width continuation (``SMOOTHING_WIDTHS``, wide then narrow: values of ``p``, nothing recompiled) brings
the surrogate towards the unsmoothed loop; every iterate's unsmoothed cost is recorded (``stage = "refine"``)
and the result is the best unsmoothed point.  Converged: L-BFGS-B's own test at the narrow width
(``REFINE_GTOL``, ``REFINE_FTOL``).  Why the surrogate: docs/tuning.md.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
import optuna
from optuna.trial import TrialState
from scipy.optimize import minimize

from workbench.simulation.batch import default_threads
from workbench.simulation.lane_gradient import LaneGradient, lane_gradient
from workbench.simulation.lanes import worth_lanes
from workbench.study.tuning_spec import TuningSpec
from workbench.tuning.gradient_model import GradientModel, gradient_model
from workbench.tuning.objective import CostModel, draw_map
from workbench.tuning.space import SearchSpace

Progress = Callable[[int, int, str], None]  # (evaluations done, budget, note), as the search's
STAGE, FAIL_REASON = "stage", "fail_reason"
REFINE_GTOL = 1e-5  # L-BFGS-B pgtol in the tuned coordinates (log gains: relative steps)
REFINE_FTOL = 1e-9  # L-BFGS-B factr * eps: relative decrease per iteration
MAXFUN_PER_ITERATION = 3  # L-BFGS-B maxfun per allowed iteration (line-search evaluations)
NONFINITE_PENALTY = 10.0
REFINE_LABELS = {"smoothed": "smoothed surrogate", "linearised": "linearised gradient"}  # the record's method


@dataclass(frozen=True)
class SurrogateCost:
    """``(theta, w, delta) -> (cost, d cost/d theta)`` of the smoothed loop, and the exact gradient of the unmodified one.

    The K draws' gradients are batched (:meth:`per_draw`): on SIMD lanes
    (:mod:`workbench.simulation.lane_gradient`: lane forward, lane adjoint) when the loop has no
    per-step inputs and a lane kernel compiles, else one threaded map of :attr:`function` over the
    draw columns (with per-step inputs the lane gradient is tested right but measured slower)."""

    cost: CostModel
    space: SearchSpace
    threads: int | None = None  # threads over the draws (None: every core)
    lanes: bool = True  # the lane gradient when there is one (False: the threaded map)
    function: ca.Function = field(init=False)
    exact: ca.Function = field(init=False)
    smoothed: CostModel = field(init=False, repr=False)  # the gradient model's cost (tuning/gradient_model.py)
    model: GradientModel = field(init=False, repr=False)
    to_p: ca.Function = field(init=False, repr=False)  # theta -> (p, d p / d theta) of the unsmoothed layout
    # (draws, threads) -> threaded map of ``function``, made once (see draw_map)
    _maps: dict[tuple[int, int], ca.Function] = field(init=False, default_factory=dict, repr=False, compare=False)
    # the lane gradient of the smoothed cost, made at the first per_draw on lanes; [None]: none
    _lanes: list[LaneGradient | None] = field(init=False, default_factory=list, repr=False, compare=False)

    def __post_init__(self) -> None:
        model = gradient_model(self.cost)
        smoothed, exp = model.cost, model.cost.experiment
        theta = ca.MX.sym("theta", len(self.space.dims))
        w, delta = ca.MX.sym("w", self.cost.draws.shape[0]), ca.MX.sym("delta")
        p_theta = self.space.symbolic()(theta)
        value = smoothed.symbolic(ca.MX(ca.DM(exp.x0)), model.p(p_theta, delta), w)[0]
        f = ca.Function(
            "surrogate_cost", [theta, w, delta], [value, ca.gradient(value, theta)], ["theta", "w", "delta"], ["cost", "gradient"]
        )
        object.__setattr__(self, "function", f)
        object.__setattr__(self, "exact", self.cost.gradient_function(self.space))
        object.__setattr__(self, "smoothed", smoothed)
        object.__setattr__(self, "model", model)
        object.__setattr__(self, "to_p", ca.Function("theta_to_p_jac", [theta], [p_theta, ca.jacobian(p_theta, theta)]))

    def value_and_gradient(self, theta: np.ndarray, delta: float) -> tuple[float, np.ndarray, bool]:
        """The draws' statistic of the surrogate and its gradient; ``fallback`` when the exact gradient was used."""
        values, grads = self.per_draw(theta, delta)
        bad = np.flatnonzero(~np.all(np.isfinite(grads), axis=1))
        for k in bad:  # the exact gradient of the unsmoothed loop on that draw (its value: the surrogate's)
            grads[k] = np.asarray(self.exact(theta, self.cost.draws[:, k])[1], dtype=float).ravel()
        idx = self.cost.selected(values)
        return float(values[idx].mean()), grads[idx].mean(axis=0), bool(bad.size)

    def per_draw(self, theta: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray]:
        """The surrogate's value (K,) and gradient (K, len(theta)) on each of the K draws, batched: on
        lanes (chained ``d cost/d p @ d p/d theta``; a draw's plant deviations are placed into ``p`` by the
        cost graph itself, :meth:`CostModel.terms`) or one threaded map of :attr:`function`."""
        draws = self.cost.draws
        K = draws.shape[1]
        threads = max(1, min(self.threads or default_threads(), K))
        # lanes for loops without per-step inputs: with them the lane gradient is right (tests) but
        # slower than the threaded map, its V passing through the VM (docs: performance)
        use = self.lanes and self.model.lanes and worth_lanes(K, threads) and not self.smoothed.experiment.model.nv
        lane = self._lane_gradient() if use else None
        if lane is not None:
            p, dp = (np.asarray(a, dtype=float) for a in self.to_p(np.asarray(theta, dtype=float)))
            values, grad_p, _ = lane(self.smoothed.experiment.x0, np.append(p.ravel(), delta), draws, threads)
            return values, grad_p[:, : p.size] @ dp
        f = draw_map(self.function, K, threads, self._maps)
        v, g = (np.asarray(x, dtype=float) for x in f(theta, draws, delta))
        return v.ravel(), g.T.copy()

    @property
    def kernel(self) -> str:
        """``"lanes"`` once a gradient ran on the lane gradient, else ``"scalar"`` (the threaded map)."""
        return "lanes" if self._lanes and self._lanes[0] is not None else "scalar"

    def _lane_gradient(self) -> LaneGradient | None:
        if not self._lanes:
            sm = self.smoothed
            self._lanes.append(lane_gradient(sm.experiment.simulation, lambda x0, p, w: sm.symbolic(x0, p, w)[0], self.cost.draws.shape[0]))
        return self._lanes[0]


def params_of(space: SearchSpace, p: np.ndarray) -> dict[str, float]:
    """The tuned parameters of ``p`` (inverse of ``space.to_p``), clipped into the box.  A dimension that
    ties the three axes ("c2") takes the phi value: the start is then ``p`` projected onto the space."""
    out = {}
    for d in space.dims:
        s = d.slots[0]
        v = 4 * p[s] / p[d.partners[0]] ** 2 if d.ratio else p[s]
        out[d.param] = min(max(float(v), d.low), d.high)
    return out


def starting_points(study: optuna.Study, space: SearchSpace, starts: int, seed: int, own: bool) -> list[dict[str, float]]:
    """``starts`` points: the study's own gains (``own``) or the best trial, then the next best distinct
    completed search trials, then seeded uniform points of the box (in the tuned coordinates)."""
    done = sorted(
        (t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.values and t.user_attrs.get(STAGE) != "refine"),
        key=lambda t: t.values[0],
    )
    points = [params_of(space, space.p0)] if own else []
    for t in done:
        if len(points) >= starts:
            break
        if t.params not in points:
            points.append(dict(t.params))
    rng = np.random.default_rng(seed)
    bounds = space.internal_bounds()
    while len(points) < starts:
        points.append(space.from_internal(np.array([rng.uniform(lo, hi) for lo, hi in bounds])))
    return points[:starts]


@dataclass
class _Track:
    """The unsmoothed evaluations of one start: best point, counts."""

    best_value: float = math.inf
    best_params: dict[str, float] | None = None
    evaluations: int = 0
    fallbacks: int = 0
    penalties: int = 0
    last_gradient: np.ndarray | None = None
    best_surrogate: float = math.inf
    first_surrogate: float | None = None
    iterations: int = 0  # L-BFGS-B iterations, over the widths


def refine_from(
    start: dict[str, float],
    study: optuna.Study,
    cost: CostModel,
    surrogate: SurrogateCost,
    space: SearchSpace,
    spec: TuningSpec,
    progress: Callable[[int, str], None] | None = None,
) -> dict[str, Any]:
    """One refinement (width continuation, L-BFGS-B at each width) from ``start``; every iterate recorded;
    ``progress(evaluations, note)`` after each."""
    dists: dict[str, optuna.distributions.BaseDistribution] = dict(space.distributions())
    track = _Track()
    true_start = cost.evaluate(space.to_p(start)[:, None])[0].value
    width = [surrogate.model.widths[0]]

    def record(params: dict[str, float]) -> float | None:
        ev = cost.evaluate(space.to_p(params)[:, None])[0]
        if ev.value is None:
            trial = optuna.trial.create_trial(
                params=params, distributions=dists, state=TrialState.FAIL, user_attrs={STAGE: "refine", FAIL_REASON: ev.reason}
            )
        else:
            trial = optuna.trial.create_trial(params=params, distributions=dists, value=ev.value, user_attrs={STAGE: "refine"})
        study.add_trial(trial)
        track.evaluations += 1
        if ev.value is not None and ev.value < track.best_value:
            track.best_value, track.best_params = ev.value, dict(params)
        if progress is not None:
            best = f"{track.best_value:.5g}" if math.isfinite(track.best_value) else "none finite"
            progress(track.evaluations, f"width {width[0]:g}, iteration {track.iterations}, cost {best}")
        return ev.value

    def fun_at(delta: float) -> Callable[[np.ndarray], tuple[float, np.ndarray]]:
        def fun(theta: np.ndarray) -> tuple[float, np.ndarray]:
            params = space.from_internal(theta)
            record(params)
            value, grad, fallback = surrogate.value_and_gradient(space.to_internal(params), delta)
            track.fallbacks += int(fallback)
            if not (math.isfinite(value) and np.all(np.isfinite(grad))):
                track.penalties += 1
                base = track.best_surrogate if math.isfinite(track.best_surrogate) else (true_start or 1.0)
                last = track.last_gradient if track.last_gradient is not None else np.zeros_like(theta)
                return NONFINITE_PENALTY * abs(base), last
            track.best_surrogate = min(track.best_surrogate, value)
            track.first_surrogate = value if track.first_surrogate is None else track.first_surrogate
            track.last_gradient = grad
            return value, grad

        return fun

    theta = space.to_internal(start)
    stages: list[dict[str, Any]] = []

    def count(_: Any) -> None:
        track.iterations += 1

    for delta in surrogate.model.widths:
        width[0] = delta
        res = minimize(
            fun_at(delta),
            theta,
            jac=True,
            method="L-BFGS-B",
            callback=count,
            bounds=space.internal_bounds(),
            options={
                "maxiter": spec.refine_iterations,
                "maxfun": MAXFUN_PER_ITERATION * spec.refine_iterations,
                "gtol": REFINE_GTOL,
                "ftol": REFINE_FTOL,
            },
        )
        theta = res.x
        stages.append(
            {
                "width": delta,
                "iterations": int(res.nit),
                "evaluations": int(res.nfev),
                "converged": bool(res.success),
                "message": str(res.message),
                "surrogate": float(res.fun),
            }
        )
    improved = true_start is not None and track.best_value < true_start
    last = stages[-1]
    reason = f"converged at width {last['width']:g}: {last['message']}" if last["converged"] else f"not converged: {last['message']}"
    if not improved:
        reason += "; " + unchanged_reason(track.first_surrogate, track.best_surrogate, track.iterations, bool(last["converged"]))
    return {
        "start_value": true_start,
        "end_value": track.best_value if math.isfinite(track.best_value) else None,
        "params": track.best_params,
        "improved": improved,
        "converged": bool(last["converged"]),
        "stop_reason": reason,
        "stages": stages,
        "evaluations": track.evaluations,
        "iterations": sum(int(s["iterations"]) for s in stages),
        "gradient_fallbacks": track.fallbacks,
        "nonfinite_penalties": track.penalties,
    }


def unchanged_reason(first_surrogate: float | None, best_surrogate: float, iterations: int, converged: bool) -> str:
    """Why a refinement left the unsmoothed cost where it started, in one clause.

    >>> unchanged_reason(2.0, 2.0, 0, True)
    'the start is a stationary point of the surrogate (L-BFGS-B stopped at iteration 0): no descent direction'
    """
    if first_surrogate is None or not math.isfinite(best_surrogate):
        return "the surrogate was not finite at any point (penalised): no descent direction"
    if best_surrogate < first_surrogate:
        return (
            f"the surrogate fell from {first_surrogate:.5g} to {best_surrogate:.5g} but the unsmoothed cost did not "
            "(its kinks or the smoothing bias)"
        )
    if converged or iterations == 0:
        return f"the start is a stationary point of the surrogate (L-BFGS-B stopped at iteration {iterations}): no descent direction"
    return f"no step of {iterations} iterations lowered the surrogate below its start {first_surrogate:.5g} (line search failed)"


def refine_study(
    study: optuna.Study, cost: CostModel, space: SearchSpace, spec: TuningSpec, own: bool = False, progress: Progress | None = None
) -> dict | None:
    """Refinement of the best trial (or the study's own gains with ``own``), ``spec.refine_starts`` starts;
    ``progress(done, budget, note)`` after every evaluation (budget: each width's ``maxfun``, for every start)."""
    if spec.refine_iterations == 0 or not spec.refine or spec.multi_objective:
        return None
    completed = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.values]
    if not completed and not own:
        return None
    search_best = min((t.values[0] for t in completed), default=None)
    surrogate = SurrogateCost(cost, space)
    points = starting_points(study, space, spec.refine_starts, spec.seed, own)
    per_start = MAXFUN_PER_ITERATION * spec.refine_iterations * len(surrogate.model.widths)
    budget = len(points) * per_start
    runs = []
    for k, point in enumerate(points):

        def step(done: int, note: str, k: int = k) -> None:
            if progress is not None:
                progress(min(k * per_start + done, budget), budget, f"start {k + 1}/{len(points)}, {note}")

        runs.append(refine_from(point, study, cost, surrogate, space, spec, step))
    if progress is not None:
        progress(budget, budget, "done")
    finite = [r for r in runs if r["end_value"] is not None]
    best = min(finite, key=lambda r: r["end_value"]) if finite else runs[0]
    start = runs[0]["start_value"] if own or search_best is None else search_best
    projected = own and not np.allclose(space.to_p(params_of(space, space.p0)), space.p0, rtol=1e-12, atol=0.0)
    widths = ", ".join(f"{d:g}" for d in surrogate.model.widths)
    return {
        "start_projected": projected,
        "start_value": start,
        "end_value": best["end_value"],
        "iterations": best["iterations"],
        "evaluations": sum(int(r["evaluations"]) for r in runs),
        "message": best["stop_reason"],
        "converged": best["converged"],
        "improved": best["improved"],
        "method": f"{REFINE_LABELS[surrogate.model.kind]}, widths {widths}; unsmoothed cost recorded",
        "surrogate": surrogate.model.kind,
        "from": "study gains" if own else "best trial",
        "starts": [
            {
                k: r[k]
                for k in (
                    "start_value",
                    "end_value",
                    "converged",
                    "improved",
                    "stop_reason",
                    "stages",
                    "evaluations",
                    "gradient_fallbacks",
                    "nonfinite_penalties",
                )
            }
            for r in runs
        ],
    }


def with_refine_only(spec: TuningSpec) -> TuningSpec:
    """``spec`` with no search trials (refinement from the study's own gains)."""
    return dataclasses.replace(spec, trials=0)
