"""Fixed-step classical RK4 over the whole horizon as one CasADi Function.

The closed-loop ODE (controller included) is evaluated at every RK4 stage; one
call returns the trajectory on the grid ``t_k = k dt, k = 0..N`` and every named
signal: a native loop over a generated step function when a C compiler is
there, else a chain of unrolled SX blocks on CasADi's VM.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.loop.closed_loop import ClosedLoop
from workbench.model.parameters import ParameterError
from workbench.simulation.compile import JitConfig
from workbench.simulation.hold import CLOCK, controller_rows, in_force, loop_hold_adjoint
from workbench.simulation.native import horizon_kernel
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
        return round(self.duration / self.dt)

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


def step_function(model: ClosedLoop, dt: float) -> ca.Function:
    """``(x, t, p, w) -> (x_next, y)``: one RK4 step and the signals at its start.

    Dense outputs (structurally zero signals, e.g. d1 = 0, as stored zeros) and common
    subexpressions merged (``casadi.cse``: the two mid-point stages share their
    reference evaluations).  Under flight
    conditions the step of :class:`~workbench.model.conditions.FlightModel`, with the per-step
    input ``v``: ``(x, t, p, w, v) -> (x_next, y)``."""
    if model.flight is not None:
        return model.flight.step(dt)
    step = rk4_step(model.ode, dt)
    x, t, p, w = step.sx_in()
    outs = ca.cse([ca.densify(step(x, t, p, w)), ca.densify(model.outputs(t, x, p, w))])
    return ca.Function("rk4_step_y", [x, t, p, w], outs, ["x", "t", "p", "w"], ["x_next", "y"])


# Without a C compiler (CasADi's VM) the horizon is a chain of SX blocks of this many steps, joined
# by one horzcat: it builds and evaluates faster than a mapaccum over the horizon (docs: performance).
BLOCK_STEPS = 20


def stepped(step: ca.Function) -> bool:
    """Whether ``step`` takes the per-step input ``v`` (flight conditions with ``nv > 0``)."""
    return step.n_in() == 5


def block(step: ca.Function, k: int) -> ca.Function:
    """``k`` steps of ``step_function`` as one SX function ``(x, T[1 x k], p, w[, V[nv x k]]) -> (X_next, Y)``.

    ``X_next`` holds the states after each step, ``Y`` the signals at the
    points ``T`` (the state before each step); column ``j`` of ``V`` is step ``j``'s input."""
    x, p, w = (ca.SX.sym(n, step.size_in(n)) for n in ("x", "p", "w"))
    T = ca.SX.sym("T", 1, k)
    V = ca.SX.sym("V", step.size1_in(4) if stepped(step) else 0, k)
    xs, ys, xk = [], [], x
    for j in range(k):
        xk, y = step(xk, T[0, j], p, w, *([V[:, j]] if stepped(step) else []))
        xs.append(xk)
        ys.append(y)
    ins, names = [x, T, p, w, V], ["x", "T", "p", "w", "V"]
    n = 5 if stepped(step) else 4
    return ca.Function(f"rk4_block{k}", ins[:n], [ca.horzcat(*xs), ca.horzcat(*ys)], names[:n], ["X_next", "Y"])


def block_chain(step: ca.Function, grid: np.ndarray) -> ca.Function:
    """The VM's ``simulate(x0, p, w[, V]) -> (X, Y)``: blocks of ``BLOCK_STEPS`` chained in MX."""
    x0, p, w = (ca.MX.sym(n, step.size_in(n)) for n in ("x", "p", "w"))
    V = ca.MX.sym("V", step.size1_in(4) if stepped(step) else 0, grid.size)
    extra = (lambda a, b: [V[:, a:b]]) if stepped(step) else (lambda a, b: [])
    blocks: dict[int, ca.Function] = {}
    xs, ys, x = [x0], [], x0
    for start in range(0, grid.size - 1, BLOCK_STEPS):
        stop = min(start + BLOCK_STEPS, grid.size - 1)
        times = grid[start:stop]
        if times.size not in blocks:
            blocks[times.size] = block(step, times.size)
        X_next, Y = blocks[times.size](x, ca.DM(times).T, p, w, *extra(start, stop))
        xs.append(X_next)
        ys.append(Y)
        x = X_next[:, -1]
    ys.append(step(x, grid[-1], p, w, *extra(grid.size - 1, grid.size))[1])
    ins, names = ([x0, p, w, V], ["x0", "p", "w", "V"]) if stepped(step) else ([x0, p, w], ["x0", "p", "w"])
    return ca.Function("simulate", ins, [ca.horzcat(*xs), ca.horzcat(*ys)], names, ["X", "Y"])


@dataclass(frozen=True)
class Simulation:
    """``simulate(x0, p, w) -> (X, Y)``: states and signals on the whole grid.

    ``kernel`` is the native horizon loop ``sim(x0, T, p, w[, V])`` (workbench.simulation.native)
    when a C compiler is available, else None and ``function`` is a chain of SX blocks on
    CasADi's VM; both give the same numbers and the same exact derivatives.

    Under flight conditions with per-step inputs (``model.nv > 0``) ``inputs`` is the nominal
    ``V`` (nv x (N+1): sample clock, noise draws), used wherever no other ``V`` is given, so every
    graph built on ``(x0, p, w)`` (metrics, cost, gradients) runs at these fixed draws."""

    model: ClosedLoop
    horizon: Horizon
    inputs: np.ndarray | None = None
    function: ca.Function = field(init=False)
    kernel: ca.Function | None = field(init=False)
    # with per-step inputs: the SX block chain, the VM evaluation and derivatives of the native kernel
    _chain: ca.Function = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m, grid = self.model, self.horizon.grid
        if m.nv and (self.inputs is None or np.shape(self.inputs) != (m.nv, grid.size)):
            raise ValueError(f"the model takes per-step inputs {m.input_names}: inputs must be {m.nv} x {grid.size}")
        step = step_function(m, self.horizon.dt)
        kernel = horizon_kernel(step, self.horizon.steps, JitConfig.from_env(), hold=loop_hold_adjoint(m, step))
        object.__setattr__(self, "kernel", kernel)
        x0, p, w = (ca.MX.sym(n, step.size_in(n)) for n in ("x", "p", "w"))
        if kernel is None:
            chain = block_chain(step, grid)
            f = (
                ca.Function("simulate", [x0, p, w], list(chain(x0, p, w, self._nominal_inputs())), ["x0", "p", "w"], ["X", "Y"])
                if m.nv
                else chain
            )
            object.__setattr__(self, "_chain", chain)
        else:
            f = ca.Function("simulate", [x0, p, w], list(self.symbolic(x0, p, w)), ["x0", "p", "w"], ["X", "Y"])
        assert not f.has_free()
        object.__setattr__(self, "function", f)

    def symbolic(self, x0: ca.MX, p: ca.MX, w: ca.MX, V: ca.MX | None = None) -> tuple[ca.MX, ca.MX]:
        """``(X, Y)`` as MX expressions of ``x0, p, w`` (and ``V``, default the nominal inputs), for graphs
        built on the simulation (metrics, batches): the native loop is called directly, not through a
        nested Function (one copy less)."""
        extra = [self._nominal_inputs() if V is None else V] if self.model.nv else []
        if self.kernel is None:
            X, Y = self._chain(x0, p, w, *extra) if self.model.nv else self.function(x0, p, w)
            return X, Y
        X, Y = self.kernel(x0, ca.DM(self.horizon.grid).T, p, w, *extra)
        return X, Y

    def _nominal_inputs(self) -> ca.DM:
        assert self.inputs is not None
        return ca.DM(np.asarray(self.inputs, dtype=float))

    @property
    def backend(self) -> str:
        return "vm" if self.kernel is None else "native"

    def run(self, x0: np.ndarray, p: np.ndarray, w: np.ndarray | None = None, V: np.ndarray | None = None) -> Trajectory:
        """Evaluate the simulation (the native loop directly, when there is one) and name its rows;
        ``V``: per-step inputs of this run (default the nominal ``inputs``).  On hold steps the controller's
        signals are those of the last sample, the law in force (:func:`~workbench.simulation.hold.in_force`).

        ``p`` is checked against every declared interval and condition first (the rules a study
        file's gains meet): a broken rule raises :class:`~workbench.model.parameters.ParameterError`."""
        layout = self.model.layout
        if np.asarray(p).size != layout.size:
            raise ParameterError("p", f"p has {np.asarray(p).size} entries, the layout {layout.size}")
        layout.validate(layout.values(p))
        w = np.zeros(0) if w is None else w
        inputs = self.inputs if V is None else V
        extra = (inputs,) if self.model.nv else ()
        if self.kernel is None:
            f = self._chain if self.model.nv else self.function
            X, Y = evaluate_dense(f, (x0, p, w, *extra))
        else:
            X, Y = evaluate_dense(self.kernel, (x0, self.horizon.grid, p, w, *extra))
        rows = controller_rows(self.model)
        if rows is not None and inputs is not None:  # a sampled loop has per-step inputs (the clock)
            Y = in_force(Y, np.asarray(inputs)[CLOCK], rows)
        return Trajectory(
            t=self.horizon.grid,
            states=X,
            signals=Y,
            state_names=self.model.state_names,
            signal_names=self.model.signal_names,
        )


class DenseCall:
    """``f`` (dense inputs and outputs) called on numpy arrays, its results written straight into numpy.

    The usual call returns DMs whose conversion to numpy costs more than the whole
    compiled simulation; a function buffer does not copy.
    The buffer (and its work arrays) is made once and reused: the returned arrays are
    views of it, valid until the next call."""

    def __init__(self, f: ca.Function) -> None:
        self.f = f
        self.dense = all(f.sparsity_out(i).is_dense() for i in range(f.n_out()))
        self.outs = [np.empty((f.size2_out(i), f.size1_out(i))) for i in range(f.n_out())]
        self.buffer: ca.FunctionBuffer | None = None
        self.evaluate: Callable[[], None] | None = None
        if self.dense:
            self.buffer, self.evaluate = f.buffer()
            for i, a in enumerate(self.outs):
                # casadi's stub lists the C++ size argument the Python binding takes from the memoryview;
                # numpy's stubs give ndarray the buffer protocol only from Python 3.12 on
                self.buffer.set_res(i, memoryview(a))  # type: ignore[call-arg, arg-type]

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        f, ins = self.f, []
        for i, a in enumerate(args):
            a = np.asarray(a, dtype=float)
            if a.size != f.nnz_in(i):
                raise ValueError(f"input {f.name_in(i)}: expected {f.nnz_in(i)} values, got {a.size}")
            ins.append(np.ascontiguousarray(a.reshape(f.size1_in(i), f.size2_in(i)).T))  # column-major
        buffer, evaluate = self.buffer, self.evaluate
        if buffer is None or evaluate is None:  # not dense
            out = f(*ins)
            return [np.asarray(o) for o in (out if isinstance(out, (list, tuple)) else [out])]
        for i, a in enumerate(ins):
            buffer.set_arg(i, memoryview(a))  # type: ignore[call-arg, arg-type]  # as set_res above
        evaluate()
        if buffer.ret() != 0:
            raise RuntimeError(f"evaluation of {f.name()} failed (return code {buffer.ret()})")
        return [a.T for a in self.outs]


def evaluate_dense(f: ca.Function, args: tuple[np.ndarray, ...]) -> list[np.ndarray]:
    """One call of ``f`` with fresh result arrays (see :class:`DenseCall`)."""
    return DenseCall(f)(*args)
