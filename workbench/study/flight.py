"""The flight-condition sections of a study: ``[actuators]``, ``[sampling]``, ``[sensors]``, ``[uncertainty]``.

Each is optional; all absent gives None (the idealised loop).  Parsed into the frozen
dataclasses of :mod:`workbench.model.conditions`; a broken rule raises
:class:`FlightSpecError` naming the field, which the study loader turns into a ``StudyError``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from workbench.model.conditions import (
    DISTRIBUTIONS,
    NORMAL_TRUNCATION,
    UNCERTAIN,
    Actuators,
    FlightConditions,
    Sampling,
    Sensors,
    Uncertainty,
    stiffness_rule,
)
from workbench.model.parameters import suggest
from workbench.model.plant import STATE_NAMES

SECTIONS: tuple[str, ...] = ("actuators", "sampling", "sensors", "uncertainty")
ACTUATOR_FIELDS = ("T_min", "T_max", "tau")
SAMPLING_FIELDS = ("rate", "delay")
SENSOR_FIELDS = ("std", "cutoff", "seed")
# A delay line longer than this many samples is a model of a different system (a transport lag).
MAX_DELAY = 100
# A uniform spread of 100 % or more would let a mass or inertia reach 0.
MAX_UNIFORM_PERCENT = 100.0


class FlightSpecError(ValueError):
    """A flight-condition field breaks a rule; ``field`` is its dotted name."""

    def __init__(self, field: str, rule: str) -> None:
        super().__init__(f"{field}: {rule}")
        self.field, self.rule = field, rule


def parse_conditions(data: Mapping[str, Any], dt: float) -> FlightConditions | None:
    """The declared conditions of a decoded study, or None when no section is present.

    >>> parse_conditions({"sampling": {"rate": 500}}, 0.001).sampling
    Sampling(rate=500.0, delay=0)
    >>> parse_conditions({}, 0.001) is None
    True
    """
    if not any(s in data for s in SECTIONS):
        return None
    return FlightConditions(
        actuators=_actuators(data["actuators"], dt) if "actuators" in data else None,
        sampling=_sampling(data["sampling"], dt) if "sampling" in data else None,
        sensors=_sensors(data["sensors"], dt) if "sensors" in data else None,
        uncertainty=_uncertainty(data["uncertainty"]) if "uncertainty" in data else None,
    )


def merge_conditions(base: FlightConditions | None, over: FlightConditions | None) -> FlightConditions | None:
    """``over``'s sections replacing ``base``'s, section by section (None: the section is not declared).

    >>> c = merge_conditions(FlightConditions(sampling=Sampling(500.0)), FlightConditions(actuators=Actuators(0.0, 5.4)))
    >>> c.actuators.T_max, c.sampling.rate
    (5.4, 500.0)
    """
    if base is None or over is None:
        return over if base is None else base
    return FlightConditions(**{s: getattr(over, s) if getattr(over, s) is not None else getattr(base, s) for s in SECTIONS})


def conditions_toml(c: FlightConditions) -> str:
    """The conditions as study sections (the inverse of :func:`parse_conditions`), for reports and
    for ``workbench montecarlo`` on the same runs.

    >>> print(conditions_toml(FlightConditions(sampling=Sampling(500.0))))
    [sampling]
    rate = 500.0
    delay = 0
    """
    parts = []
    if c.actuators is not None:
        parts.append(
            f"[actuators]\nT_min = {c.actuators.T_min!r}\nT_max = {c.actuators.T_max!r}"
            + (f"\ntau = {c.actuators.tau!r}" if c.actuators.tau is not None else "")
        )
    if c.sampling is not None:
        parts.append(f"[sampling]\nrate = {c.sampling.rate!r}\ndelay = {c.sampling.delay}")
    if c.sensors is not None:
        std = ", ".join(f"{k} = {v!r}" for k, v in c.sensors.std.items())
        parts.append(
            f"[sensors]\nseed = {c.sensors.seed}\nstd = {{ {std} }}"
            + (f"\ncutoff = {c.sensors.cutoff!r}" if c.sensors.cutoff is not None else "")
        )
    if c.uncertainty is not None:
        spread = "\n".join(f"{k} = {{ {kind} = {pct!r} }}" for k, (kind, pct) in c.uncertainty.spread.items())
        parts.append(f"[uncertainty]\n{spread}")
    return "\n".join(parts)


def _table(name: str, value: Any, allowed: tuple[str, ...] | None) -> Mapping[str, Any]:
    if not isinstance(value, dict):
        raise FlightSpecError(name, f"must be a table [{name}], got {type(value).__name__}")
    for key in value:
        if allowed is not None and key not in allowed:
            raise FlightSpecError(f"{name}.{key}", f"unknown field{suggest(key, allowed)}; allowed: {', '.join(allowed)}")
    return value


def _number(name: str, value: Any, lo: float | None = None, strict: bool = True) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise FlightSpecError(name, f"must be a finite number, got {value!r}")
    if lo is not None and (value < lo or (strict and value == lo)):
        raise FlightSpecError(name, f"must be {'>' if strict else '>='} {lo:g}, got {value:g}")
    return float(value)


def _integer(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise FlightSpecError(name, f"must be an integer in [{lo}, {hi}], got {value!r}")
    return value


def _actuators(value: Any, dt: float) -> Actuators:
    t = _table("actuators", value, ACTUATOR_FIELDS)
    for key in ("T_min", "T_max"):
        if key not in t:
            raise FlightSpecError(f"actuators.{key}", "required (N, thrust of one rotor)")
    lo = _number("actuators.T_min", t["T_min"], 0.0, strict=False)
    hi = _number("actuators.T_max", t["T_max"], 0.0)
    if not lo < hi:
        raise FlightSpecError("actuators.T_max", f"must be > T_min = {lo:g} N, got {hi:g}")
    tau = _number("actuators.tau", t["tau"], 0.0) if "tau" in t else None
    _stiff("actuators.tau", None if tau is None else 1.0 / tau, dt, "1 / tau")
    return Actuators(T_min=lo, T_max=hi, tau=tau)


def _sampling(value: Any, dt: float) -> Sampling:
    t = _table("sampling", value, SAMPLING_FIELDS)
    if "rate" not in t:
        raise FlightSpecError("sampling.rate", "required (Hz, the controller's sample rate)")
    s = Sampling(rate=_number("sampling.rate", t["rate"], 0.0), delay=_integer("sampling.delay", t.get("delay", 0), 0, MAX_DELAY))
    try:
        s.ratio(dt)
    except ValueError as exc:
        raise FlightSpecError("sampling.rate", f"{exc} (dt = {dt:g} s)") from None
    return s


def _sensors(value: Any, dt: float) -> Sensors:
    t = _table("sensors", value, SENSOR_FIELDS)
    std = _table("sensors.std", t.get("std", {}), STATE_NAMES)
    if not std:
        raise FlightSpecError("sensors.std", f"declare at least one standard deviation (of {', '.join(STATE_NAMES)})")
    values = {k: _number(f"sensors.std.{k}", v, 0.0, strict=False) for k, v in std.items()}
    cutoff = _number("sensors.cutoff", t["cutoff"], 0.0) if "cutoff" in t else None
    _stiff("sensors.cutoff", None if cutoff is None else 2 * math.pi * cutoff, dt, "2 pi cutoff")
    seed = t.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise FlightSpecError("sensors.seed", f"must be a non-negative integer, got {seed!r}")
    return Sensors(std=MappingProxyType(values), cutoff=cutoff, seed=seed)


def _stiff(field: str, rate: float | None, dt: float, what: str) -> None:
    rule = None if rate is None else stiffness_rule(rate, dt, what)
    if rule is not None:
        raise FlightSpecError(field, rule)


def _uncertainty(value: Any) -> Uncertainty:
    t = _table("uncertainty", value, UNCERTAIN)
    if not t:
        raise FlightSpecError("uncertainty", f"declare at least one parameter (of {', '.join(UNCERTAIN)})")
    spread: dict[str, tuple[str, float]] = {}
    for name, dist in t.items():
        field = f"uncertainty.{name}"
        d = _table(field, dist, DISTRIBUTIONS)
        if len(d) != 1:
            raise FlightSpecError(field, "give one distribution: { uniform = percent } or { normal = percent }")
        kind, pct = next(iter(d.items()))
        pct = _number(f"{field}.{kind}", pct, 0.0, strict=False)
        limit = MAX_UNIFORM_PERCENT if kind == "uniform" else MAX_UNIFORM_PERCENT / NORMAL_TRUNCATION
        if pct >= limit:
            raise FlightSpecError(f"{field}.{kind}", f"must be < {limit:g} % (the parameter must stay positive), got {pct:g}")
        spread[name] = (kind, pct)
    return Uncertainty(spread=MappingProxyType(spread))
