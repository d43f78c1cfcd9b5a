"""One named parameter vector ``p``: gains and physical parameters.

Every entry is declared once, with its unit, its bounds and the paper's
condition it comes from.  Per-axis entries (attitude gains) expand to three
slots ``name[phi]``, ``name[theta]``, ``name[psi]``.  Compiled functions take
``p`` as an input, so a new gain set never rebuilds a graph.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import casadi as ca
import numpy as np

from workbench.errors import InputError

AXES: tuple[str, ...] = ("phi", "theta", "psi")

Value = float | tuple[float, float, float]
Sym = TypeVar("Sym", ca.SX, ca.MX)  # p is SX in the loop, MX in graphs built on a simulation


class ParameterError(InputError):
    """A parameter value breaks a declared rule; ``field`` names the entry."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
        self.message = message


@dataclass(frozen=True)
class Interval:
    """Admissible interval; ``None`` is unbounded, ``*_open`` makes it strict."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = True
    hi_open: bool = True

    def contains(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        if self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo)):
            return False
        return not (self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi)))

    def describe(self, name: str) -> str:
        left = "" if self.lo is None else f"{self.lo:g} {'<' if self.lo_open else '<='} "
        right = "" if self.hi is None else f" {'<' if self.hi_open else '<='} {self.hi:g}"
        return f"{left}{name}{right}" if (left or right) else f"{name} finite"

    def notation(self) -> str:
        """The interval in bracket notation, an unbounded side as an infinity.

        >>> Interval(lo=0.0).notation(), Interval(lo=0.5, hi=1.0, lo_open=False).notation()
        ('(0, ∞)', '[0.5, 1)')
        >>> Interval(hi=2.0, hi_open=False).notation()
        '(-∞, 2]'
        """
        left = "(-∞" if self.lo is None else f"{'(' if self.lo_open else '['}{self.lo:g}"
        right = "∞)" if self.hi is None else f"{self.hi:g}{')' if self.hi_open else ']'}"
        return f"{left}, {right}"


POSITIVE = Interval(lo=0.0)
NONNEGATIVE = Interval(lo=0.0, lo_open=False)
UNIT_OPEN = Interval(lo=0.0, hi=1.0)
# p1, p3: (32)/(61) use sig^{2p-1}; a negative exponent is unbounded at the
# filter's fixed point, so p >= 1/2 is needed for the filter to be defined.
FILTER_EXPONENT = Interval(lo=0.5, hi=1.0, lo_open=False)


@dataclass(frozen=True)
class ParamSpec:
    """One declared entry of ``p``."""

    name: str
    default: Value
    unit: str
    interval: Interval
    description: str
    source: str
    per_axis: bool = False

    @property
    def size(self) -> int:
        return 3 if self.per_axis else 1

    def slot_names(self) -> tuple[str, ...]:
        if self.per_axis:
            return tuple(f"{self.name}[{a}]" for a in AXES)
        return (self.name,)


@dataclass(frozen=True)
class Condition:
    """A relation between entries, e.g. L1^2 >= 4 L2 (eq. 22).

    For per-axis conditions the predicate is applied axis by axis.
    """

    rule: str
    names: tuple[str, ...]
    predicate: Callable[..., bool]
    source: str
    per_axis: bool = False


@dataclass(frozen=True)
class ParameterLayout:
    """The ordered layout of ``p`` and the rules on it."""

    specs: tuple[ParamSpec, ...]
    conditions: tuple[Condition, ...] = ()
    _offsets: Mapping[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        offsets: dict[str, int] = {}
        k = 0
        for s in self.specs:
            if s.name in offsets:
                raise ValueError(f"parameter {s.name!r} declared twice")
            offsets[s.name] = k
            k += s.size
        object.__setattr__(self, "_offsets", offsets)

    @property
    def size(self) -> int:
        return sum(s.size for s in self.specs)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.specs)

    def slot_names(self) -> tuple[str, ...]:
        return tuple(n for s in self.specs for n in s.slot_names())

    def spec(self, name: str) -> ParamSpec:
        for s in self.specs:
            if s.name == name:
                return s
        raise KeyError(name)

    def slice(self, name: str) -> slice:
        k = self._offsets[name]
        return slice(k, k + self.spec(name).size)

    def symbols(self, p: Sym) -> dict[str, Sym]:
        """Split a symbolic ``p`` into named scalars / 3-vectors."""
        return {s.name: p[self.slice(s.name)] for s in self.specs}

    def defaults(self) -> dict[str, Value]:
        return {s.name: s.default for s in self.specs}

    def vector(self, values: Mapping[str, float | Sequence[float]] | None = None) -> np.ndarray:
        """Validated numeric ``p``: defaults overridden by ``values``."""
        merged = self.normalise(values or {})
        self.validate(merged)
        out = np.empty(self.size)
        for s in self.specs:
            out[self.slice(s.name)] = merged[s.name]
        return out

    def values(self, p: np.ndarray) -> dict[str, Value]:
        """Inverse of :meth:`vector`."""
        out: dict[str, Value] = {}
        for s in self.specs:
            v = np.asarray(p, dtype=float).ravel()[self.slice(s.name)]
            out[s.name] = (float(v[0]), float(v[1]), float(v[2])) if s.per_axis else float(v[0])
        return out

    def normalise(self, values: Mapping[str, float | Sequence[float]]) -> dict[str, Value]:
        """Defaults plus overrides, per-axis scalars broadcast; shape-checked."""
        merged: dict[str, Value] = dict(self.defaults())
        for name, raw in values.items():
            if name not in self._offsets:
                raise ParameterError(name, f"unknown parameter {name!r}{suggest(name, self.names)}")
            merged[name] = _shape(self.spec(name), raw)
        return merged

    def validate(self, values: Mapping[str, Value]) -> None:
        """Raise :class:`ParameterError` on the first broken rule."""
        for s in self.specs:
            for slot, v in zip(s.slot_names(), _as_tuple(values[s.name])):
                if not s.interval.contains(v):
                    raise ParameterError(s.name, f"{slot} = {v:g} violates {s.interval.describe(s.name)}, {s.source}")
        for c in self.conditions:
            for axis in range(3 if c.per_axis else 1):
                args = [_as_tuple(values[n])[axis] for n in c.names]
                if not c.predicate(*args):
                    where = f"[{AXES[axis]}]" if c.per_axis else ""
                    shown = ", ".join(f"{n}{where} = {a:g}" for n, a in zip(c.names, args))
                    raise ParameterError(c.names[-1], f"{shown} violates {c.rule}, {c.source}")


def scalar(v: Value) -> float:
    """The value of a scalar entry; a per-axis value is a :class:`TypeError` (as ``float(tuple)`` is).

    Example::

        >>> scalar(0.5), scalar(2)
        (0.5, 2.0)
    """
    if isinstance(v, tuple):
        raise TypeError(f"a scalar parameter value was expected, got the per-axis {v!r}")
    return float(v)


def axis_value(v: Value, i: int) -> float:
    """Axis ``i`` (0 phi, 1 theta, 2 psi) of a per-axis entry; a scalar stands for every axis.

    Example::

        >>> axis_value((1.0, 2.0, 3.0), 1), axis_value(4.0, 2)
        (2.0, 4.0)
    """
    return float(v[i]) if isinstance(v, tuple) else float(v)


def _as_tuple(v: Value) -> tuple[float, ...]:
    return v if isinstance(v, tuple) else (v,)


def _shape(spec: ParamSpec, raw: object) -> Value:
    if isinstance(raw, bool) or not isinstance(raw, (int, float, list, tuple)):
        raise ParameterError(spec.name, f"{spec.name} must be a number, got {type(raw).__name__}")
    if isinstance(raw, (list, tuple)):
        if not spec.per_axis:
            raise ParameterError(spec.name, f"{spec.name} is a scalar, got a list")
        if len(raw) != 3 or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in raw):
            raise ParameterError(spec.name, f"{spec.name} takes a number or a list of 3 numbers [phi, theta, psi]")
        return (float(raw[0]), float(raw[1]), float(raw[2]))
    return (float(raw),) * 3 if spec.per_axis else float(raw)


def suggest(name: str, choices: Sequence[str]) -> str:
    """ " (did you mean 'x'?)" or ""."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""
