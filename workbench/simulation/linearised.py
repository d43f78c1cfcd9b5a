"""The unmodified loop, differentiated as the smoothed one: the linearised estimate of issue 11.

Where an ESO or filter error sits at round-off, ``d|x|^b/dx = b|x|^(b-1)`` (b < 1) multiplies the
tangent at every step and the exact derivative overflows (1e54 on the set-point study).  The
smoothed loop (control/primitives.py: ``|x| -> sqrt(x^2 + d^2)`` …) has bounded derivatives, but
simulated it is another loop: a channel at rest at round-off moves by 300x under the smoothing.
Here the trajectory is the unmodified loop's, exactly, and only its *linearisation* is the smoothed
loop's: the tangent and the adjoint of step ``k`` are those of the smoothed step evaluated at the
unmodified state ``x_k`` (a regularised tangent of ``|x|^b`` and ``sign`` below the width ``d``).

One native loop carries ``1 + m`` copies of the state: copy 0 differentiated exactly, copies 1..m as
the smoothed loop at the width held in their block of ``P``.  The step computes the unmodified loop
once and writes it into every copy; its derivative blocks are evaluated at copy 0's state and gains
(every copy holds the same numbers), so the common subexpressions of the exact and the smoothed
derivatives are computed once.  ``P`` stacks one block ``[p; d_i]`` per copy (``p`` the unmodified
loop's parameters, ``d_i`` the width; copy 0 ignores its entry), so that the gradient of a sum of
per-copy costs with respect to ``P`` is, block by block, the exact gradient and the linearised
gradients at each width: one forward pass and one adjoint sweep for all of them.

Without a C compiler there is no such loop (``kernel`` is None): the caller uses the smoothed loop.

>>> # lin = LinearisedSimulation(experiment.simulation, smoothed_model, copies=2)
>>> # [(X0, Y0), (X1, Y1), (X2, Y2)] = lin.symbolic(x0, lin.stacked(p, (1e-3, 3e-4)), w)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.loop.closed_loop import ClosedLoop
from workbench.simulation.compile import JitConfig
from workbench.simulation.native import horizon_kernel
from workbench.simulation.rk4 import Horizon, Simulation, step_function, stepped


def _empty(n: int) -> ca.SX:
    """A structurally zero column: the nominal outputs the derivatives never read."""
    return ca.SX(n, 1)


@dataclass(frozen=True)
class LinearisedStep:
    """The copied step and its derivatives: ``exact`` (x, t, p, w[, v]) and ``smoothed`` (x, t, [p; d], w[, v])
    steps of one loop; ``copies`` smoothed copies besides the exact one.

    >>> # LinearisedStep(step_function(loop, dt), step_function(smoothed_loop, dt), 1).reverse.name()
    >>> # 'linearised_adj': (x, t, P, w, out_x_next, out_y, adj_x_next, adj_y) -> (adj_x, adj_t, adj_p, adj_w)
    """

    exact: ca.Function
    smoothed: ca.Function
    copies: int
    step: ca.Function = field(init=False)
    forward: ca.Function = field(init=False)
    reverse: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        ex, sm = self.exact, self.smoothed
        n, ns = ex.size1_in(2), sm.size1_in(2)
        if ns != n + 1 or stepped(ex) != stepped(sm) or ex.size1_out(0) != sm.size1_out(0):
            raise ValueError("the smoothed step must be the exact one with one width appended to p")
        k, nx, ny = self.copies + 1, ex.size1_out(0), ex.size1_out(1)
        x, t, P, w = ca.SX.sym("x", k * nx), ca.SX.sym("t"), ca.SX.sym("p", k * ns), ca.SX.sym("w", ex.size1_in(3))
        extra = [ca.SX.sym("v", ex.size1_in(4))] if stepped(ex) else []
        names = ["x", "t", "p", "w"] + (["v"] if extra else [])
        x1, gains = x[:nx], P[:n]
        xn, y = ex(x1, t, gains, w, *extra)
        step = ca.Function("linearised_step", [x, t, P, w, *extra], [ca.repmat(xn, k, 1), ca.repmat(y, k, 1)],
                           names, ["x_next", "y"])

        def point(i: int) -> list[ca.SX]:  # where block i is differentiated: copy 0's state and gains, its width
            return [x1, t, gains if i == 0 else ca.vertcat(gains, P[i * ns + n]), w, *extra]

        def block(v: ca.SX, i: int, size: int) -> ca.SX:
            return v[i * size:(i + 1) * size]

        fwd_x, fwd_t, fwd_P, fwd_w = (ca.SX.sym(f"fwd_{s}", e.numel()) for s, e in zip(names, (x, t, P, w)))
        fwd_extra = [ca.SX.sym("fwd_v", extra[0].numel())] if extra else []
        dxn, dy = [], []
        for i in range(k):
            f = (ex if i == 0 else sm).forward(1)
            dp = block(fwd_P, i, ns)[:n] if i == 0 else block(fwd_P, i, ns)
            out = f(*point(i), _empty(nx), _empty(ny), block(fwd_x, i, nx), fwd_t, dp, fwd_w, *fwd_extra)
            dxn.append(out[0])
            dy.append(out[1])
        nominal = [ca.SX.sym("out_x_next", ca.Sparsity(k * nx, 1)), ca.SX.sym("out_y", ca.Sparsity(k * ny, 1))]
        forward = ca.Function("linearised_fwd", [x, t, P, w, *extra, *nominal, fwd_x, fwd_t, fwd_P, fwd_w, *fwd_extra],
                              [ca.vertcat(*dxn), ca.vertcat(*dy)],
                              names + ["out_x_next", "out_y"] + [f"fwd_{s}" for s in names], ["fwd_x_next", "fwd_y"])

        adj_xn, adj_y = ca.SX.sym("adj_x_next", k * nx), ca.SX.sym("adj_y", k * ny)
        ax: list[ca.SX] = []
        ap: list[ca.SX] = []
        at, aw, av = ca.SX(1, 1), ca.SX(ex.size1_in(3), 1), ca.SX(extra[0].numel() if extra else 0, 1)
        for i in range(k):
            r = (ex if i == 0 else sm).reverse(1)
            out = r(*point(i), _empty(nx), _empty(ny), block(adj_xn, i, nx), block(adj_y, i, ny))
            ax.append(out[0])
            at, aw = at + out[1], aw + out[3]
            ap.append(ca.vertcat(out[2], 0) if i == 0 else out[2])
            if extra:
                av = av + out[4]
        adj_in = [x, t, P, w, *extra, *nominal, adj_xn, adj_y]
        adj_out: list[ca.SX] = [ca.vertcat(*ax), at, ca.vertcat(*ap), aw] + ([av] if extra else [])
        reverse = ca.Function("linearised_adj", adj_in, adj_out, names + ["out_x_next", "out_y", "adj_x_next", "adj_y"],
                              [f"adj_{s}" for s in names])
        for f in (step, forward, reverse):
            assert not f.has_free(), f.name()
        object.__setattr__(self, "step", step)
        object.__setattr__(self, "forward", forward)
        object.__setattr__(self, "reverse", reverse)


@dataclass(frozen=True)
class LinearisedSimulation:
    """``exact``'s horizon as ``1 + copies`` copies in one native loop (module docstring); ``smoothed`` is
    the same loop built with ``smoothing=True`` (its ``p`` is ``exact``'s with the width appended)."""

    exact: Simulation
    smoothed: ClosedLoop
    copies: int = 2
    kernel: ca.Function | None = field(init=False)

    def __post_init__(self) -> None:
        if self.copies < 1:
            raise ValueError("at least one smoothed copy")
        dt = self.exact.horizon.dt
        lin = LinearisedStep(step_function(self.exact.model, dt), step_function(self.smoothed, dt), self.copies)
        kernel = horizon_kernel(lin.step, self.exact.horizon.steps, JitConfig.from_env(), (lin.forward, lin.reverse))
        object.__setattr__(self, "kernel", kernel)

    @property
    def available(self) -> bool:
        """Whether the native loop was built (a C compiler is needed)."""
        return self.kernel is not None

    @property
    def block(self) -> int:
        """Entries of one copy's block of ``P``: the unmodified ``p`` and a width."""
        return self.exact.model.layout.size + 1

    def stacked(self, p: ca.MX | np.ndarray, widths: Sequence[float]) -> ca.MX | np.ndarray:
        """``P`` for the unmodified ``p`` and one width per smoothed copy (copy 0's entry is 0, unused).

        >>> # lin.stacked(np.ones(3), (1e-3,))  ->  [1, 1, 1, 0, 1, 1, 1, 0.001]
        """
        if len(widths) != self.copies:
            raise ValueError(f"{self.copies} widths expected, got {len(widths)}")
        if isinstance(p, ca.MX):
            return ca.vertcat(*(ca.vertcat(p, d) for d in (0.0, *widths)))
        return np.concatenate([np.append(np.asarray(p, dtype=float), d) for d in (0.0, *widths)])

    def symbolic(self, x0: ca.MX, P: ca.MX, w: ca.MX, V: ca.MX | None = None) -> list[tuple[ca.MX, ca.MX]]:
        """``(X_i, Y_i)`` of every copy (the same numbers; copy ``i``'s derivatives are block ``i`` of ``P``'s)."""
        if self.kernel is None:
            raise RuntimeError("the linearised loop needs the native loop (a C compiler)")
        sim, k = self.exact, self.copies + 1
        nx, ny = sim.model.nx, len(sim.model.signal_names)
        extra = []
        if sim.model.nv:
            assert sim.inputs is not None
            extra = [ca.DM(np.asarray(sim.inputs, dtype=float)) if V is None else V]
        X, Y = self.kernel(ca.repmat(x0, k, 1), ca.DM(sim.horizon.grid).T, P, w, *extra)
        return [(X[i * nx:(i + 1) * nx, :], Y[i * ny:(i + 1) * ny, :]) for i in range(k)]


@dataclass(frozen=True)
class CopyView:
    """One copy of a :class:`LinearisedSimulation` at fixed widths, with the interface graphs built on a
    :class:`~workbench.simulation.rk4.Simulation` use (``function`` for the input sizes, ``model``,
    ``horizon``, ``symbolic(x0, p, w)``): its derivatives in ``p`` are copy ``copy``'s.

    >>> # trajectory_sensitivity_function(lin.view(1, (3e-4,)), k=2)  # forward-mode curves, linearised
    """

    linearised: LinearisedSimulation
    copy: int
    widths: tuple[float, ...]

    @property
    def function(self) -> ca.Function:
        return self.linearised.exact.function

    @property
    def model(self) -> ClosedLoop:
        return self.linearised.exact.model

    @property
    def horizon(self) -> Horizon:
        return self.linearised.exact.horizon

    @property
    def inputs(self) -> np.ndarray | None:
        """The nominal per-step inputs ``V`` (flight conditions), as the simulation's."""
        return self.linearised.exact.inputs

    def symbolic(self, x0: ca.MX, p: ca.MX, w: ca.MX, V: ca.MX | None = None) -> tuple[ca.MX, ca.MX]:
        P = self.linearised.stacked(p, self.widths)
        assert isinstance(P, ca.MX)
        return self.linearised.symbolic(x0, P, w, V)[self.copy]


def view(linearised: LinearisedSimulation, copy: int, widths: Sequence[float]) -> CopyView:
    """Copy ``copy`` (0: exact derivatives) of ``linearised`` at ``widths`` (one per smoothed copy).

    >>> # X, Y = view(lin, 1, (3e-4,)).symbolic(x0, p, w)  # its derivatives in p: the linearised ones
    """
    if not 0 <= copy <= linearised.copies:
        raise ValueError(f"copy must be 0 .. {linearised.copies}")
    return CopyView(linearised, copy, tuple(widths))
