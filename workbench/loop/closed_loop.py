"""The closed loop as one ODE ``xdot = f(t, x, p, w)``.

Declared from a controller and a scenario (reference and disturbance signals
of time, optionally of scenario parameters ``w``), then sealed: it yields one
named ``casadi.Function`` per concern (``ode``, ``outputs``).  The controller
is part of the ODE, evaluated wherever the integrator evaluates it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.control.base import ESTIMATE, ControlContext, Controller, evaluate_law, kind_name
from workbench.control.primitives import SiteWidths, Width
from workbench.errors import ControllerError
from workbench.loop.hybrid import FlightModel
from workbench.model.actuators import LIMIT_CONDITIONS
from workbench.model.conditions import FlightConditions
from workbench.model.parameters import POSITIVE, ParameterLayout, ParamSpec
from workbench.model.plant import (
    CONTROL_NAMES,
    DISTURBANCE_NAMES,
    PLANT_SPECS,
    STATE_NAMES,
    TRACKED,
    PlantParams,
    PlantState,
    angular_acceleration,
    channel_names,
    plant_rhs,
)


@dataclass(frozen=True)
class Scenario:
    """Symbolic exogenous signals: references (z, phi, theta, psi) and d1..d6, dJ1..dJ3."""

    t: ca.SX
    reference: ca.SX  # 4 x 1, expressions in t
    disturbance: ca.SX  # 9 x 1, expressions in t and w
    w: ca.SX = field(default_factory=lambda: ca.SX(0, 1))
    w_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.reference.shape != (len(TRACKED), 1) or self.disturbance.shape != (len(DISTURBANCE_NAMES), 1):
            raise ValueError("scenario needs 4 references and 9 disturbance signals")
        if self.w.numel() != len(self.w_names):
            raise ValueError("one name per scenario parameter")

    @property
    def reference_dot(self) -> ca.SX:
        """Reference derivatives by differentiating the expressions."""
        return ca.jacobian(self.reference, self.t)


# The "numerics" group of p, present only in the smoothed loop: the width of the smoothed sign / |x|^b of
# control/primitives.py, in the units of each argument.
SMOOTHING_WIDTH_DEFAULT = 1e-3
SMOOTHING_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "delta",
        SMOOTHING_WIDTH_DEFAULT,
        "-",
        POSITIVE,
        "smoothing width of sign and |x|^b in the sensitivity surrogate",
        "control/primitives.py",
    ),
)


@dataclass(frozen=True)
class Nominal:
    """The loop as declared: the control primitives unmodified (the default variant)."""


@dataclass(frozen=True)
class Smoothed:
    """Every sign and |x|^b of the primitives smoothed at one width, the entry ``delta`` of ``p``
    (SMOOTHING_SPECS, appended after every other entry): the sensitivity surrogate."""


@dataclass(frozen=True)
class SiteSmoothed:
    """One smoothing width per primitive site, entries of the scenario's ``w`` recorded in ``sites``
    (the linearised sensitivity estimate, :mod:`workbench.sensitivity.linearised`)."""

    sites: SiteWidths


Variant = Nominal | Smoothed | SiteSmoothed  # how a loop forms the control primitives, one per loop


@dataclass(frozen=True)
class ClosedLoop:
    """Sealed closed-loop model: layout of ``p``, named states, named signals, Functions.

    With ``conditions`` (flight conditions, :mod:`workbench.model.conditions`) the loop is the
    hybrid :class:`FlightModel`: ``ode`` and ``outputs`` take the per-step input ``v`` too, and
    ``flight`` builds the step; without, it is the idealised loop, unchanged.  ``variant`` says how
    the control primitives are formed: :class:`Nominal` (the default), :class:`Smoothed` or
    :class:`SiteSmoothed` (the sensitivity estimates' loops)."""

    controller: Controller
    scenario: Scenario
    conditions: FlightConditions | None = None
    flight: FlightModel | None = field(init=False, default=None)
    variant: Variant = Nominal()  # how the primitives are formed: Nominal, Smoothed or SiteSmoothed
    layout: ParameterLayout = field(init=False)
    state_names: tuple[str, ...] = field(init=False)
    signal_names: tuple[str, ...] = field(init=False)
    ode: ca.Function = field(init=False)
    outputs: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        if self.conditions is not None:
            self._seal_flight(self.conditions)
            return
        ctrl, sc = self.controller, self.scenario
        layout = ParameterLayout(ctrl.gain_specs + PLANT_SPECS + self.numerics, ctrl.conditions)
        states = STATE_NAMES + ctrl.state_names
        t, w = sc.t, sc.w
        x = ca.SX.sym("x", len(states))
        p = ca.SX.sym("p", layout.size)
        sym = layout.symbols(p)
        pp = PlantParams.from_symbols(sym)
        xp, xc = x[: len(STATE_NAMES)], x[len(STATE_NAMES) :]
        ctx = ControlContext(
            t=t, plant=PlantState.split(xp), pp=pp, gains=sym, ref=sc.reference, ref_dot=sc.reference_dot, smoothing=self._smoothing(sym)
        )
        law = evaluate_law(ctrl, ctx, xc)
        d = sc.disturbance
        xdot = ca.vertcat(plant_rhs(xp, law.u, pp, d), law.state_dot)

        # the lumped disturbance each ESO should estimate: d3 and f3 (d_j - dJ_i yddot_i), eq. (50)
        yddot = angular_acceleration(ctx.plant, law.u[1:4], pp, d)
        truth = ca.vertcat(d[2], (d[3:6] - d[6:9] * yddot) / pp.J)
        rows: dict[str, ca.SX] = {}
        rows.update(zip(CONTROL_NAMES, ca.vertsplit(law.u)))
        for prefix, vec in (("ref", sc.reference), ("dref", sc.reference_dot), ("err", ctx.y1 - sc.reference)):
            rows.update(zip(channel_names(prefix), ca.vertsplit(vec)))
        rows.update(zip(DISTURBANCE_NAMES, ca.vertsplit(d)))
        rows.update(zip(channel_names("dist"), ca.vertsplit(truth)))
        rows.update(zip(channel_names("obs_err"), ca.vertsplit(law.signals[ESTIMATE] - truth)))
        for name, vec in law.signals.items():
            rows.update(zip(channel_names(name), ca.vertsplit(vec)))

        ins, in_names = [t, x, p, w], ["t", "x", "p", "w"]
        ode = ca.Function("ode", ins, [xdot], in_names, ["xdot"])
        outputs = ca.Function("outputs", ins, [ca.vertcat(*rows.values())], in_names, ["y"])
        for f in (ode, outputs):
            if f.has_free():  # the scenario's expressions are parsed in t and w only: the law made its own symbols
                free = ", ".join(str(v) for v in f.free_sx())
                raise ControllerError(kind_name(ctrl), f"the law uses symbols that are not inputs of the loop: {free}")
        object.__setattr__(self, "layout", layout)
        object.__setattr__(self, "state_names", states)
        object.__setattr__(self, "signal_names", tuple(rows))
        object.__setattr__(self, "ode", ode)
        object.__setattr__(self, "outputs", outputs)

    @property
    def numerics(self) -> tuple[ParamSpec, ...]:
        """The entries of ``p`` the variant adds (after every other one): the smoothed loop's width."""
        return SMOOTHING_SPECS if isinstance(self.variant, Smoothed) else ()

    def _smoothing(self, gains: Mapping[str, ca.SX]) -> Width:
        """How the primitives are formed (ControlContext.smoothing): nominal, at ``p["delta"]`` or per site."""
        if isinstance(self.variant, Smoothed):
            return gains["delta"]
        return self.variant.sites if isinstance(self.variant, SiteSmoothed) else None

    def _seal_flight(self, conditions: FlightConditions) -> None:
        ctrl, sc = self.controller, self.scenario
        sites = self.variant.sites if isinstance(self.variant, SiteSmoothed) else None
        # numerics last, after the conditions' entries, so that p of the unsmoothed loop is a prefix
        fm = FlightModel(
            ctrl,
            conditions,
            sc.t,
            sc.w,
            sc.reference,
            sc.reference_dot,
            sc.disturbance,
            ctrl.gain_specs + PLANT_SPECS,
            self.numerics,
            sites,
        )
        limits = LIMIT_CONDITIONS if conditions.actuators is not None else ()
        for name, value in (
            ("flight", fm),
            ("layout", ParameterLayout(fm.layout_specs, ctrl.conditions + limits)),
            ("state_names", fm.state_names),
            ("signal_names", fm.signal_names),
            ("ode", fm.ode),
            ("outputs", fm.outputs),
        ):
            object.__setattr__(self, name, value)

    def law_fault(self, t: float, dt: float, x: np.ndarray, p: np.ndarray, w: np.ndarray) -> tuple[str, float, float] | None:
        """The first signal the loop makes non-finite from finite states inside the domain (|phi|, |theta|
        < pi/2), over the RK4 step of ``dt`` from ``(t, x)`` replayed stage by stage: ``(name, value, time)``,
        else None (the idealised loop only: a run that diverged rather than a law that is not finite)."""
        if self.conditions is not None:
            return None
        tilt = [STATE_NAMES.index(n) for n in ("phi", "theta")]
        slope = np.zeros(self.nx)
        for h in (0.0, dt / 2, dt / 2, dt):
            xs = np.asarray(x, dtype=float) + h * slope
            if not np.all(np.isfinite(xs)) or np.any(np.abs(xs[tilt]) >= np.pi / 2):
                return None
            y = np.asarray(self.outputs(t + h, xs, p, w)).ravel()
            bad = np.flatnonzero(~np.isfinite(y))
            if bad.size:
                return self.signal_names[int(bad[0])], float(y[bad[0]]), t + h
            slope = np.asarray(self.ode(t + h, xs, p, w)).ravel()
        return None

    @property
    def nx(self) -> int:
        return len(self.state_names)

    @property
    def input_names(self) -> tuple[str, ...]:
        """Rows of the per-step input ``V`` (none for the idealised loop)."""
        return () if self.conditions is None else self.conditions.input_names

    @property
    def nv(self) -> int:
        return len(self.input_names)

    def initial_state(self, plant: dict[str, float] | None = None, p: np.ndarray | None = None) -> np.ndarray:
        """Full initial state: plant values by name (omitted = 0), controller states 0; under flight
        conditions the extra states as :meth:`FlightModel.initial_extra` (``p``: default values)."""
        x0 = np.zeros(self.nx)
        for name, v in (plant or {}).items():
            x0[STATE_NAMES.index(name)] = v
        if self.flight is not None:
            values = self.layout.values(self.layout.vector() if p is None else p)
            extra = self.flight.initial_extra(x0[: len(STATE_NAMES)], values)
            x0[self.nx - extra.size :] = extra
        return x0
