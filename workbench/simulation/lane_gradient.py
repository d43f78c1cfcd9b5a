"""Value and gradient of a graph over one run's simulation, for many runs, on SIMD lanes.

:class:`LaneGradient` is to the gradient what :class:`~workbench.simulation.lanes.LaneReduction` is to
the value (the tuning cost): a lane forward pass, the cut graph's reverse per run, K discrete adjoint
sweeps at once, and the chain back through the call's inputs.  Every number comes from generated code
of CasADi Functions; numpy only scatters and adds.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.simulation.lanes import (
    STATE,
    TIME,
    CompiledGraph,
    CutGraph,
    LaneAdjoint,
    LaneBatch,
    LaneConfig,
    compile_graph,
    cut_graph,
    lane_adjoint,
    lane_batch,
    lane_major,
)
from workbench.simulation.rk4 import Simulation, step_function

# Lane gradients agree with the scalar adjoint (ca.gradient through the native loop) to this on the
# test horizons (<= 1 s), as :func:`relative_difference`.
LANE_GRADIENT_RTOL = 1e-12
# The scale floor of relative_difference: an entry a thousand times below the largest one (a
# near-zero component) is judged against 1e-3 of the largest, not against itself.
LANE_GRADIENT_FLOOR = 1e-3


def relative_difference(got: np.ndarray, want: np.ndarray) -> float:
    """``max |got - want| / max(|want|, LANE_GRADIENT_FLOOR * max |want|)``: the agreement measure of
    lane gradients with the scalar ones (per row when 2-d: each run's gradient on its own scale).

    >>> relative_difference(np.array([1.0, 1e-9]), np.array([1.0, 0.0]))
    1e-06
    """
    got, want = np.atleast_2d(got), np.atleast_2d(want)
    floor = LANE_GRADIENT_FLOOR * np.max(np.abs(want), axis=1, keepdims=True)
    scale = np.maximum(np.abs(want), np.maximum(floor, 1e-300))
    return float(np.max(np.abs(got - want) / scale))


@dataclass(frozen=True)
class LaneGradient:
    """``(values, d value/d p, d value/d w)`` of a scalar graph ``build(x0, p, w)`` over one run's
    simulation, for every column of ``P`` and ``W``, chunk by chunk in the worker threads of a
    :class:`~workbench.simulation.lanes.LaneBatch`:

    1. the lane forward pass gives each run's used rows of ``X`` and ``Y`` (``CutGraph.selection``);
    2. per run, the reverse of the cut graph (generated to C) gives the value, the seeds on those rows
       and the graph's direct ``adj_x0``, ``adj_p``, ``adj_w`` (metric weights, rotor limits, ...);
    3. the seeds, scattered into ``adj_X`` and ``adj_Y``, go to K discrete adjoint sweeps at once
       (:meth:`~workbench.simulation.lanes.LaneAdjoint.chunk`), each run with its own ``V``;
    4. the simulation's adjoints go back through what the call receives (``CutGraph.inputs``) and add
       to the direct terms.
    """

    cut: CutGraph
    batch: LaneBatch
    adjoint: LaneAdjoint
    reverse: CompiledGraph  # (rows..., x0, p, w) -> (value, adj of each row..., adj_x0, adj_p, adj_w), dense
    chain: ca.Function  # (x0, p, w, adj of the call's x0, T, p, w) -> (adj_x0, adj_p, adj_w)
    nx: int
    ny: int
    # runs -> serial maps of cut.inputs and chain (making a map costs milliseconds)
    _maps: dict[tuple[str, int], ca.Function] = field(default_factory=dict, repr=False, compare=False)

    def _map(self, f: ca.Function, runs: int) -> ca.Function:
        key = (f.name(), runs)
        if key not in self._maps:
            self._maps[key] = f.map(runs)
        return self._maps[key]

    def __call__(self, x0: np.ndarray, P: np.ndarray, W: np.ndarray, threads: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Runs ``j``: the graph at ``(x0, P[:, j], W[:, j])`` (single columns broadcast).  Returns the
        values (runs,) and the gradients (runs, np) and (runs, nw) of the graph's ``p`` and ``w``."""
        P, W = (np.asarray(a, dtype=float) for a in (P, W))
        P, W = (a[:, None] if a.ndim == 1 else a for a in (P, W))
        x0 = np.asarray(x0, dtype=float).reshape(-1, 1)
        runs = max(P.shape[1], W.shape[1])
        P, W = (np.broadcast_to(a, (a.shape[0], runs)) for a in (P, W))
        # what the simulation receives: (x0, T, p, w) of each run, from the graph's own inputs
        sim_in = [np.asarray(a) for a in self._map(self.cut.inputs, runs)(x0, P, W)]
        sim_x0, sim_p, sim_w = sim_in[0], sim_in[2], sim_in[3]
        points = self.batch.grid.size
        per_step = len(sim_in) == 5  # (nv, runs (N+1)) side by side -> (runs, nv, N+1)
        sim_V = sim_in[4].reshape(sim_in[4].shape[0], runs, points).transpose(1, 0, 2) if per_step else None
        K = self.adjoint.lanes
        padded = -(-runs // K) * K
        take = np.minimum(np.arange(padded), runs - 1)
        graph_in = [lane_major(a, runs, take) for a in (x0, P, W)]
        grid = self.batch.grid
        f = self.reverse.function
        value = np.empty((padded, 1))
        n_rows = len(self.cut.x_rows) + len(self.cut.y_rows)
        direct = [np.empty((padded, f.nnz_out(1 + n_rows + i))) for i in range(3)]  # adj_x0, adj_p, adj_w of the graph
        through = [np.empty((padded, n)) for n in (self.nx, sim_p.shape[0], sim_w.shape[0])]  # of the call's
        through_V = np.zeros((padded, points, sim_V.shape[1])) if sim_V is not None else None  # (runs, N+1, nv)
        local = threading.local()
        # where each row's seed goes: (adj_X or adj_Y, the row's index there)
        targets = [(0, i) for i in self.cut.x_rows] + [(1, i) for i in self.cut.y_rows]

        def sweep(rows: slice, S: np.ndarray, inputs: list[np.ndarray]) -> None:
            if not hasattr(local, "adj"):  # this thread's seeds: the unused rows stay zero
                local.adj = (np.zeros((K, points, self.nx)), np.zeros((K, points, self.ny)))
                local.seeds = [np.empty(points) for _ in range(n_rows)]
            for j, r in enumerate(range(rows.start, rows.stop)):
                args = [*(S[j, i] for i in range(n_rows)), *(a[r] for a in graph_in)]
                self.reverse(args, [value[r], *local.seeds, *(d[r] for d in direct)])
                for (which, i), seed in zip(targets, local.seeds):
                    local.adj[which][j][:, i] = seed
            steps = {}
            if sim_V is not None:  # the chunk's V in the adjoint's layout, and where its adjoint goes
                steps = {"V": np.ascontiguousarray(sim_V[take[rows]].transpose(0, 2, 1)), "adj_V": np.zeros((K, points, sim_V.shape[1]))}
            a_x0, a_p, a_w = self.adjoint.chunk(inputs[0], grid, inputs[1], inputs[2], *local.adj, **steps)
            if through_V is not None:
                through_V[rows] = steps["adj_V"]
            for out, a in zip(through, (a_x0, a_p, a_w)):
                out[rows] = a

        self.batch(sim_x0, sim_p, sim_w, threads, after=sweep, V=sim_V)
        zero_T = np.zeros((1, points))
        seeds = [through[0][:runs].T, zero_T, through[1][:runs].T, through[2][:runs].T]
        if through_V is not None:  # (nv, runs (N+1)), as the map takes it
            seeds.append(through_V[:runs].transpose(2, 0, 1).reshape(through_V.shape[2], runs * points))
        chained = self._map(self.chain, runs)(x0, P, W, *seeds)
        grad_p = direct[1][:runs] + np.asarray(chained[1]).T
        grad_w = direct[2][:runs] + np.asarray(chained[2]).T
        return value[:runs, 0].copy(), grad_p, grad_w


def lane_gradient(
    simulation: Simulation, build: Callable[[ca.MX, ca.MX, ca.MX], ca.MX], w_size: int | None = None, lanes: LaneConfig | None = None
) -> LaneGradient | None:
    """:class:`LaneGradient` of the scalar ``build(x0, p, w)`` (MX, calling the simulation once; a step
    with per-step inputs too, each run's ``V`` made by the graph from its ``w`` or the nominal one); None
    without a lane kernel or lane adjoint, or for a graph that calls the simulation other than once:
    the caller keeps its threaded map of the scalar gradient.  ``w_size``: as for
    :func:`~workbench.simulation.lanes.lane_reduction`.  ``lanes``: the lane configuration of the
    adjoint (default from the environment, ``WORKBENCH_VECTOR_MATH`` included)."""
    step = step_function(simulation.model, simulation.horizon.dt)
    if simulation.kernel is None or step.name_in()[:4] != [STATE, TIME, "p", "w"]:
        return None
    cut = cut_graph(simulation, lambda x0, p, w: (build(x0, p, w),), w_size, name="rows_value")
    if cut is None or cut.function.nnz_out(0) != 1:
        return None
    batch = lane_batch(simulation, cut.selection)
    adjoint = lane_adjoint(step, simulation.horizon.steps, lanes=lanes)
    if batch is None or adjoint is None or batch.kernel.lanes != adjoint.lanes:
        return None
    f = cut.function
    sym = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    value = f(*sym)
    adj = f.reverse(1)(*sym, value, 1.0)
    reverse = ca.Function("rows_gradient", sym, [value, *(ca.densify(a) for a in adj)])
    library = compile_graph(reverse)
    if library is None:
        return None
    ins = cut.inputs
    gsym = [ca.MX.sym(ins.name_in(i), ins.sparsity_in(i)) for i in range(ins.n_in())]
    outs = ins(*gsym)
    seeds = [ca.MX.sym(f"adj_{i}", o.sparsity()) for i, o in enumerate(outs)]
    chain = ca.Function("chain", [*gsym, *seeds], [ca.densify(a) for a in ins.reverse(1)(*gsym, *outs, *seeds)])
    return LaneGradient(cut, batch, adjoint, CompiledGraph(library, reverse), chain, step.nnz_out(0), step.nnz_out(1))
