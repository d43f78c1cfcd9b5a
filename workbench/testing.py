"""The contract every controller meets, as a check any controller package runs on itself.

:func:`check_controller` returns a :class:`ContractReport` of named findings (declarations, law shapes,
signals, finite at t = 0, finite over a short closed-loop run of the paper scenario, AD gradient against
finite differences, every interval and condition enforced); ``report.raise_if_failed()`` turns it into one assertion for a test suite::

    def test_contract():
        check_controller(MyController).raise_if_failed()

What each check asks: docs/plugins.md.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import partial
from typing import TypeVar

import casadi as ca
import numpy as np

from workbench.control.base import ESTIMATE, SLIDING, ControlContext, Controller
from workbench.loop.closed_loop import ClosedLoop, Scenario
from workbench.model.parameters import AXES, Condition, ParameterError, ParameterLayout, ParamSpec, Value, axis_value
from workbench.model.plant import DISTURBANCE_NAMES, PLANT_SPECS, STATE_NAMES, TRACKED, PlantParams, PlantState
from workbench.resources import studies_dir
from workbench.simulation.rk4 import rk4_step

T = TypeVar("T")

REPORT_SIGNALS: tuple[str, ...] = (ESTIMATE, SLIDING)
CHANNELS = len(TRACKED)

# The smooth horizon of the gradient check: 50 RK4 steps of 1 ms from an offset start towards
# slow sinusoidal references, so no error crosses zero (the guarded kinks of sig, sign, |.|).
GRADIENT_STEPS = 50
GRADIENT_DT = 1e-3
GRADIENT_START = {"z": 0.5, "phi": 0.1, "theta": -0.1, "psi": 0.05}
GRADIENT_REFERENCE = ("1 + 0.1*sin(t)", "0.05*sin(2*t)", "-0.05*sin(2*t)", "0.02*sin(t)")
FD_STEP = 1e-6  # relative step of the central differences
FD_RTOL = 1e-4  # per slot, relative to the largest gradient entry
# The closed-loop run: the first second of studies/paper.toml at its dt, the controller's default gains.
RUN_STUDY = "paper.toml"
RUN_DURATION = 1.0  # s
# Scalings of the defaults tried to find a point that breaks a condition.
VIOLATION_FACTORS = (1e-3, 1e-2, 0.1, 0.5, 2.0, 10.0, 100.0, 1e3)


@dataclass(frozen=True)
class Finding:
    """One check: its name, whether it holds, and a one-line detail."""

    check: str
    ok: bool
    detail: str


class ContractError(AssertionError):
    """A controller breaks its contract; the message lists every failed check, one per line."""


@dataclass(frozen=True)
class ContractReport:
    """Every finding of :func:`check_controller` on one class."""

    kind: str
    findings: tuple[Finding, ...]

    @property
    def ok(self) -> bool:
        return all(f.ok for f in self.findings)

    def failures(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.findings if not f.ok)

    def raise_if_failed(self) -> ContractReport:
        """``self`` if every check holds, else :class:`ContractError`."""
        if not self.ok:
            raise ContractError(
                f"controller {self.kind!r} breaks its contract:\n" + "\n".join(f"  {f.check}: {f.detail}" for f in self.failures())
            )
        return self

    def __str__(self) -> str:
        width = max(len(f.check) for f in self.findings)
        return "\n".join(f"{'ok  ' if f.ok else 'FAIL'} {f.check.ljust(width)}  {f.detail}" for f in self.findings)


def check_controller(cls: type[Controller]) -> ContractReport:
    """Run the contract on a controller class; never raises for a broken controller (see the report).

    Example::

        >>> from workbench.control import NtsmDsc
        >>> check_controller(NtsmDsc).ok
        True
    """
    kind = str(getattr(cls, "kind", cls.__name__))
    findings: list[Finding] = []
    declared = _guard(findings, "declarations", lambda: _declarations(cls))
    if declared is None:
        return ContractReport(kind, tuple(findings))
    ctrl, layout = declared
    law_ok = _guard(findings, "law", lambda: _law_shapes(ctrl, layout))
    if law_ok is None:
        return ContractReport(kind, tuple(findings))
    if _guard(findings, "signals", lambda: _signals(law_ok)) is None:
        return ContractReport(kind, tuple(findings))
    if _guard(findings, "finite at t = 0", lambda: _finite_at_zero(ctrl, layout)) is not None:  # else the run fails at 0 too
        _guard(findings, f"finite over {RUN_DURATION:g} s", lambda: _finite_run(ctrl))
    _guard(findings, "gradient", lambda: _gradient(ctrl, layout))
    for spec in layout.specs[: len(ctrl.gain_specs)]:
        _guard(findings, f"interval {spec.name}", partial(_interval_enforced, layout, spec))
    for cond in layout.conditions:
        _guard(findings, f"condition {cond.rule}", partial(_condition_enforced, layout, cond))
    return ContractReport(kind, tuple(findings))


def _guard(findings: list[Finding], name: str, check: Callable[[], tuple[T, str]]) -> T | None:
    """Record ``check``'s outcome; a failure is its exception's message, in one line."""
    try:
        value, detail = check()
    except Exception as exc:  # noqa: BLE001 -- every failure of a plug-in becomes a finding, not a crash
        findings.append(Finding(name, False, " ".join(f"{type(exc).__name__}: {exc}".split())))
        return None
    findings.append(Finding(name, True, detail))
    return value


def _declarations(cls: type[Controller]) -> tuple[tuple[Controller, ParameterLayout], str]:
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind:
        raise ValueError("kind must be a non-empty string")
    label = getattr(cls, "label", kind)
    if not isinstance(label, str) or not label:
        raise ValueError("label must be a non-empty string (default: the kind)")
    ctrl = cls()
    specs, conds, states = tuple(ctrl.gain_specs), tuple(ctrl.conditions), tuple(ctrl.state_names)
    for s in specs:
        if not isinstance(s, ParamSpec):
            raise TypeError(f"gain_specs holds a {type(s).__name__}, not a ParamSpec")
        if not (s.unit and s.source and s.description):
            raise ValueError(f"gain {s.name}: unit, description and source must be given")
        if s.per_axis != isinstance(s.default, tuple) or (isinstance(s.default, tuple) and len(s.default) != len(AXES)):
            raise ValueError(f"gain {s.name}: a per-axis default is a tuple (phi, theta, psi), a scalar's a number; got {s.default!r}")
    plant = {s.name for s in PLANT_SPECS}
    names = [s.name for s in specs]
    clash = sorted({n for n in names if names.count(n) > 1} | (set(names) & plant))
    if clash:
        raise ValueError(f"gain names declared twice or shadowing a plant parameter: {', '.join(clash)}")
    by_name = {s.name: s for s in specs}
    for c in conds:
        if not isinstance(c, Condition):
            raise TypeError(f"conditions holds a {type(c).__name__}, not a Condition")
        unknown = [n for n in c.names if n not in by_name]
        if unknown:
            raise ValueError(f"condition {c.rule}: undeclared gain(s) {', '.join(unknown)}")
        if c.per_axis and not all(by_name[n].per_axis for n in c.names):
            raise ValueError(f"condition {c.rule}: per-axis, but not every gain it names is per-axis")
    if len(set(states)) != len(states) or set(states) & set(STATE_NAMES):
        raise ValueError("state names must be unique and distinct from the plant's")
    if not all(isinstance(n, str) and n for n in states):
        raise ValueError("state names must be non-empty strings")
    layout = ParameterLayout(specs + PLANT_SPECS, conds)
    try:
        layout.vector()
    except ParameterError as exc:
        raise ValueError(f"the defaults break a declared rule: {exc}") from None
    return (ctrl, layout), (
        f"kind {kind!r}, label {label!r}: {len(specs)} gains "
        f"({sum(s.size for s in specs)} slots), {len(conds)} conditions, {len(states)} states"
    )


def _context(layout: ParameterLayout, nxc: int) -> tuple[ControlContext, ca.SX, ca.SX, ca.SX]:
    t = ca.SX.sym("t")
    x, p = ca.SX.sym("x", len(STATE_NAMES) + nxc), ca.SX.sym("p", layout.size)
    sym = layout.symbols(p)
    ctx = ControlContext(
        t=t,
        plant=PlantState.split(x[: len(STATE_NAMES)]),
        pp=PlantParams.from_symbols(sym),
        gains=sym,
        ref=ca.SX.zeros(CHANNELS),
        ref_dot=ca.SX.zeros(CHANNELS),
    )
    return ctx, t, x, p


def _law_shapes(ctrl: Controller, layout: ParameterLayout) -> tuple[dict[str, tuple[int, ...]], str]:
    nxc = len(ctrl.state_names)
    ctx, _, x, _ = _context(layout, nxc)
    law = ctrl.law(ctx, x[len(STATE_NAMES) :])
    if law.u.shape != (CHANNELS, 1):
        raise ValueError(f"u must be 4 x 1 (uF, u1, u2, u3), got {law.u.shape[0]} x {law.u.shape[1]}")
    if law.state_dot.shape != (nxc, 1):
        raise ValueError(f"state_dot must be {nxc} x 1 (one per state name), got {law.state_dot.shape}")
    shapes = {name: tuple(ca.SX(v).shape) for name, v in law.signals.items()}
    wrong = [f"{n} {s[0]}x{s[1]}" for n, s in shapes.items() if s != (CHANNELS, 1)]
    if wrong:
        raise ValueError(f"every signal must be a 4-vector over (z, phi, theta, psi): {', '.join(wrong)}")
    return shapes, f"u 4 x 1, {nxc} state derivatives, signals {', '.join(shapes)}"


def _signals(shapes: Mapping[str, tuple[int, ...]]) -> tuple[bool, str]:
    missing = [s for s in REPORT_SIGNALS if s not in shapes]
    if missing:
        raise ValueError(
            f"missing signal(s) the reports need: {', '.join(missing)} ({ESTIMATE}: disturbance estimate, {SLIDING}: sliding surface)"
        )
    return True, f"{', '.join(REPORT_SIGNALS)} present"


def _scenario(reference: tuple[str, ...] | None) -> Scenario:
    from workbench.study.expressions import parse_expression

    t = ca.SX.sym("t")
    ref = ca.SX.zeros(CHANNELS) if reference is None else ca.vertcat(*(parse_expression(r, {"t": t}) for r in reference))
    return Scenario(t=t, reference=ref, disturbance=ca.SX.zeros(len(DISTURBANCE_NAMES)))


def _finite_at_zero(ctrl: Controller, layout: ParameterLayout) -> tuple[bool, str]:
    model = ClosedLoop(ctrl, _scenario(None))
    t, x, p = ca.SX.sym("t"), ca.SX.sym("x", model.nx), ca.SX.sym("p", layout.size)
    w = ca.SX(0, 1)
    xdot, y = model.ode(t, x, p, w), model.outputs(t, x, p, w)
    xp = ca.vertcat(x, p)
    f = ca.Function("at_zero", [t, x, p], [xdot, y, ca.jacobian(xdot, xp), ca.jacobian(y, xp)])
    values = f(0.0, np.zeros(model.nx), layout.vector())
    bad = [
        name
        for name, v in zip(("xdot", "signals", "d xdot / d(x, p)", "d signals / d(x, p)"), values)
        if not np.all(np.isfinite(np.asarray(ca.DM(v))))
    ]
    if bad:
        raise ValueError(f"not finite at t = 0 with zero errors: {', '.join(bad)}")
    return True, f"ODE, {len(model.signal_names)} signals and their Jacobians in (x, p) finite"


def _finite_run(ctrl: Controller) -> tuple[None, str]:
    """RK4 over the first ``RUN_DURATION`` of the paper scenario (its initial state, plant and dt);
    a failure names the first signal (or state) that is not finite and its time."""
    from workbench.study.build import scenario_from_study
    from workbench.study.schema import load_study

    study = load_study(studies_dir() / RUN_STUDY)
    model = ClosedLoop(ctrl, scenario_from_study(study))
    dt = study.simulation.dt
    steps = round(RUN_DURATION / dt)
    times = np.arange(steps + 1) * dt
    p = model.layout.vector(dict(study.plant))
    w = np.zeros(0)
    run = rk4_step(model.ode, dt).mapaccum("run", steps)
    states = np.hstack(
        [
            model.initial_state(dict(study.initial), p)[:, None],
            np.asarray(run(model.initial_state(dict(study.initial), p), times[None, :-1], p, w)),
        ]
    )
    signals = np.asarray(model.outputs.map(steps + 1)(times[None, :], states, p, w))
    for names, values in ((model.signal_names, signals), (model.state_names, states)):
        bad = ~np.isfinite(values)
        if bad.any():
            k = int(np.flatnonzero(bad.any(axis=0))[0])
            row = int(np.flatnonzero(bad[:, k])[0])
            others = int(bad[:, k].sum()) - 1
            raise ValueError(f"{names[row]} = {values[row, k]} at t = {times[k]:.4g} s (and {others} more at that time) on {RUN_STUDY}")
    return None, f"{steps} RK4 steps of {dt:g} s on {RUN_STUDY}: {len(model.signal_names)} signals and {model.nx} states finite"


def _gradient(ctrl: Controller, layout: ParameterLayout) -> tuple[None, str]:
    model = ClosedLoop(ctrl, _scenario(GRADIENT_REFERENCE))
    step = rk4_step(model.ode, GRADIENT_DT)
    p = ca.MX.sym("p", layout.size)
    w = ca.MX(0, 1)
    x = ca.MX(model.initial_state(GRADIENT_START))
    err = [model.signal_names.index(f"err_{c}") for c in TRACKED]
    u = [model.signal_names.index(n) for n in ("uF", "u1", "u2", "u3")]
    cost = ca.MX(0)
    for k in range(GRADIENT_STEPS):
        y = model.outputs(k * GRADIENT_DT, x, p, w)
        cost += ca.sumsqr(y[err]) + ca.sumsqr(y[u]) * GRADIENT_DT
        x = step(x, k * GRADIENT_DT, p, w)
    f = ca.Function("cost", [p], [cost, ca.gradient(cost, p)])
    p0 = layout.vector()
    exact = np.asarray(f(p0)[1]).ravel()
    slots = layout.slot_names()
    gains = sum(s.size for s in ctrl.gain_specs)
    scale = float(np.max(np.abs(exact[:gains]))) if gains else 0.0
    worst, where = 0.0, ""
    for i in range(gains):
        h = FD_STEP * (abs(p0[i]) or 1.0)
        up, down = p0.copy(), p0.copy()
        up[i] += h
        down[i] -= h
        fd = (float(f(up)[0]) - float(f(down)[0])) / (2 * h)
        gap = abs(fd - exact[i])
        if not math.isfinite(gap) or gap > FD_RTOL * max(scale, abs(exact[i])) + 1e-12:
            raise ValueError(f"d cost / d {slots[i]}: AD {exact[i]:.6e} vs finite differences {fd:.6e}")
        if gap > worst:
            worst, where = gap, slots[i]
    return None, (
        f"{gains} gain slots over {GRADIENT_STEPS} steps of {GRADIENT_DT:g} s: largest |AD - FD| "
        f"{worst:.2e} ({where or '-'}) against max |gradient| {scale:.2e}"
    )


def _one_line(exc: ParameterError, must_name: str) -> str:
    text = str(exc)
    if "\n" in text or must_name not in text:
        raise ValueError(f"the error must be one line naming {must_name!r}, got {text!r}")
    return text


def _interval_enforced(layout: ParameterLayout, spec: ParamSpec) -> tuple[None, str]:
    iv = spec.interval
    outside = [
        v
        for v in (
            (iv.lo - 1.0 if not iv.lo_open else iv.lo) if iv.lo is not None else None,
            (iv.hi + 1.0 if not iv.hi_open else iv.hi) if iv.hi is not None else None,
            math.nan,
        )
        if v is not None
    ]
    for v in outside:
        try:
            layout.vector({spec.name: v})
        except ParameterError as exc:
            _one_line(exc, spec.name)
            continue
        raise ValueError(f"{spec.name} = {v:g} breaks {iv.describe(spec.name)} but was accepted")
    return None, f"{spec.name} in {iv.notation()}: {', '.join(f'{v:g}' for v in outside)} refused"


def _slots(v: Value) -> tuple[float, ...]:
    return v if isinstance(v, tuple) else (v,)


def _condition_enforced(layout: ParameterLayout, cond: Condition) -> tuple[None, str]:
    defaults = layout.defaults()
    specs = [layout.spec(n) for n in cond.names]

    def axis_values(values: Mapping[str, Value], axis: int) -> list[float]:
        return [axis_value(values[n], axis) for n in cond.names]

    for factors in itertools.product(VIOLATION_FACTORS, repeat=len(cond.names)):
        trial: dict[str, Value] = dict(defaults)
        for s, k in zip(specs, factors):
            d = defaults[s.name]
            trial[s.name] = (k * d[0], k * d[1], k * d[2]) if isinstance(d, tuple) else k * d
        if not all(s.interval.contains(v) for s in specs for v in _slots(trial[s.name])):
            continue
        if all(cond.predicate(*axis_values(trial, a)) for a in range(len(AXES) if cond.per_axis else 1)):
            continue
        try:
            layout.vector({s.name: trial[s.name] for s in specs})
        except ParameterError as exc:
            return None, f"refused: {_one_line(exc, cond.rule)}"
        raise ValueError(f"{', '.join(f'{s.name} = {trial[s.name]}' for s in specs)} breaks {cond.rule} but was accepted")
    raise ValueError(f"no scaling of the defaults by {VIOLATION_FACTORS} breaks {cond.rule}: cannot show it is enforced")
