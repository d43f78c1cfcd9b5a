"""Forward-mode time series of the tracked states' sensitivities, ``∂y(t)/∂p`` (the figures of
``workbench sensitivity``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.model.plant import TRACKED
from workbench.sensitivity.linearised import CopyView
from workbench.simulation.rk4 import Simulation
from workbench.study.build import Experiment
from workbench.study.sensitivity_spec import EXACT, LINEARISED, SMOOTHED

# the loop a curve comes from (the unmodified simulation, the surrogate's, a linearised copy) and its p
Target = tuple[Simulation | CopyView, np.ndarray]


@dataclass(frozen=True)
class TrajectorySensitivities:
    """``∂y(t)/∂p_j`` of the tracked states y = (z, φ, θ, ψ), display units (m, deg) per unit of ``p_j``."""

    t: np.ndarray  # N+1
    slots: tuple[str, ...]  # k seeded slots
    values: np.ndarray  # k
    nominal: np.ndarray  # 4 x N+1
    derivative: np.ndarray  # k x 4 x N+1 (NaN rows: not trustworthy, not drawn)
    forward_build_s: float
    forward_run_s: float
    sources: tuple[str, ...] = ()  # per slot: "exact" | "smoothed" | "linearised" (the loop the curve comes from)

    @property
    def scaled(self) -> np.ndarray:
        """``p_j ∂y/∂p_j`` (k x 4 x N+1): change of y per relative change of the gain, comparable across gains."""
        return np.asarray(self.values[:, None, None] * self.derivative)


def trajectory_sensitivity_function(simulation: Simulation | CopyView, k: int, threads: int = 1) -> ca.Function:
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
    one = ca.Function(
        "direction",
        [x0, p, w, seed],
        [forward(x0, p, w, tracked(x0, p, w), ca.MX.zeros(x0.numel()), seed, ca.MX.zeros(w.numel()))],
        ["x0", "p", "w", "seed"],
        ["dY"],
    )
    batched = one.map(k, "thread", threads) if threads > 1 else one.map(k)
    S = ca.MX.sym("S", p.numel(), k)
    f = ca.Function("trajectory_sensitivity", [x0, p, w, S], [tracked(x0, p, w), batched(x0, p, w, S)], ["x0", "p", "w", "S"], ["Y", "dY"])
    assert not f.has_free()
    return f


def seeded_time_series(
    experiment: Experiment, slots: Sequence[str], targets: Mapping[str, Target], sources: Sequence[str], threads: int = 1
) -> TrajectorySensitivities:
    """``∂y(t)/∂p`` seeded with the unit vectors of ``slots``, slot ``j``'s curve from ``targets[sources[j]]``:
    one forward-mode evaluation per target used.  A curve that is not finite is NaN (not drawn)."""
    exp = experiment
    if not slots:
        raise ValueError("no slot to seed")
    names = exp.model.layout.slot_names()
    n = exp.simulation.horizon.steps + 1
    derivative = np.full((len(slots), len(TRACKED), n), np.nan)
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
    nominal, build_s, run_s = None, 0.0, 0.0
    for source in (EXACT, SMOOTHED, LINEARISED):
        rows = [j for j, s in enumerate(sources) if s == source]
        if not rows:
            continue
        target, p = targets[source]
        idx = [names.index(slots[j]) for j in rows]
        t0 = time.perf_counter()
        f = trajectory_sensitivity_function(target, len(idx), min(threads, len(idx)))
        build_s += time.perf_counter() - t0
        S = np.zeros((p.size, len(idx)))
        S[idx, range(len(idx))] = 1.0
        t0 = time.perf_counter()
        Y, dY = (np.asarray(v) for v in f(exp.x0, p, exp.w, S))
        run_s += time.perf_counter() - t0
        if source == EXACT or nominal is None:
            nominal = scale * Y
        block = scale * dY.reshape(len(TRACKED), len(idx), n).transpose(1, 0, 2)
        for r, j in enumerate(rows):
            derivative[j] = block[r] if np.all(np.isfinite(block[r])) else np.nan
    assert nominal is not None
    return TrajectorySensitivities(
        t=exp.simulation.horizon.grid,
        slots=tuple(slots),
        values=exp.p[[names.index(s) for s in slots]].copy(),
        nominal=nominal,
        derivative=derivative,
        forward_build_s=build_s,
        forward_run_s=run_s,
        sources=tuple(sources),
    )
