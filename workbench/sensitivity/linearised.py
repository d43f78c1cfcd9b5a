"""The unmodified loop, differentiated as a smoothed one: the loop of the linearised estimate.

The trajectory is the unmodified loop's, exactly; only its *linearisation* is a smoothed loop's: the
tangent and the adjoint of step ``k`` are those of the smoothed step evaluated at the unmodified state
``x_k``, each primitive site at its own width (:class:`SiteLoop`, SITE_WIDTH_GAIN).  One native loop
carries the copies: copy 0 differentiated exactly (unless ``exact_copy=False``), the others as the
site-width loop at the width held in their block of ``P = [p; d_1, p; d_2, ...]``, so one forward pass
and one adjoint sweep give every estimate.  Without a C compiler there is no such loop (``kernel`` is
None).  The method: docs/sensitivities.md.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.control.primitives import SiteWidths
from workbench.loop.closed_loop import ClosedLoop, Scenario, SiteSmoothed
from workbench.simulation.compile import JitConfig
from workbench.simulation.hold import HoldAdjoint, dropped, held_input, law_rows
from workbench.simulation.native import horizon_kernel
from workbench.simulation.rk4 import Horizon, Simulation, step_function, stepped

# The width at each primitive site (control/primitives.py, SiteWidths): ``sqrt(d^2 + (K da)^2)``, ``d`` the
# copy's width, ``da`` the change of the site's argument over the step on the unmodified trajectory: a site whose
# argument jumps by ``da`` per step answers a smaller perturbation with the slope of its chord over ``da``.
# K: docs/sensitivities.md ("What justifies each threshold").
SITE_WIDTH_GAIN = 1.0
# Most primitive sites a controller may have (NTSM-DSC has 64: 16 per channel).
SITE_CAPACITY = 256


@dataclass(frozen=True)
class SiteLoop:
    """The loop built with one smoothing width per primitive site: ``model``'s ``w`` is the scenario's
    followed by ``capacity`` widths, of which the first ``sites`` are used; ``arguments(t, x, p, w)`` are
    the sites' arguments, in that order (NTSM-DSC has 64 sites)."""

    model: ClosedLoop
    arguments: ca.Function
    sites: int
    capacity: int


def site_loop(loop: ClosedLoop) -> SiteLoop:
    """:class:`SiteLoop` of ``loop`` (under its flight conditions, if any: then ``arguments`` takes ``v`` too)."""
    sites = SiteWidths(SITE_CAPACITY)
    base = loop.scenario
    scenario = Scenario(
        t=base.t,
        reference=base.reference,
        disturbance=base.disturbance,
        w=ca.vertcat(base.w, sites.delta),
        w_names=base.w_names + tuple(f"site_width{i}" for i in range(SITE_CAPACITY)),
    )
    model = ClosedLoop(loop.controller, scenario, loop.conditions, variant=SiteSmoothed(sites))
    used = 5 if model.nv else 4  # (t, x, p, w[, v]) as the step takes them
    ins, names = model.ode.sx_in()[:used], model.ode.name_in()[:used]
    recorded = ca.vertcat(*(ca.vec(a) for a in sites.arguments))
    arguments = ca.Function("site_arguments", ins, [recorded], names, ["a"])
    assert not arguments.has_free()
    return SiteLoop(model, arguments, sites.count, SITE_CAPACITY)


def _empty(n: int) -> ca.SX:
    """A structurally zero column: the nominal outputs the derivatives never read."""
    return ca.SX(n, 1)


@dataclass(frozen=True)
class LinearisedStep:
    """The copied step and its derivatives: ``exact`` (x, t, p, w[, v]) the unmodified loop's step of ``dt``,
    ``sites`` the same loop with site widths; ``copies`` smoothed copies, after the exact one if ``exact_copy``.
    The sites' arguments (for their widths, SITE_WIDTH_GAIN) are evaluated once, at the last copy's width.
    ``reverse``: ``(x, t, P, w, out_x_next, out_y, adj_x_next, adj_y) -> (adj_x, adj_t, adj_p, adj_w)``."""

    exact: ca.Function
    sites: SiteLoop
    dt: float
    copies: int
    exact_copy: bool = True
    # the rows of y computed by the control law of a sampled loop (hold.py: law_rows); None: no hold steps
    hold_rows: tuple[int, ...] | None = None
    step: ca.Function = field(init=False)
    forward: ca.Function = field(init=False)
    reverse: ca.Function = field(init=False)
    hold: HoldAdjoint | None = field(init=False)  # the reverse step on hold steps (with hold_rows)

    def __post_init__(self) -> None:
        ex, sites = self.exact, self.sites
        sm = step_function(sites.model, self.dt)
        n, nw = ex.size1_in(2), ex.size1_in(3)
        ns = n + 1  # a copy's block of P: p and its width
        if sm.size1_in(2) != n or sm.size1_in(3) != nw + sites.capacity or stepped(ex) != stepped(sm):
            raise ValueError("the site-width step must be the exact one with the site widths appended to w")
        k, nx, ny = self.copies + int(self.exact_copy), ex.size1_out(0), ex.size1_out(1)
        x, t, P, w = ca.SX.sym("x", k * nx), ca.SX.sym("t"), ca.SX.sym("p", k * ns), ca.SX.sym("w", ex.size1_in(3))
        extra = [ca.SX.sym("v", ex.size1_in(4))] if stepped(ex) else []
        names = ["x", "t", "p", "w"] + (["v"] if extra else [])
        x1, gains = x[:nx], P[:n]
        xn, y = ex(x1, t, gains, w, *extra)
        step = ca.Function("linearised_step", [x, t, P, w, *extra], [ca.repmat(xn, k, 1), ca.repmat(y, k, 1)], names, ["x_next", "y"])

        exact_block = 0 if self.exact_copy else -1  # the block differentiated exactly, if any
        # the nominal next state, as the driver passes it (native.py: the stored trajectory, at the last point the
        # state itself): the sites' changes need no second evaluation of the exact step in the derivatives
        out_x_next = ca.SX.sym("out_x_next", k * nx)
        change = self._site_change(P[(k - 1) * ns + n], x1, out_x_next[:nx], t, gains, w, extra)  # at the last width

        def point(i: int) -> list[ca.SX]:  # where block i is differentiated: copy 0's state and gains, its width
            if i == exact_block:
                return [x1, t, gains, w, *extra]
            return [x1, t, gains, ca.vertcat(w, self._site_widths(P[i * ns + n], change)), *extra]

        def seed_w(v: ca.SX, i: int) -> ca.SX:  # the seed of w as block i's derivative takes it (no site widths)
            return v if i == exact_block else ca.vertcat(v, ca.SX(sites.capacity, 1))

        def block(v: ca.SX, i: int, size: int) -> ca.SX:
            return v[i * size : (i + 1) * size]

        fwd_x, fwd_t, fwd_P, fwd_w = (ca.SX.sym(f"fwd_{s}", e.numel()) for s, e in zip(names, (x, t, P, w)))
        fwd_extra = [ca.SX.sym("fwd_v", extra[0].numel())] if extra else []
        dxn, dy = [], []
        for i in range(k):
            f = (ex if i == exact_block else sm).forward(1)
            out = f(*point(i), _empty(nx), _empty(ny), block(fwd_x, i, nx), fwd_t, block(fwd_P, i, ns)[:n], seed_w(fwd_w, i), *fwd_extra)
            dxn.append(out[0])
            dy.append(out[1])
        nominal = [out_x_next, ca.SX.sym("out_y", ca.Sparsity(k * ny, 1))]
        forward = ca.Function(
            "linearised_fwd",
            [x, t, P, w, *extra, *nominal, fwd_x, fwd_t, fwd_P, fwd_w, *fwd_extra],
            [ca.vertcat(*dxn), ca.vertcat(*dy)],
            names + ["out_x_next", "out_y"] + [f"fwd_{s}" for s in names],
            ["fwd_x_next", "fwd_y"],
        )

        adj_xn, adj_y = ca.SX.sym("adj_x_next", k * nx), ca.SX.sym("adj_y", k * ny)
        adj_in = [x, t, P, w, *extra, *nominal, adj_xn, adj_y]

        def adjoint(name: str, held: tuple[int, ...] | None) -> ca.Function:
            """Every copy's reverse step; with ``held`` (rows of y) on a hold step: the clock at 0 and the seeds of
            those rows dropped, so that no copy reads the law (workbench/simulation/hold.py)."""
            ax: list[ca.SX] = []
            ap: list[ca.SX] = []
            at, aw, av = ca.SX(1, 1), ca.SX(ex.size1_in(3), 1), ca.SX(extra[0].numel() if extra else 0, 1)
            for i in range(k):
                r = (ex if i == exact_block else sm).reverse(1)
                at_point = point(i)
                seed_y = block(adj_y, i, ny)
                if held is not None:
                    at_point[4] = held_input(at_point[4])
                    seed_y = dropped(seed_y, held)
                out = r(*at_point, _empty(nx), _empty(ny), block(adj_xn, i, nx), seed_y)
                ax.append(out[0])
                at, aw = at + out[1], aw + out[3][:nw]
                ap.append(ca.vertcat(out[2], 0))  # no derivative in the width
                if extra:
                    av = av + out[4]
            adj_out: list[ca.SX] = [ca.vertcat(*ax), at, ca.vertcat(*ap), aw] + ([av] if extra else [])
            return ca.Function(name, adj_in, adj_out, names + ["out_x_next", "out_y", "adj_x_next", "adj_y"], [f"adj_{s}" for s in names])

        reverse = adjoint("linearised_adj", None)
        hold = None
        if self.hold_rows is not None:
            if not extra:
                raise ValueError("a hold-step adjoint needs the per-step input v (its clock)")
            # the rows of every copy's y: the copies' signals are stacked
            hold = HoldAdjoint(adjoint("linearised_adj_hold", self.hold_rows), tuple(i * ny + j for i in range(k) for j in self.hold_rows))
        for f in (step, forward, reverse, *(() if hold is None else (hold.reverse,))):
            assert not f.has_free(), f.name()
        object.__setattr__(self, "step", step)
        object.__setattr__(self, "forward", forward)
        object.__setattr__(self, "reverse", reverse)
        object.__setattr__(self, "hold", hold)

    def _site_change(self, width: ca.SX, x: ca.SX, x_next: ca.SX, t: ca.SX, gains: ca.SX, w: ca.SX, extra: list[ca.SX]) -> ca.SX:
        """Every site's argument change over the step from ``x`` to ``x_next``, the sites at ``width`` (under
        flight conditions the step's input ``v`` at both ends)."""
        sites = self.sites
        at_width = ca.vertcat(w, width * ca.DM.ones(sites.sites), ca.SX(sites.capacity - sites.sites, 1))
        return sites.arguments(t + self.dt, x_next, gains, at_width, *extra) - sites.arguments(t, x, gains, at_width, *extra)

    def _site_widths(self, width: ca.SX, change: ca.SX) -> ca.SX:
        """Every site's width at the copy's ``width`` and the argument ``change`` (SITE_WIDTH_GAIN), padded to the
        capacity."""
        return ca.vertcat(ca.sqrt(width * width + (SITE_WIDTH_GAIN * change) ** 2), ca.SX(self.sites.capacity - self.sites.sites, 1))


@dataclass(frozen=True)
class LinearisedSimulation:
    """``exact``'s horizon as ``1 + copies`` copies in one native loop (module docstring); with
    ``exact_copy=False`` as ``copies`` smoothed copies, without the exact one."""

    exact: Simulation
    copies: int = 2
    exact_copy: bool = True
    # a sampled loop's hold steps take the adjoint without the control law (simulation/hold.py; False: the full
    # adjoint at every step, the same numbers)
    hold_steps: bool = True
    kernel: ca.Function | None = field(init=False)

    def __post_init__(self) -> None:
        if self.copies < 1:
            raise ValueError("at least one smoothed copy")
        dt = self.exact.horizon.dt
        lin = LinearisedStep(
            step_function(self.exact.model, dt),
            site_loop(self.exact.model),
            dt,
            self.copies,
            self.exact_copy,
            law_rows(self.exact.model) if self.hold_steps else None,
        )
        kernel = horizon_kernel(lin.step, self.exact.horizon.steps, JitConfig.from_env(), (lin.forward, lin.reverse), lin.hold)
        object.__setattr__(self, "kernel", kernel)

    @property
    def available(self) -> bool:
        """Whether the native loop was built (a C compiler is needed)."""
        return self.kernel is not None

    @property
    def blocks(self) -> int:
        """Copies in the loop (blocks of ``P``): the exact one, if any, then the smoothed ones."""
        return self.copies + int(self.exact_copy)

    @property
    def reported_copy(self) -> int:
        """The copy whose width is the reported one (the last)."""
        return self.blocks - 1

    @property
    def block(self) -> int:
        """Entries of one copy's block of ``P``: the unmodified ``p`` and a width."""
        return self.exact.model.layout.size + 1

    def stacked(self, p: ca.MX | np.ndarray, widths: Sequence[float]) -> ca.MX | np.ndarray:
        """``P`` for the unmodified ``p`` and one width per smoothed copy (the exact copy's entry is 0, unused):
        with the exact copy, ``p = (1, 1, 1)`` and widths ``(1e-3,)`` give ``(1, 1, 1, 0, 1, 1, 1, 0.001)``."""
        if len(widths) != self.copies:
            raise ValueError(f"{self.copies} widths expected, got {len(widths)}")
        entries = (0.0, *widths) if self.exact_copy else tuple(widths)
        if isinstance(p, ca.MX):
            return ca.vertcat(*(ca.vertcat(p, d) for d in entries))
        return np.concatenate([np.append(np.asarray(p, dtype=float), d) for d in entries])

    def symbolic(self, x0: ca.MX, P: ca.MX, w: ca.MX, V: ca.MX | None = None) -> list[tuple[ca.MX, ca.MX]]:
        """``(X_i, Y_i)`` of every copy (the same numbers; copy ``i``'s derivatives are block ``i`` of ``P``'s)."""
        if self.kernel is None:
            raise RuntimeError("the linearised loop needs the native loop (a C compiler)")
        sim, k = self.exact, self.blocks
        nx, ny = sim.model.nx, len(sim.model.signal_names)
        extra = []
        if sim.model.nv:
            assert sim.inputs is not None
            extra = [ca.DM(np.asarray(sim.inputs, dtype=float)) if V is None else V]
        X, Y = self.kernel(ca.repmat(x0, k, 1), ca.DM(sim.horizon.grid).T, P, w, *extra)
        return [(X[i * nx : (i + 1) * nx, :], Y[i * ny : (i + 1) * ny, :]) for i in range(k)]


@dataclass(frozen=True)
class CopyView:
    """One copy of a :class:`LinearisedSimulation` at fixed widths, with the interface graphs built on a
    :class:`~workbench.simulation.rk4.Simulation` use (``function`` for the input sizes, ``model``,
    ``horizon``, ``symbolic(x0, p, w)``): its derivatives in ``p`` are copy ``copy``'s."""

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
    """Copy ``copy`` (0: exact derivatives, if ``linearised`` has that copy) of ``linearised`` at ``widths`` (one per
    smoothed copy)."""
    if not 0 <= copy < linearised.blocks:
        raise ValueError(f"copy must be 0 .. {linearised.blocks - 1}")
    return CopyView(linearised, copy, tuple(widths))
