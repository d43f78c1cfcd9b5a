"""The sampled control law of a study as one named CasADi Function, with its documented interface.

The law is not written again: it is the sample-step jump of :class:`workbench.loop.hybrid.FlightModel`
(the graph ``simulate`` runs under ``[sampling]``), sealed for a loop whose measurement is the
input ``meas`` (no noise, filter or delay: those are the sensor's, outside the controller) and
whose references are the inputs ``ref``: a Taylor polynomial in ``t`` about the sample time, so
that ``ctx.ref``, ``ctx.ref_dot`` and every higher derivative a law takes are its coefficients.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.control.base import Controller
from workbench.loop.closed_loop import ClosedLoop, Scenario
from workbench.model import actuators as act
from workbench.model.conditions import COMMAND_NAMES, STATE_UNITS, Actuators, FlightConditions, Sampling
from workbench.model.parameters import ParamSpec, Value
from workbench.model.plant import CONTROL_NAMES, DISTURBANCE_NAMES, STATE_NAMES, TRACKED

# The highest derivative of the references a law may take (ca.jacobian of ctx.ref_dot, and again).
MAX_REFERENCE_ORDER = 6
SAMPLE_PERIOD = "Ts"
PERIOD_TEXT = "sample period (1 / rate); the controller states advance by forward Euler over it"
TRACKED_UNITS = {"z": "m", **dict.fromkeys(("phi", "theta", "psi"), "rad")}
COMMAND_UNITS = {"uF": "N", "u1": "N*m", "u2": "N*m", "u3": "N*m"}
COMMAND_TEXT = {
    "uF": "total thrust command",
    "u1": "roll input command (the plant applies l*u1)",
    "u2": "pitch input command (the plant applies l*u2)",
    "u3": "yaw input command (the plant applies c*u3)",
}


@dataclass(frozen=True)
class Element:
    """One documented entry of an interface array."""

    name: str
    unit: str
    description: str


@dataclass(frozen=True)
class Parameter:
    """One field of the params struct: a gain, a nominal plant value, a rotor limit or ``Ts``."""

    name: str
    size: int  # 1, or 3 for a per-axis gain (phi, theta, psi)
    unit: str
    description: str
    value: tuple[float, ...]


@dataclass(frozen=True)
class SampledLaw:
    """``function(meas, ref, xc, *params) -> (xc_next, cmd)``: one sample of the controller of ``kind``.

    ``xc_next = xc + Ts * xc_dot`` (forward Euler), ``cmd`` the new held command and, with rotor
    limits, the four clipped rotor thrusts.  ``meas_index`` are the plant states (STATE_NAMES) read;
    ``ref_time``: ``ref`` starts with the time (a law that reads ``ctx.t`` itself)."""

    kind: str
    function: ca.Function
    meas: tuple[Element, ...]
    ref: tuple[Element, ...]
    states: tuple[Element, ...]
    cmd: tuple[Element, ...]
    params: tuple[Parameter, ...]
    initial_state: tuple[float, ...]
    meas_index: tuple[int, ...]
    ref_order: int  # derivatives 0..ref_order of the 4 references
    ref_time: bool

    @property
    def rate(self) -> float:
        return 1.0 / self.param(SAMPLE_PERIOD).value[0]

    def param(self, name: str) -> Parameter:
        return next(p for p in self.params if p.name == name)

    def with_values(self, values: dict[str, tuple[float, ...]]) -> SampledLaw:
        """The same law with other default values of some params."""
        params = tuple(Parameter(p.name, p.size, p.unit, p.description, values.get(p.name, p.value)) for p in self.params)
        return SampledLaw(**{**self.__dict__, "params": params})


def _taylor(order: int) -> tuple[ca.SX, ca.SX, ca.SX, list[ca.SX]]:
    """``t``, the expansion point ``T``, the references ``sum_k r_k (t - T)^k / k!`` (4 x 1), the ``r_k``."""
    t, t0 = ca.SX.sym("t"), ca.SX.sym("T")
    coeffs = [ca.SX.sym(f"r{k}", len(TRACKED)) for k in range(order + 1)]
    ref = ca.SX.zeros(len(TRACKED))
    for k, r in enumerate(coeffs):
        ref = ref + r * (t - t0) ** k / math.factorial(k)
    return t, t0, ref, coeffs


def _reference_elements(order: int, time: bool) -> tuple[Element, ...]:
    out = [Element("t", "s", "time of the sample")] if time else []
    for k in range(order + 1):
        for ch in TRACKED:
            unit = TRACKED_UNITS[ch] + ("" if k == 0 else "/s" if k == 1 else f"/s^{k}")
            what = "reference" if k == 0 else "first derivative of the reference" if k == 1 else f"derivative {k} of the reference"
            out.append(Element(f"{ch}_ref" + ("" if k == 0 else "_" + "d" * k), unit, f"{what} of {ch}"))
    return tuple(out)


@dataclass(frozen=True)
class _Sealed:
    loop: ClosedLoop
    t0: ca.SX
    coeffs: list[ca.SX]
    specs: tuple[ParamSpec, ...]


def _seal(controller: Controller, actuators: Actuators | None, order: int) -> _Sealed:
    t, t0, ref, coeffs = _taylor(order)
    w = ca.vertcat(t0, *coeffs)
    scenario = Scenario(
        t=t, reference=ref, disturbance=ca.SX.zeros(len(DISTURBANCE_NAMES)), w=w, w_names=tuple(f"w{i}" for i in range(w.numel()))
    )
    # the rate is data (the clock row of v): any value builds the same graph
    conditions = FlightConditions(actuators=actuators, sampling=Sampling(rate=1.0))
    loop = ClosedLoop(controller, scenario, conditions)
    assert loop.flight is not None
    return _Sealed(loop, t0, coeffs, loop.flight.layout_specs)


def sampled_law(controller: Controller, values: dict[str, Value], rate: float, actuators: Actuators | None) -> SampledLaw:
    """The sampled law of ``controller`` with the defaults ``values`` (by spec name) at ``rate`` Hz.

    ``actuators``: rotor limits (the lag is the plant's and is not part of the controller)."""
    limits = None if actuators is None else Actuators(actuators.T_min, actuators.T_max)
    for order in range(1, MAX_REFERENCE_ORDER + 1):
        sealed = _seal(controller, limits, order)
        law = _build(controller, sealed, values, rate)
        if law.ref_order < order:  # the highest coefficient is not read: every derivative the law takes is there
            return law
    raise ValueError(f"the law of {controller.kind!r} reads derivatives of the references beyond order {MAX_REFERENCE_ORDER}")


def _build(controller: Controller, sealed: _Sealed, values: dict[str, Value], rate: float) -> SampledLaw:
    loop, specs = sealed.loop, sealed.specs
    fm = loop.flight
    assert fm is not None and fm.reset is not None
    n_plant, n_ctrl = len(STATE_NAMES), len(controller.state_names)
    plant = ca.SX.sym("plant", n_plant)
    xc = ca.SX.sym("xc", n_ctrl)
    held = ca.SX.zeros(len(CONTROL_NAMES))  # replaced by the law's command on a sample step (Ts > 0)
    x = ca.vertcat(plant, xc, held)
    syms = {s.name: ca.SX.sym(s.name, s.size) for s in specs}
    p = ca.vertcat(*(syms[s.name] for s in specs))
    period = ca.SX.sym(SAMPLE_PERIOD)
    w = ca.vertcat(sealed.t0, *sealed.coeffs)
    x_next = fm.reset(sealed.t0, x, p, w, period)
    y = fm.outputs(sealed.t0, x, p, w, period)
    names = fm.signal_names
    cmd_names = COMMAND_NAMES + (act.ROTOR_NAMES if loop.conditions is not None and loop.conditions.actuators is not None else ())
    cmd = ca.vertcat(*(y[names.index(n)] for n in cmd_names))
    xc_next = x_next[n_plant : n_plant + n_ctrl]
    out = ca.vertcat(xc_next, cmd)

    meas_index = tuple(i for i in range(n_plant) if ca.depends_on(out, plant[i]))
    ref_order = max((k for k, r in enumerate(sealed.coeffs) if ca.depends_on(out, r)), default=0)
    ref_time = bool(ca.depends_on(out, sealed.t0))
    used = [s for s in specs if ca.depends_on(out, syms[s.name])]

    meas = ca.SX.sym("meas", len(meas_index))
    ref_parts = ([sealed.t0] if ref_time else []) + sealed.coeffs[: ref_order + 1]
    ref = ca.SX.sym("ref", sum(int(r.numel()) for r in ref_parts))
    ref_values, k = [], 0
    for r in ref_parts:
        ref_values.append(ref[k : k + r.numel()])
        k += r.numel()
    plant_values = ca.SX.zeros(n_plant)
    for j, i in enumerate(meas_index):
        plant_values[i] = meas[j]
    fixed = {s.name: ca.DM(np.atleast_1d(np.asarray(values[s.name], dtype=float))) for s in specs if s not in used}
    params = [ca.SX.sym(s.name, s.size) for s in used]
    subs_from = [plant, *ref_parts, *(syms[s.name] for s in specs)]
    subs_to = [
        plant_values,
        *ref_values,
        *(params[used.index(s)] if s in used else ca.SX(fixed[s.name]) for s in specs),
    ]
    if not ref_time:
        subs_from.append(sealed.t0)
        subs_to.append(ca.SX(0))
    higher = sealed.coeffs[ref_order + 1 :]
    subs_from += higher
    subs_to += [ca.SX.zeros(len(TRACKED)) for _ in higher]
    xc_out, cmd_out = ca.substitute([xc_next, cmd], subs_from, subs_to)
    inputs = [meas, ref, xc, *params, period]
    function = ca.Function(
        f"{controller.kind.replace('-', '_')}_law",
        inputs,
        ca.cse([xc_out, cmd_out]),
        ["meas", "ref", "xc", *(s.name for s in used), SAMPLE_PERIOD],
        ["xc_next", "cmd"],
    )
    assert not function.has_free()
    parameters = tuple(
        Parameter(s.name, s.size, s.unit, s.description + (" (phi, theta, psi)" if s.per_axis else ""), _values(values[s.name], s.size))
        for s in used
    ) + (Parameter(SAMPLE_PERIOD, 1, "s", PERIOD_TEXT, (1.0 / rate,)),)
    x0 = loop.initial_state()[n_plant : n_plant + n_ctrl]
    return SampledLaw(
        kind=controller.kind,
        function=function,
        meas=tuple(Element(STATE_NAMES[i], STATE_UNITS[STATE_NAMES[i]], f"measured {STATE_NAMES[i]}") for i in meas_index),
        ref=_reference_elements(ref_order, ref_time),
        states=tuple(Element(n, "-", "controller state (forward Euler at Ts)") for n in controller.state_names),
        cmd=_commands(cmd_names),
        params=parameters,
        initial_state=tuple(float(v) for v in x0),
        meas_index=meas_index,
        ref_order=ref_order,
        ref_time=ref_time,
    )


def _commands(names: tuple[str, ...]) -> tuple[Element, ...]:
    out = []
    for n in names:
        base = n.removesuffix("_cmd")
        if base in COMMAND_UNITS:
            out.append(Element(n, COMMAND_UNITS[base], COMMAND_TEXT[base]))
        else:
            out.append(Element(n, "N", f"thrust of rotor {n[-1]} after the mixer, clipped to [T_min, T_max]"))
    return tuple(out)


def _values(v: Value, size: int) -> tuple[float, ...]:
    arr = np.atleast_1d(np.asarray(v, dtype=float)).ravel()
    return tuple(float(a) for a in (np.repeat(arr, size) if arr.size == 1 and size > 1 else arr))
