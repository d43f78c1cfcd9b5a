"""Fixed-step classical RK4 over the whole horizon as one CasADi Function.

The closed-loop ODE (controller included) is evaluated at every RK4 stage;
steps are unrolled in blocks chained over the horizon, so one call returns
the trajectory on the grid ``t_k = k dt, k = 0..N`` and every named signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.model.closed_loop import ClosedLoop
from workbench.simulation.compile import JitConfig, compile_function, jit_active
from workbench.simulation.result import Trajectory

# |duration/dt - N| below this counts as a whole number of steps (float round-off).
_STEP_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Horizon:
    """Simulation grid ``t_k = k dt``, ``k = 0..N``."""

    duration: float
    dt: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError("dt must be a positive number")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError("duration must be a positive number")
        ratio = self.duration / self.dt
        if abs(ratio - round(ratio)) > _STEP_TOLERANCE * max(1.0, ratio):
            raise ValueError(f"duration must be a whole multiple of dt ({ratio:.6g} steps)")

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def grid(self) -> np.ndarray:
        return np.arange(self.steps + 1) * self.dt


def rk4_step(ode: ca.Function, dt: float) -> ca.Function:
    """One classical RK4 step ``x(t) -> x(t + dt)`` of ``ode(t, x, p, w)``."""
    nx, npar, nw = ode.size1_in(1), ode.size1_in(2), ode.size1_in(3)
    x, t, p, w = ca.SX.sym("x", nx), ca.SX.sym("t"), ca.SX.sym("p", npar), ca.SX.sym("w", nw)
    k1 = ode(t, x, p, w)
    k2 = ode(t + dt / 2, x + dt / 2 * k1, p, w)
    k3 = ode(t + dt / 2, x + dt / 2 * k2, p, w)
    k4 = ode(t + dt, x + dt * k3, p, w)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_step", [x, t, p, w], [x_next], ["x", "t", "p", "w"], ["x_next"])


# RK4 steps unrolled inside one SX function; the horizon is a chain of such
# blocks.  Measured on the paper study (T = 30 s, dt = 1 ms): CasADi's mapaccum
# towers and a map over the stacked trajectory spend seconds handling wide
# matrices, while a chain of 1 500 block calls joined by one horzcat builds in
# under a second, evaluates in ~0.25 s and differentiates in reverse mode in ~1 s.
BLOCK_STEPS = 20
# Compiled blocks (workbench.simulation.compile) are shorter: gcc's time grows faster than
# linearly with the function's size.  Paper study, gcc 12, 2 cores (compile / native eval of
# 30 000 steps; the VM takes ~0.33 s): 20 steps -O0 6 s / no faster than the VM, -O1 24 s,
# -O2 35 s; 10 steps -O1 10.5 s / 0.15 s; 5 steps -O1 3.5-5 s / 0.14-0.2 s, -O2 5-6.7 s / 0.14 s,
# -O0 1.4 s / ~VM; 1-2 steps compile in 1-1.6 s but the 15-30 000-call MX chain builds in
# 2.4-3.6 s.  5 steps at -O1 gives the smallest cold + warm start of the compiled path.
COMPILED_BLOCK_STEPS = 5


def block(step: ca.Function, outputs: ca.Function, k: int) -> ca.Function:
    """``k`` RK4 steps as one SX function ``(x, T[1 x k], p, w) -> (X_next, Y)``.

    ``X_next`` holds the states after each step, ``Y`` the signals at the
    points ``T`` (the state before each step).
    """
    x, p, w = (ca.SX.sym(n, step.size_in(n)) for n in ("x", "p", "w"))
    T = ca.SX.sym("T", 1, k)
    xs, ys, xk = [], [], x
    for j in range(k):
        ys.append(outputs(T[0, j], xk, p, w))
        xk = step(xk, T[0, j], p, w)
        xs.append(xk)
    return ca.Function(f"rk4_block{k}", [x, T, p, w], [ca.horzcat(*xs), ca.horzcat(*ys)],
                       ["x", "T", "p", "w"], ["X_next", "Y"])


@dataclass(frozen=True)
class Simulation:
    """``simulate(x0, p, w) -> (X, Y)``: states and signals on the whole grid."""

    model: ClosedLoop
    horizon: Horizon
    function: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        m, grid = self.model, self.horizon.grid
        step = rk4_step(m.ode, self.horizon.dt)
        config = JitConfig.from_env()
        steps = COMPILED_BLOCK_STEPS if jit_active(config) else BLOCK_STEPS
        x0 = ca.MX.sym("x0", m.nx)
        p = ca.MX.sym("p", m.layout.size)
        w = ca.MX.sym("w", m.scenario.w.numel())
        blocks: dict[int, ca.Function] = {}
        xs, ys, x = [x0], [], x0
        for start in range(0, grid.size - 1, steps):
            times = grid[start: min(start + steps, grid.size - 1)]
            if times.size not in blocks:
                blocks[times.size] = compile_function(block(step, m.outputs, times.size), config)
            f = blocks[times.size]
            X_next, Y = f(x, ca.DM(times).T, p, w)
            xs.append(X_next)
            ys.append(Y)
            x = X_next[:, -1]
        ys.append(m.outputs(grid[-1], x, p, w))
        # Dense outputs (structurally zero signals, e.g. d1 = 0, as stored zeros): run() then
        # lets the function write straight into numpy arrays (no DM -> numpy conversion).
        f = ca.Function("simulate", [x0, p, w], [ca.densify(ca.horzcat(*xs)), ca.densify(ca.horzcat(*ys))],
                        ["x0", "p", "w"], ["X", "Y"])
        assert not f.has_free()
        object.__setattr__(self, "function", f)

    def run(self, x0: np.ndarray, p: np.ndarray, w: np.ndarray | None = None) -> Trajectory:
        """Evaluate the compiled simulation and name its rows."""
        X, Y = evaluate_dense(self.function, (x0, p, np.zeros(0) if w is None else w))
        return Trajectory(
            t=self.horizon.grid,
            states=X,
            signals=Y,
            state_names=self.model.state_names,
            signal_names=self.model.signal_names,
        )


def evaluate_dense(f: ca.Function, args: tuple[np.ndarray, ...]) -> list[np.ndarray]:
    """Evaluate ``f`` (dense inputs and outputs) writing its results directly into numpy arrays.

    The usual call returns DMs whose conversion to numpy costs more than the whole
    compiled simulation (0.18 s for the paper study); a function buffer does not copy."""
    ins = []
    for i, a in enumerate(args):
        a = np.asarray(a, dtype=float)
        if a.size != f.nnz_in(i):
            raise ValueError(f"input {f.name_in(i)}: expected {f.nnz_in(i)} values, got {a.size}")
        ins.append(np.ascontiguousarray(a.reshape(f.size1_in(i), f.size2_in(i)).T))  # column-major
    if not all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
        out = f(*ins)
        return [np.asarray(o) for o in (out if isinstance(out, (list, tuple)) else [out])]
    outs = [np.empty((f.size2_out(i), f.size1_out(i))) for i in range(f.n_out())]
    buf, evaluate = f.buffer()
    for i, a in enumerate(ins):
        buf.set_arg(i, memoryview(a))
    for i, a in enumerate(outs):
        buf.set_res(i, memoryview(a))
    evaluate()
    if buf.ret() != 0:
        raise RuntimeError(f"evaluation of {f.name()} failed (return code {buf.ret()})")
    return [a.T for a in outs]
