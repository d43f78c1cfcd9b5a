"""The search space: tuned gains mapped into ``p`` so that no constraint can break.

A dimension sets one gain (one axis, or all axes of a per-axis gain); L2 and L4 are tuned through
``4 L2 / L1^2`` in (0, 1] and ``4 L4 / L3^2`` in (0, 1), so (22) and (58) hold by construction.  The
same map is available symbolically (``theta -> p``) for the gradient refinement.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import optuna

from workbench.model.parameters import AXES, ParameterLayout, suggest
from workbench.study.tuning_spec import GainRange, TuningSpecError

# (dependent, partner, strict): 4 dependent <= partner^2 (22), < for (58)
RATIO_PAIRS = {"L2": ("L1", False), "L4": ("L3", True)}
STRICT_MARGIN = 1e-9  # keeps a strict inequality strict at the closed end of a range


@dataclass(frozen=True)
class Dimension:
    param: str  # the optuna parameter name
    low: float
    high: float
    log: bool
    slots: tuple[int, ...]  # entries of p it sets
    partners: tuple[int, ...] = ()  # for ratio dimensions: the partner slot of each slot

    @property
    def ratio(self) -> bool:
        return bool(self.partners)

    def distribution(self) -> optuna.distributions.FloatDistribution:
        return optuna.distributions.FloatDistribution(self.low, self.high, log=self.log)

    def to_internal(self, v: float) -> float:
        return math.log(v) if self.log else v


def _slots(layout: ParameterLayout, name: str) -> tuple[str, tuple[int, ...]]:
    """Base gain name and the p slots of ``name`` ("c2", "c2[phi]" or "eps")."""
    base, _, axis = name.partition("[")
    if base not in layout.names:
        raise TuningSpecError(f"tuning.gains.{name}", f"unknown gain{suggest(base, layout.names)}")
    spec, sl = layout.spec(base), layout.slice(base)
    if axis:
        axis = axis.rstrip("]")
        if not spec.per_axis or axis not in AXES:
            raise TuningSpecError(f"tuning.gains.{name}", f"{base} has no axis {axis!r} (per-axis gains: name[phi|theta|psi])")
        return base, (sl.start + AXES.index(axis),)
    return base, tuple(range(sl.start, sl.stop))


@dataclass(frozen=True)
class SearchSpace:
    layout: ParameterLayout
    p0: np.ndarray
    dims: tuple[Dimension, ...]

    @classmethod
    def build(cls, ranges: tuple[GainRange, ...], layout: ParameterLayout, p0: np.ndarray, gain_names: tuple[str, ...]) -> SearchSpace:
        direct: list[Dimension] = []
        ratio: list[Dimension] = []
        taken: dict[int, str] = {}
        for r in ranges:
            base, slots = _slots(layout, r.name)
            field = f"tuning.gains.{r.name}"
            if base not in gain_names:
                raise TuningSpecError(field, f"{base} is not a gain of this controller")
            for s in slots:
                if s in taken:
                    raise TuningSpecError(field, f"overlaps tuning.gains.{taken[s]}")
                taken[s] = r.name
            if base in RATIO_PAIRS:
                if not r.ratio:
                    partner = RATIO_PAIRS[base][0]
                    raise TuningSpecError(
                        field,
                        f"{base} is tuned through the ratio 4*{base}/{partner}^2 so that "
                        "the condition holds; give ratio = [lo, hi] in (0, 1]",
                    )
                partner, strict = RATIO_PAIRS[base]
                pslots = tuple(layout.slice(partner).start + (s - layout.slice(base).start) for s in slots)
                high = min(r.high, 1 - STRICT_MARGIN) if strict else r.high
                ratio.append(Dimension(f"{r.name}/ratio", r.low, high, False, slots, pslots))
                continue
            if r.ratio:
                raise TuningSpecError(field, "the ratio form is only for L2 and L4")
            interval = layout.spec(base).interval
            for v in (r.low, r.high):
                if not interval.contains(v):
                    raise TuningSpecError(field, f"range [{r.low:g}, {r.high:g}] leaves {interval.describe(base)}")
            direct.append(Dimension(r.name, r.low, r.high, r.log, slots))
        direct = [_respect_fixed_partner(d, layout, p0, {s for dim in ratio for s in dim.slots}) for d in direct]
        return cls(layout=layout, p0=np.asarray(p0, float), dims=tuple(direct + ratio))

    def distributions(self) -> dict[str, optuna.distributions.BaseDistribution]:
        return {d.param: d.distribution() for d in self.dims}

    def to_p(self, params: dict[str, float]) -> np.ndarray:
        p = self.p0.copy()
        for d in self.dims:
            v = params[d.param]
            if d.ratio:
                for s, ps in zip(d.slots, d.partners):
                    p[s] = v * p[ps] ** 2 / 4
            else:
                p[list(d.slots)] = v
        return p

    def internal_bounds(self) -> list[tuple[float, float]]:
        return [(d.to_internal(d.low), d.to_internal(d.high)) for d in self.dims]

    def to_internal(self, params: dict[str, float]) -> np.ndarray:
        return np.array([d.to_internal(params[d.param]) for d in self.dims])

    def from_internal(self, theta: np.ndarray) -> dict[str, float]:
        out = {}
        for d, v in zip(self.dims, theta):
            value = math.exp(v) if d.log else float(v)
            out[d.param] = min(max(value, d.low), d.high)  # round-off at the bounds
        return out

    def symbolic(self) -> ca.Function:
        """``theta -> p`` as a CasADi Function, for exact gradients in the tuned coordinates."""
        theta = ca.MX.sym("theta", len(self.dims))
        entries = [ca.MX(v) for v in self.p0]
        for k, d in enumerate(self.dims):
            value = ca.exp(theta[k]) if d.log else theta[k]
            if d.ratio:
                for s, ps in zip(d.slots, d.partners):
                    entries[s] = value * entries[ps] ** 2 / 4
            else:
                for s in d.slots:
                    entries[s] = value
        return ca.Function("theta_to_p", [theta], [ca.vertcat(*entries)], ["theta"], ["p"])


def _respect_fixed_partner(d: Dimension, layout: ParameterLayout, p0: np.ndarray, ratio_slots: set[int]) -> Dimension:
    """A tuned L1 (L3) with a fixed L2 (L4): raise its low end to keep (22) ((58))."""
    base = d.param.partition("[")[0]
    for dep, (partner, strict) in RATIO_PAIRS.items():
        if base != partner:
            continue
        offsets = [s - layout.slice(partner).start for s in d.slots]
        deps = [layout.slice(dep).start + o for o in offsets]
        if any(s in ratio_slots for s in deps):
            return d
        need = max(2 * math.sqrt(p0[s]) for s in deps) * (1 + STRICT_MARGIN if strict else 1)
        if need > d.high:
            raise TuningSpecError(
                f"tuning.gains.{d.param}",
                f"range [{d.low:g}, {d.high:g}] cannot meet "
                f"{partner}^2 {'>' if strict else '>='} 4*{dep} with {dep} fixed (needs {partner} >= {need:g})",
            )
        return Dimension(d.param, max(d.low, need), d.high, d.log, d.slots)
    return d
