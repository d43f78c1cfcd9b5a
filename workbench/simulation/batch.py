"""Batched simulation: many (p, w) at once, threads x SIMD lanes.

With a C compiler and a vector ISA the runs go through the lane kernel (:mod:`workbench.simulation.lanes`),
else (or with ``WORKBENCH_LANES=0``, ``WORKBENCH_ISA=none``) each run is one scalar loop in a CasADi ``map``
over threads.  Only the
requested rows are returned, which keeps a Monte Carlo batch small in memory.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from workbench.simulation.lanes import LaneBatch, lane_batch, worth_lanes
from workbench.simulation.rk4 import DenseCall, Simulation

Progress = Callable[[int, int], None]  # (done, total)


def default_threads() -> int:
    return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class Batch:
    """``selected(x0, p, w[, V]) -> S``: the named state and signal rows of one run (``V``: its per-step
    inputs, an input only when the model has some)."""

    simulation: Simulation
    names: tuple[str, ...]
    lanes: bool = True  # use the lane kernel when there is one (False: the scalar kernel's map)
    lane: LaneBatch | None = field(init=False, repr=False, compare=False)
    # (runs per chunk, threads) -> the threaded map and its buffer, made once: building a map and
    # allocating its work arrays costs about 10 ms a run, as much as an eighth of the run itself
    _maps: dict[tuple[int, int], DenseCall] = field(init=False, default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "lane", lane_batch(self.simulation, self.names) if self.lanes else None)
        if self.lane is None:
            self.function  # noqa: B018 -- built now: a bad row name fails here, not at the first batch

    @cached_property
    def function(self) -> ca.Function:
        """The scalar kernel's ``selected(x0, p, w) -> S`` (built when first needed: the lane path does not)."""
        sim, model = self.simulation.function, self.simulation.model
        x0, p, w = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p", "w"))
        V = ca.MX.sym("V", model.nv, self.simulation.horizon.steps + 1)
        X, Y = self.simulation.symbolic(x0, p, w, V if model.nv else None)
        rows = []
        for n in self.names:
            if n in model.state_names:
                rows.append(X[model.state_names.index(n), :])
            elif n in model.signal_names:
                rows.append(Y[model.signal_names.index(n), :])
            else:
                raise KeyError(f"no state or signal named {n!r}")
        ins, names = ([x0, p, w, V], ["x0", "p", "w", "V"]) if model.nv else ([x0, p, w], ["x0", "p", "w"])
        return ca.Function("selected", ins, [ca.densify(ca.vertcat(*rows))], names, ["S"])

    @property
    def lane_width(self) -> int:
        """Runs per lane chunk (K), 1 without a lane kernel."""
        return 1 if self.lane is None else int(self.lane.kernel.lanes)

    def evaluate(
        self,
        x0: np.ndarray,
        p: np.ndarray,
        W: np.ndarray,
        threads: int | None = None,
        progress: Progress | None = None,
        chunk_per_thread: int = 1,
        V: np.ndarray | None = None,
        use_lanes: bool | None = None,
    ) -> np.ndarray:
        """Runs over the columns of ``W`` (and of ``p`` if it has as many): (runs, rows, N+1).

        ``use_lanes``: force the lane kernel on or off (default: when there are more runs than threads),
        so that a caller splitting one batch into blocks gets the same kernel, and the same bits, for
        every block.  ``V`` (runs, nv, N+1): each run's per-step inputs (default: the simulation's nominal ones for
        every run); ignored by a model without per-step inputs.

        Lane kernel: groups of ``threads`` chunks of K runs (each run's ``V`` in its lanes).
        Scalar kernel: chunks of ``threads * chunk_per_thread`` runs, one threaded map call each.  One run per
        thread per chunk was measured fastest (``workbench bench``): CasADi's map costs time and
        memory growing with its size (its output sparsity alone
        is rows x runs x (N+1) indices), and the runs of a chunk take equally long anyway."""
        W = np.atleast_2d(np.asarray(W, dtype=float))
        runs = W.shape[1]
        P = np.asarray(p, dtype=float)
        P = P[:, None] if P.ndim == 1 else P
        threads = threads or default_threads()
        points = self.simulation.horizon.steps + 1
        nv = self.simulation.model.nv
        if nv and V is not None and np.shape(V) != (runs, nv, points):
            raise ValueError(f"V must be (runs, nv, N+1) = ({runs}, {nv}, {points}), got {np.shape(V)}")
        if self.lane is not None and (worth_lanes(runs, threads) if use_lanes is None else use_lanes):
            nominal = np.asarray(self.simulation.inputs, dtype=float) if nv else None
            return self.lane(np.asarray(x0, dtype=float), P, W, threads, progress, V=(V if V is not None else nominal) if nv else None)
        chunk = max(1, threads * chunk_per_thread)
        out = np.empty((runs, len(self.names), points))
        for start in range(0, runs, chunk):
            n = min(chunk, runs - start)
            key = (n, min(threads, n))
            if key not in self._maps:
                self._maps[key] = DenseCall(self.function.map(n, "thread", key[1]))
            cols = slice(start, start + n)
            pc = np.repeat(P, n, axis=1) if P.shape[1] == 1 else P[:, cols]
            x0n = np.repeat(np.asarray(x0, dtype=float).reshape(-1, 1), n, axis=1)
            extra = (self._inputs(V, start, n),) if nv else ()
            # results written straight into numpy (a DM conversion costs as much as the runs)
            S = self._maps[key](x0n, pc, W[:, cols], *extra)[0]  # (rows, n (N+1)): the transpose of the reused buffer
            out[cols] = S.T.reshape(n, points, len(self.names)).transpose(0, 2, 1)  # one copy
            if progress is not None:
                progress(start + n, runs)
        return out

    def _inputs(self, V: np.ndarray | None, start: int, n: int) -> np.ndarray:
        """The map's ``V`` input for runs ``start .. start + n``: their inputs side by side (nv x n (N+1))."""
        if V is None:
            return np.tile(np.asarray(self.simulation.inputs, dtype=float), (1, n))
        return np.concatenate(list(V[start : start + n]), axis=1)


def select(batch_out: np.ndarray, names: Sequence[str], batch: Batch) -> np.ndarray:
    """Rows ``names`` of a batch result, shape (runs, len(names), N+1)."""
    return batch_out[:, [batch.names.index(n) for n in names], :]
