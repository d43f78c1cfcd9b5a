"""What every controller provides to the closed loop.

A controller declares its gains (entries of ``p``), the conditions on them
and its internal states; given the symbolic context it returns the control
``u = (uF, u1, u2, u3)``, the derivative of its states and named signals.
The four tracked channels (z, phi, theta, psi) share one code path over a
channel index: entry 0 is altitude, entries 1..3 the attitude axes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import casadi as ca

from workbench.control.primitives import Width
from workbench.errors import ControllerError
from workbench.model.parameters import AXES, Condition, Interval, ParamSpec
from workbench.model.plant import PlantParams, PlantState

# Signals every controller reports, each a 4-vector over (z, phi, theta, psi).
ESTIMATE = "est"  # estimate of the lumped disturbance of each channel
SLIDING = "s"  # sliding / tracking surface of each channel


@dataclass(frozen=True)
class ControlContext:
    """Symbolic inputs of a control law at one time instant."""

    t: ca.SX
    plant: PlantState
    pp: PlantParams
    gains: Mapping[str, ca.SX]
    ref: ca.SX  # (z_d, phi_d, theta_d, psi_d)
    ref_dot: ca.SX
    # how the primitives (control/primitives.py) form sign/|x|^b: None nominal, an SX the smoothing width,
    # SiteWidths one width per primitive site; controllers pass it on to them as it is
    smoothing: Width = None

    @property
    def y1(self) -> ca.SX:
        """Measured tracked positions (z, phi, theta, psi)."""
        return ca.vertcat(self.plant.pos[2], self.plant.att)

    @property
    def y2(self) -> ca.SX:
        """Their rates."""
        return ca.vertcat(self.plant.vel[2], self.plant.rate)

    def drift_and_gain(self) -> tuple[ca.SX, ca.SX]:
        """Model-based drift A0 and input gain B per channel, from (14) and (50).

        Altitude: ``zddot = f1 uF - g - k3/m zdot + d3`` with ``f1 = cos(phi) cos(theta)/m``.
        Attitude: ``yddot = -f3 k xi1 ydot + f3 xi2 u + dbar`` with ``f3 = 1/J`` (nominal).
        """
        pp, phi, theta = self.pp, self.plant.att[0], self.plant.att[1]
        f1 = ca.cos(phi) * ca.cos(theta) / pp.m
        f3 = 1 / pp.J
        drift = ca.vertcat(-pp.g - pp.k_lin[2] / pp.m * self.plant.vel[2], -f3 * pp.k_att * pp.xi1 * self.plant.rate)
        gain = ca.vertcat(f1, f3 * pp.xi2)
        return drift, gain


@dataclass(frozen=True)
class ControlLaw:
    u: ca.SX  # (uF, u1, u2, u3)
    state_dot: ca.SX
    signals: Mapping[str, ca.SX]  # each a 4-vector over the channels


class Controller(Protocol):
    """What the closed loop needs of a control law; built-ins and plug-ins alike.

    ``kind`` selects it in a study, ``label`` names it in tables, figures and reports.
    ``law`` must return ``u`` (4 x 1), ``state_dot`` (one entry per ``state_names``) and at
    least the signals ``est`` (disturbance estimate) and ``s`` (sliding/tracking surface),
    4-vectors over (z, phi, theta, psi).  :func:`workbench.testing.check_controller` checks it.

    Optional declarations, read by :func:`shared_gains` and :func:`has_kinks` (absent: their default):
    ``shared_gains``, the scalar gains that act on every tracked channel, and ``kinks``, whether the law
    has ``sign()`` or ``|x|^b`` (b < 1) terms.
    """

    # Read-only members: a class attribute, a property or a dataclass field all satisfy them
    # (a plain protocol attribute would be invariant and reject a narrower declared type).
    @property
    def kind(self) -> str: ...
    @property
    def label(self) -> str: ...
    @property
    def gain_specs(self) -> tuple[ParamSpec, ...]: ...
    @property
    def conditions(self) -> tuple[Condition, ...]: ...
    @property
    def state_names(self) -> tuple[str, ...]: ...

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw: ...


VECTOR = (4, 1)  # u = (uF, u1, u2, u3) and every signal over (z, phi, theta, psi)
CONTROL_SHAPE = "4 x 1 (uF, u1, u2, u3)"
SIGNAL_SHAPE = "4 x 1 over (z, phi, theta, psi)"
REQUIRED_SIGNALS = {ESTIMATE: "disturbance estimate", SLIDING: "sliding surface"}


def kind_name(controller: object) -> str:
    """The ``kind`` of a controller instance, else its class name (for messages)."""
    kind = getattr(controller, "kind", None)
    return kind if isinstance(kind, str) and kind else type(controller).__name__


def one_line(exc: BaseException) -> str:
    """``Type: message`` of an exception, its whitespace (newlines too) collapsed."""
    return " ".join(f"{type(exc).__name__}: {exc}".split())


def evaluate_law(controller: Controller, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
    """``controller.law(ctx, xc)`` checked against the contract before CasADi sees it: ``u`` 4 x 1,
    ``state_dot`` one entry per state name, signals a mapping of 4 x 1 expressions holding ``est`` and ``s``.
    A broken law, or one that raises, is a :class:`~workbench.errors.ControllerError` (one line)."""
    kind = kind_name(controller)
    try:
        law = controller.law(ctx, xc)
    except ControllerError:
        raise
    except Exception as exc:
        raise ControllerError(kind, f"law raised {one_line(exc)}") from exc
    for attr in ("u", "state_dot", "signals"):
        if not hasattr(law, attr):
            raise ControllerError(kind, f"the law returned a {type(law).__name__} without {attr!r} (expected a ControlLaw)")
    _check_shape(kind, "u", law.u, VECTOR, CONTROL_SHAPE)
    nxc = len(tuple(controller.state_names))
    _check_shape(kind, "state_dot", law.state_dot, (nxc, 1), f"{nxc} x 1 (one entry per state name)")
    if not isinstance(law.signals, Mapping):
        raise ControllerError(kind, f"the law's signals are a {type(law.signals).__name__}, expected a mapping name -> expression")
    expected = ", ".join(f"{k} ({what})" for k, what in REQUIRED_SIGNALS.items())
    for key in REQUIRED_SIGNALS:
        if key not in law.signals:
            raise ControllerError(kind, f"the law returned no {key!r} signal (expected keys: {expected}, each {SIGNAL_SHAPE})")
    for name, value in law.signals.items():
        if not isinstance(name, str) or not name:
            raise ControllerError(kind, f"the law returned a signal named {name!r}, expected a non-empty string")
        _check_shape(kind, f"signal {name!r}", value, VECTOR, SIGNAL_SHAPE)
    return law


def _check_shape(kind: str, what: str, value: Any, shape: tuple[int, int], expected: str) -> None:
    try:
        rows, cols = ca.SX(value).shape
    except Exception:  # noqa: BLE001 -- not an SX expression (an MX, a list, ...): named, not CasADi's message
        raise ControllerError(kind, f"the law's {what} is a {type(value).__name__}, expected a casadi.SX of {expected}") from None
    if (rows, cols) != shape:
        raise ControllerError(kind, f"the law's {what} is {rows} x {cols}, expected {expected}")


def shared_gains(controller: Controller) -> tuple[str, ...]:
    """The scalar gains of ``controller`` that act on every tracked channel: its ``shared_gains``, by
    default none (a scalar gain then acts on altitude, a per-axis gain on its axis).

    >>> from workbench.control.ntsm_dsc import NtsmDsc
    >>> shared_gains(NtsmDsc()), shared_gains(object())
    (('zeta', 'rho'), ())
    """
    return tuple(getattr(controller, "shared_gains", ()))


def has_kinks(controller: Controller) -> bool:
    """Whether the law of ``controller`` has kinks, ``sign()`` or ``|x|^b`` (b < 1) terms that make the
    cost piecewise smooth: its ``kinks``; undeclared means unknown, taken as True.

    >>> from workbench.control.ntsm_dsc import NtsmDsc
    >>> has_kinks(NtsmDsc()), has_kinks(object())
    (True, True)
    """
    declared = getattr(controller, "kinks", None)
    return True if declared is None else bool(declared)


def stacked(gains: Mapping[str, ca.SX], altitude: str, attitude: str) -> ca.SX:
    """A 4-vector gain over the channels: altitude scalar then per-axis attitude gain."""
    return ca.vertcat(gains[altitude], gains[attitude])


@dataclass(frozen=True)
class GainPair:
    """An altitude gain and its per-axis attitude twin, stacked as one channel gain."""

    key: str
    altitude: str
    attitude: str
    alt_default: float
    att_default: tuple[float, float, float]
    interval: Interval
    unit: str
    description: str
    alt_eq: str
    att_eq: str
    att_source: str = "§4.1"
    alt_source: str = "§4.1"


def pair_specs(pairs: tuple[GainPair, ...]) -> tuple[ParamSpec, ...]:
    """Declared entries of ``p``: the altitude gains first, then the per-axis attitude gains."""
    alt = tuple(
        ParamSpec(g.altitude, g.alt_default, g.unit, g.interval, f"altitude {g.description}", f"eq. {g.alt_eq}, {g.alt_source}")
        for g in pairs
    )
    att = tuple(
        ParamSpec(
            g.attitude, g.att_default, g.unit, g.interval, f"attitude {g.description}", f"eq. {g.att_eq}, {g.att_source}", per_axis=True
        )
        for g in pairs
    )
    return alt + att


@dataclass(frozen=True)
class ChannelStates:
    """Controller states: one name per quantity for altitude and for attitude.

    Layout: the altitude entries of every quantity, then per quantity the three
    attitude axes.  :meth:`split` gives each quantity as a 4-vector over the channels.
    """

    altitude: tuple[str, ...]
    attitude: tuple[str, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return self.altitude + tuple(f"{q}[{a}]" for q in self.attitude for a in AXES)

    def split(self, xc: ca.SX) -> list[ca.SX]:
        n = len(self.altitude)
        return [ca.vertcat(xc[q], xc[n + 3 * q : n + 3 * q + 3]) for q in range(n)]

    def pack(self, quantities: list[ca.SX]) -> ca.SX:
        return ca.vertcat(*(v[0] for v in quantities), *(v[1:4] for v in quantities))
