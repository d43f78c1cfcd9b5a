"""The tuning cost as compiled CasADi Functions: batched values and exact gradients.

cost = sum_c w_c metric_c + effort_weight * sum effort + chatter_weight * sum chatter,
metric = RMSE or MAE of Table 1 (z in m, angles in deg).  Robust mode: the
statistic (mean or CVaR) of the cost over fixed Monte Carlo draws (common
random numbers: the same draws for every trial).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.analysis.metrics import TrackingMetrics
from workbench.model.plant import TRACKED
from workbench.simulation.batch import default_threads
from workbench.simulation.domain import TILT_LIMIT
from workbench.simulation.lanes import LaneReduction, lane_reduction, worth_lanes
from workbench.study.build import Experiment
from workbench.tuning.space import SearchSpace
from workbench.tuning.spec import TuningSpec


@dataclass(frozen=True)
class Evaluation:
    value: float | None  # the (statistic of the) cost; None if failed
    effort: float | None
    reason: str | None = None  # why it failed


@dataclass(frozen=True)
class CostModel:
    experiment: Experiment
    spec: TuningSpec
    draws: np.ndarray  # (nw, K): the columns of w every trial is evaluated on
    metrics: TrackingMetrics = field(init=False)
    function: ca.Function = field(init=False)  # (x0, p, w) -> (cost, effort, tilt)
    # (columns, threads) -> threaded map, made once (a new map per batch costs ~50 ms)
    _maps: dict[tuple[int, int], ca.Function] = field(init=False, default_factory=dict, repr=False, compare=False)
    # the cost over SIMD lanes (workbench.simulation.lanes), made at the first evaluate; [None]: none
    _lanes: list[LaneReduction | None] = field(init=False, default_factory=list, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "metrics", TrackingMetrics(self.experiment.simulation))
        sim = self.experiment.simulation.function
        x0, p, w = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p", "w"))
        fn = ca.Function("cost", [x0, p, w], list(self.symbolic(x0, p, w)), ["x0", "p", "w"],
                         ["cost", "effort", "tilt"])
        object.__setattr__(self, "function", fn)

    def symbolic(self, x0: ca.MX, p: ca.MX, w: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """``(cost, effort, tilt)`` as MX expressions (inline: see TrackingMetrics.symbolic)."""
        out = self.metrics.symbolic(x0, p, w)
        weights = ca.DM([self.spec.channel_weights()[c] for c in TRACKED])
        effort = ca.sum1(out["effort"])
        cost = ca.dot(weights, out[self.spec.objective]) + self.spec.chatter_weight * ca.sum1(out["chatter"])
        if not self.spec.multi_objective:
            cost = cost + self.spec.effort_weight * effort
        return cost, effort, out["tilt"]

    def evaluate(self, P: np.ndarray, threads: int | None = None) -> list[Evaluation]:
        """Every column of ``P`` on every draw: threads x SIMD lanes when there is a lane kernel,
        else one threaded map of the scalar kernel."""
        n, k = P.shape[1], self.draws.shape[1]
        cols = n * k
        threads = min(threads or default_threads(), cols)
        Pk = np.repeat(P, k, axis=1)
        Wk = np.tile(self.draws, (1, n))
        if not self._lanes and worth_lanes(cols, threads):
            self._lanes.append(lane_reduction(self.experiment.simulation, self.symbolic))
        if self._lanes and self._lanes[0] is not None and worth_lanes(cols, threads):
            values = self._lanes[0](self.experiment.x0, Pk, Wk, threads)
        else:
            if (cols, threads) not in self._maps:
                self._maps[(cols, threads)] = self.function.map(cols, "thread", threads)
            values = self._maps[(cols, threads)](self.experiment.x0, Pk, Wk)
        cost, effort, tilt = (np.asarray(v).reshape(n, k) for v in values)
        return [self._statistic(cost[i], effort[i], tilt[i]) for i in range(n)]

    def _statistic(self, cost: np.ndarray, effort: np.ndarray, tilt: np.ndarray) -> Evaluation:
        if not (np.all(np.isfinite(cost)) and np.all(np.isfinite(tilt))):
            return Evaluation(None, None, "non-finite simulation (diverged)")
        if np.any(tilt >= TILT_LIMIT):
            return Evaluation(None, None, f"left the domain: max(|phi|, |theta|) = {tilt.max():.3g} >= pi/2")
        idx = self.selected(cost)
        return Evaluation(float(cost[idx].mean()), float(effort.mean()))

    def selected(self, cost: np.ndarray) -> np.ndarray:
        """Indices of the draws the statistic averages: all (mean) or the worst tail (CVaR)."""
        level = self.spec.robust.cvar_level if self.spec.robust is not None else None
        if level is None:
            return np.arange(cost.size)
        m = max(1, math.ceil((1 - level) * cost.size))
        return np.argsort(cost)[-m:]

    def gradient_function(self, space: SearchSpace) -> ca.Function:
        """``(theta, w) -> (cost, d cost / d theta)`` in the tuned coordinates (reverse mode)."""
        theta = ca.MX.sym("theta", len(space.dims))
        w = ca.MX.sym("w", self.draws.shape[0])
        cost = self.symbolic(ca.MX(ca.DM(self.experiment.x0)), space.symbolic()(theta), w)[0]
        return ca.Function("cost_gradient", [theta, w], [cost, ca.gradient(cost, theta)], ["theta", "w"],
                           ["cost", "gradient"])
