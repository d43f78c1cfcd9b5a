"""The tuning cost as compiled CasADi Functions: batched values and exact gradients.

cost = sum_c w_c metric_c + effort_weight * sum effort + chatter_weight * sum chatter, metric = RMSE or MAE
of Table 1 (z in m, angles in deg); robust mode: the mean or CVaR over fixed Monte Carlo draws (common
random numbers).  A draw is one column of ``CostModel.draws`` (:class:`DrawColumns`: the disturbances
``w``, and under uncertainty or noise the run's plant deviations and per-step inputs ``V``).  With
``[tuning.constraints]`` the same evaluation returns the constrained requirements over the draws
(the worst draw, or for a chance constraint the empirical quantile: :mod:`workbench.analysis.chance`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.analysis.chance import passes, value_over_draws
from workbench.analysis.metrics import TrackingMetrics
from workbench.analysis.montecarlo import FAULT_REPLAYS, RunDraws
from workbench.analysis.requirement_graphs import graph_requirement, is_graph
from workbench.analysis.requirements import (
    Requirement,
    hover_thrust_of,
    requirements,
    signals_needed,
    with_rotor_limits,
)
from workbench.analysis.run import replayed_fault
from workbench.control.registry import is_builtin
from workbench.model.plant import TRACKED
from workbench.simulation.batch import default_threads
from workbench.simulation.domain import beyond_tilt
from workbench.simulation.lanes import LaneReduction, lane_reduction, worth_lanes
from workbench.study.build import Experiment
from workbench.study.tuning_spec import TuningSpec, TuningSpecError
from workbench.tuning.space import SearchSpace


def draw_map(function: ca.Function, columns: int, threads: int | None, cache: dict[tuple[int, int], ca.Function]) -> ca.Function:
    """``function.map(columns, "thread", threads)`` made once per (columns, threads) and kept in ``cache``:
    the per-draw gradient functions over K draw columns in one call, K draws on every core (making a
    map costs ~50 ms, as much as a short gradient).  ``threads`` None: every core, at most ``columns``.

    >>> import casadi as ca
    >>> x = ca.MX.sym("x")
    >>> cache: dict = {}
    >>> f = draw_map(ca.Function("f", [x], [2 * x]), 3, 2, cache)
    >>> f([1.0, 2.0, 3.0]).full().tolist(), draw_map(ca.Function("g", [x], [x]), 3, 2, cache) is f
    ([[2.0, 4.0, 6.0]], True)
    """
    threads = max(1, min(threads or default_threads(), columns))
    if (columns, threads) not in cache:
        cache[(columns, threads)] = function.map(columns, "thread", threads)
    return cache[(columns, threads)]


@dataclass(frozen=True)
class Evaluation:
    value: float | None  # the (statistic of the) cost; None if failed
    effort: float | None
    reason: str | None = None  # why it failed
    requirements: dict[str, float | None] = field(default_factory=dict)  # constrained ones over the draws (value_over_draws)
    violations: tuple[float, ...] = ()  # per constraint, 0 when met (spec order)
    notes: dict[str, str] = field(default_factory=dict)  # why a constrained requirement is null
    passes: dict[str, int] = field(default_factory=dict)  # constrained ones: draws that meet the bound

    @property
    def feasible(self) -> bool:
        return self.value is not None and all(v == 0.0 for v in self.violations)


@dataclass(frozen=True)
class DrawColumns:
    """The rows of one draw column: ``disturbances`` entries of ``w``, then one value per name in
    ``deviations`` (``delta_<name>`` of ``p``), then ``V`` of shape ``inputs`` flattened column-major.

    >>> DrawColumns(2, ("delta_m",), (1, 3)).size
    6
    """

    disturbances: int
    deviations: tuple[str, ...] = ()
    inputs: tuple[int, int] | None = None  # (nv, N+1) when the column carries V

    @property
    def size(self) -> int:
        return self.disturbances + len(self.deviations) + (self.inputs[0] * self.inputs[1] if self.inputs else 0)

    def split(self, column: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX | None]:
        """``(w, deviations, V)`` of a symbolic column (``V`` None: the simulation's nominal inputs)."""
        a, b = self.disturbances, self.disturbances + len(self.deviations)
        V = None if self.inputs is None else ca.reshape(column[b:], *self.inputs)
        return column[:a], column[a:b], V


@dataclass(frozen=True)
class CostModel:
    experiment: Experiment
    spec: TuningSpec
    draws: np.ndarray  # (columns.size, K): the draw columns every trial is evaluated on
    columns: DrawColumns | None = None  # what a column holds; None: w alone
    metrics: TrackingMetrics = field(init=False)
    function: ca.Function = field(init=False)  # (x0, p, w) -> (cost, effort, tilt[, rows])
    graphed: tuple[str, ...] = field(init=False)  # constrained requirements computed in the graph
    rows: tuple[str, ...] = field(init=False)  # the signals the other constrained requirements read
    # (columns, threads) -> threaded map, made once (a new map per batch costs ~50 ms)
    _maps: dict[tuple[int, int], ca.Function] = field(init=False, default_factory=dict, repr=False, compare=False)
    # the cost over SIMD lanes (workbench.simulation.lanes), made at the first evaluate; [None]: none
    _lanes: list[LaneReduction | None] = field(init=False, default_factory=list, repr=False, compare=False)
    # non-finite draws of a plug-in law replayed so far (at most FAULT_REPLAYS, as the Monte Carlo's)
    _replays: list[int] = field(init=False, default_factory=lambda: [0], repr=False, compare=False)

    @classmethod
    def from_runs(cls, experiment: Experiment, spec: TuningSpec, runs: RunDraws) -> CostModel:
        """The cost over the draws of ``runs`` (:func:`workbench.analysis.montecarlo.run_draws`): their
        disturbances, and, where the experiment declares them, their plant deviations and inputs ``V``."""
        layout = experiment.model.layout
        names = tuple(n for n in layout.names if n.startswith("delta_"))
        blocks = [runs.W] + ([np.vstack([runs.P[layout.slice(n)] for n in names])] if names else [])
        shape = None
        if runs.V is not None and runs.V.shape[1]:
            shape = (int(runs.V.shape[1]), int(runs.V.shape[2]))
            blocks.append(np.column_stack([V.ravel(order="F") for V in runs.V]))
        columns = DrawColumns(int(runs.W.shape[0]), names, shape)
        return cls(experiment, spec, np.vstack(blocks), columns)

    def draw_parameters(self, p: np.ndarray) -> np.ndarray:
        """``P`` (len(p) x K): the parameters each draw simulates for the trial ``p`` (its plant deviations)."""
        P = np.repeat(np.asarray(p, dtype=float)[:, None], self.draws.shape[1], axis=1)
        if self.columns is not None:
            a = self.columns.disturbances
            for i, name in enumerate(self.columns.deviations):
                P[self.experiment.model.layout.slice(name)] = self.draws[a + i]
        return P

    def terms(self, x0: ca.MX, p: ca.MX, column: ca.MX) -> dict[str, ca.MX]:
        """The metrics (with ``X``, ``Y``) of the trial ``p`` on the draw ``column``, as MX."""
        if self.columns is None:
            return self.metrics.symbolic(x0, p, column)
        w, deviations, V = self.columns.split(column)
        layout = self.experiment.model.layout
        index = [layout.slice(n).start for n in self.columns.deviations]
        keep = np.ones(layout.size)
        keep[index] = 0.0
        place = np.zeros((layout.size, len(index)))
        place[index, np.arange(len(index))] = 1.0
        return self.metrics.symbolic(x0, ca.DM(keep) * p + ca.DM(place) @ deviations, w, V)

    def __post_init__(self) -> None:
        if self.draws.shape[0] != (self.columns.size if self.columns is not None else self.experiment.model.scenario.w.numel()):
            raise ValueError(f"draws have {self.draws.shape[0]} rows, a draw column {self.columns}")
        object.__setattr__(self, "metrics", TrackingMetrics(self.experiment.simulation))
        model = self.experiment.model
        known = set(model.state_names) | set(model.signal_names)
        for c in self.spec.constraints:
            missing = [r for r in signals_needed((c.name,)) if r not in known]
            if missing:
                raise TuningSpecError(
                    f'tuning.constraints."{c.name}"', f"needs the signal(s) {', '.join(missing)} (an [actuators] section)"
                )
        duration = self.experiment.simulation.horizon.duration
        graphed = tuple(c.name for c in self.spec.constraints if is_graph(c.name, duration, self.spec.requirements))
        object.__setattr__(self, "graphed", graphed)
        object.__setattr__(self, "rows", signals_needed(tuple(c.name for c in self.spec.constraints if c.name not in graphed)))
        sim = self.experiment.simulation.function
        x0, p = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p"))
        w = ca.MX.sym("w", self.draws.shape[0])
        names = ["cost", "effort", "tilt", *(["requirements"] if graphed else []), *(["rows"] if self.rows else [])]
        object.__setattr__(self, "function", ca.Function("cost", [x0, p, w], list(self.outputs(x0, p, w)), ["x0", "p", "w"], names))

    def outputs(self, x0: ca.MX, p: ca.MX, w: ca.MX) -> tuple[ca.MX, ...]:
        """``(cost, effort, tilt[, requirements][, rows])`` of one draw as MX, over one simulation: the
        graph that :attr:`function` compiles and the lane kernel evaluates.  ``requirements``: the
        values of :attr:`graphed` (:func:`~workbench.analysis.requirement_graphs.graph_requirement`,
        with the trial's rotor limits and hover thrust from ``p``); ``rows``: the trajectory rows the
        other constrained requirements read (``len(rows) x N+1``), for their numpy definitions."""
        terms = self.terms(x0, p, w)
        out: tuple[ca.MX, ...] = self.cost_terms(terms)
        if self.graphed:
            layout = self.experiment.model.layout
            limits = (p[layout.slice("T_min")], p[layout.slice("T_max")]) if "T_max" in layout.names else None
            hover = p[layout.slice("m")] * p[layout.slice("g")]
            rows = self.row_exprs(terms, signals_needed(self.graphed))
            t = self.experiment.simulation.horizon.grid
            out = (*out, ca.vertcat(*[graph_requirement(n, t, rows, hover, self.spec.requirements, limits) for n in self.graphed]))
        if self.rows:
            out = (*out, ca.densify(ca.vertcat(*self.row_exprs(terms).values())))
        return out

    def row_exprs(self, terms: dict[str, ca.MX], names: tuple[str, ...] | None = None) -> dict[str, ca.MX]:
        """The named state/signal rows (1 x N+1) of the simulated ``X``, ``Y`` in ``terms``."""
        model = self.experiment.model
        return {
            r: terms["X"][model.state_names.index(r), :] if r in model.state_names else terms["Y"][model.signal_names.index(r), :]
            for r in (self.rows if names is None else names)
        }

    @property
    def hover_thrust(self) -> float:
        """``m g`` of the experiment's plant (N): the reference of ``rms.uF``."""
        return hover_thrust_of(self.experiment.model.layout, self.experiment.p)

    def symbolic(self, x0: ca.MX, p: ca.MX, w: ca.MX) -> tuple[ca.MX, ca.MX, ca.MX]:
        """``(cost, effort, tilt)`` as MX expressions (inline: see TrackingMetrics.symbolic)."""
        return self.cost_terms(self.terms(x0, p, w))

    def cost_terms(self, out: dict[str, ca.MX]) -> tuple[ca.MX, ca.MX, ca.MX]:
        """``(cost, effort, tilt)`` from the metric expressions: the cost weighs them by
        :meth:`TuningSpec.metric_weights` (a metric whose weights are all 0 is left out of the graph)."""
        weights = self.spec.metric_weights()
        cost = ca.dot(ca.DM([weights[f"{self.spec.objective}.{c}"] for c in TRACKED]), out[self.spec.objective])
        for metric in ("chatter", "effort"):  # the other terms metric_weights declares, in the cost's order
            w = [weights.get(f"{metric}.{c}", 0.0) for c in TRACKED]
            if any(w):
                cost = cost + ca.dot(ca.DM(w), out[metric])
        return cost, ca.sum1(out["effort"]), out["tilt"]

    def evaluate(self, P: np.ndarray, threads: int | None = None) -> list[Evaluation]:
        """Every column of ``P`` on every draw: threads x SIMD lanes when there is a lane kernel,
        else one threaded map of the scalar kernel."""
        n, k = P.shape[1], self.draws.shape[1]
        cols = n * k
        threads = min(threads or default_threads(), cols)
        Pk = np.repeat(P, k, axis=1)
        Wk = np.tile(self.draws, (1, n))
        points = self.experiment.simulation.horizon.grid.size
        lanes_ok = worth_lanes(cols, threads)
        if lanes_ok and not self._lanes:
            self._lanes.append(lane_reduction(self.experiment.simulation, self.outputs, self.draws.shape[0]))
        reduction = self._lanes[0] if lanes_ok else None
        on_lanes = reduction is not None
        if reduction is not None:
            res = [
                np.asarray(r).T
                for r in reduction(self.experiment.x0, Pk, Wk, threads, V=self._inputs(Wk), simulated=self._simulated(P, Wk))
            ]
        else:
            if (cols, threads) not in self._maps:
                self._maps[(cols, threads)] = self.function.map(cols, "thread", threads)
            res = [np.asarray(r) for r in self._maps[(cols, threads)](self.experiment.x0, Pk, Wk)]
        cost, effort, tilt = (v.reshape(n, k) for v in res[:3])
        graphed = res[3] if self.graphed else None  # (len(graphed), cols)
        rows = None  # (len(self.rows), cols, N+1)
        if self.rows:  # each run's (rows x N+1) matrix, column-major: lanes give it as a column, the map side by side
            last = res[-1]
            rows = (
                last.T.reshape(cols, points, len(self.rows)).transpose(2, 0, 1) if on_lanes else last.reshape(len(self.rows), cols, points)
            )
        draws = [slice(i * k, (i + 1) * k) for i in range(n)]
        for i in range(n):
            self._check_law(P[:, i], cost[i], tilt[i])
        return [
            self._statistic(
                cost[i], effort[i], tilt[i], P[:, i], None if graphed is None else graphed[:, d], None if rows is None else rows[:, d, :]
            )
            for i, d in enumerate(draws)
        ]

    def _check_law(self, p: np.ndarray, cost: np.ndarray, tilt: np.ndarray) -> None:
        """Raise the plug-in law's :class:`~workbench.errors.ControllerError` if the first non-finite draw
        of the trial ``p`` is its fault (:func:`~workbench.analysis.run.replayed_fault`), not a divergence."""
        if is_builtin(self.experiment.kind) or self._replays[0] >= FAULT_REPLAYS:
            return
        bad = np.flatnonzero(~(np.isfinite(cost) & np.isfinite(tilt)))
        if not bad.size:
            return
        self._replays[0] += 1
        j = int(bad[0])
        column = self.draws[:, j : j + 1]
        V = self._inputs(column)
        w = column[:, 0] if self.columns is None else column[: self.columns.disturbances, 0]
        ps = self.draw_parameters(p)[:, j]
        fault = replayed_fault(self.experiment, ps, w, None if V is None or V.ndim == 2 else V[0])
        if fault is not None:
            raise fault

    @property
    def kernel(self) -> str:
        """``"lanes"`` once an evaluation ran on the SIMD lane kernel, else ``"scalar"``."""
        return "lanes" if self._lanes and self._lanes[0] is not None else "scalar"

    def _simulated(self, P: np.ndarray, Wk: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The ``(p, w)`` the simulation of each (trial, draw) column receives, when a draw column
        carries more than ``w`` (:meth:`terms` places its plant deviations into ``p``); else None."""
        if self.columns is None:
            return None
        Ps = np.hstack([self.draw_parameters(P[:, i]) for i in range(P.shape[1])])
        return Ps, Wk[: self.columns.disturbances]

    def _inputs(self, Wk: np.ndarray) -> np.ndarray | None:
        """The per-step inputs ``V`` (cols, nv, N+1) of the draw columns ``Wk`` for the lane kernel:
        each column's own (robust draws under [sensors], flattened column-major) or the simulation's
        nominal ones; None for a model without per-step inputs."""
        nv = self.experiment.model.nv
        if not nv:
            return None
        if self.columns is None or self.columns.inputs is None:
            return np.asarray(self.experiment.simulation.inputs, dtype=float)
        start = self.columns.disturbances + len(self.columns.deviations)
        return Wk[start:].T.reshape(Wk.shape[1], self.columns.inputs[1], nv).transpose(0, 2, 1)

    def _statistic(
        self,
        cost: np.ndarray,
        effort: np.ndarray,
        tilt: np.ndarray,
        p: np.ndarray,
        graphed: np.ndarray | None = None,
        rows: np.ndarray | None = None,
    ) -> Evaluation:
        if not (np.all(np.isfinite(cost)) and np.all(np.isfinite(tilt))):
            return Evaluation(None, None, "non-finite simulation (diverged)")
        if np.any(beyond_tilt(tilt)):
            return Evaluation(None, None, f"left the domain: max(|phi|, |theta|) = {tilt.max():.3g} >= pi/2")
        idx = self.selected(cost)
        reqs, viol, notes, met = self._constraints(p, graphed, rows)
        return Evaluation(float(cost[idx].mean()), float(effort.mean()), requirements=reqs, violations=viol, notes=notes, passes=met)

    def _constraints(
        self, p: np.ndarray, graphed: np.ndarray | None, rows: np.ndarray | None
    ) -> tuple[dict[str, float | None], tuple[float, ...], dict, dict[str, int]]:
        """The constrained requirements over the draws (:func:`~workbench.analysis.chance.value_over_draws`),
        their violations, notes and pass counts: the graphed ones as the
        graph computed them (``graphed``: one column per draw), the others by their numpy definitions
        from the rows of each draw of the trial ``p`` (its rotor limits and hover thrust count)."""
        if not self.spec.constraints:
            return {}, (), {}, {}
        per_draw: list[dict[str, Requirement]] = [{} for _ in range(self.draws.shape[1])]
        if graphed is not None:
            for i, name in enumerate(self.graphed):
                for j in range(graphed.shape[1]):
                    per_draw[j][name] = Requirement(float(graphed[i, j]))
        if rows is not None:
            t = self.experiment.simulation.horizon.grid
            layout = self.experiment.model.layout
            hover = hover_thrust_of(layout, p)  # the trial's nominal plant, once per trial, not per draw
            settings = with_rotor_limits(self.spec.requirements, layout, p)
            for j in range(rows.shape[1]):
                per_draw[j].update(requirements(t, dict(zip(self.rows, rows[:, j, :])), hover, settings))
        reqs, notes, met = {}, {}, {}
        for c in self.spec.constraints:
            draw_values = [r[c.name].value for r in per_draw]
            reqs[c.name], met[c.name] = value_over_draws(c, draw_values), passes(c, draw_values)
            why = [r[c.name].reason for r in per_draw if r[c.name].value is None and r[c.name].reason]
            if why:
                notes[c.name] = why[0]
        return reqs, tuple(c.violation(reqs[c.name]) for c in self.spec.constraints), notes, met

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
        return ca.Function("cost_gradient", [theta, w], [cost, ca.gradient(cost, theta)], ["theta", "w"], ["cost", "gradient"])
