"""The ``[tuning]`` section of a study, validated into frozen dataclasses.

The search (trials, batch, sampler, objective and weights), the refinement, ``[tuning.gains]``, and the
optional ``[tuning.robust]``, ``[tuning.constraints]``, ``[tuning.requirements]`` and flight-condition
sections for tune only.  Reference: docs/study-files.md and docs/tuning.md.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from workbench.model.conditions import FlightConditions
from workbench.model.parameters import suggest
from workbench.model.plant import TRACKED
from workbench.study.flight import SECTIONS as CONDITION_SECTIONS
from workbench.study.flight import FlightSpecError, parse_conditions
from workbench.study.requirement_names import NAMES as REQUIREMENT_NAMES
from workbench.study.requirement_names import RequirementSettings

SAMPLERS = ("tpe", "cmaes", "nsga2", "random")
REFINE_GRADIENTS = ("smoothed", "linearised")  # tuning/gradient_model.py
OBJECTIVES = ("rmse", "mae")
FIELDS = (
    "trials",
    "batch",
    "seed",
    "sampler",
    "objective",
    "weights",
    "effort_weight",
    "chatter_weight",
    "multi_objective",
    "refine",
    "refine_iterations",
    "refine_starts",
    "refine_gradient",
    "holdout",
    "constraint_margin",
    "gains",
    "robust",
    "constraints",
    "requirements",
    *CONDITION_SECTIONS,
)
BOUND_FIELDS = ("max", "min", "probability")
SETTINGS_FIELDS = ("band", "tail", "after")
RANGE_FIELDS = ("low", "high", "log")
RATIO_FIELDS = ("ratio",)
ROBUST_FIELDS = ("draws", "statistic")
MAX_TRIALS = 1_000_000
# Trials asked together and evaluated as one batch.  The search depends on it (the sampler sees the
# trials told before the batch), not on the number of threads (--workers): the same seed and batch
# give the same trials on any machine.  16 = two chunks of the widest SIMD lane kernel (8 lanes),
# one per thread of a 2-core machine (docs: performance).
DEFAULT_BATCH = 16
MAX_BATCH = 4096
MAX_REFINE_STARTS = 100
MAX_MARGIN = 0.5  # constraint_margin: a bound tightened by half its size or more is another bound
_CVAR = re.compile(r"^cvar(0\.\d+)$")


class TuningSpecError(ValueError):
    def __init__(self, field: str, rule: str) -> None:
        super().__init__(rule)
        self.field, self.rule = field, rule


@dataclass(frozen=True)
class GainRange:
    name: str  # "eps", "c2" (all axes) or "c2[phi]"
    low: float
    high: float
    log: bool = False
    ratio: bool = False  # low/high bound the ratio 4 L2 / L1^2 (or 4 L4 / L3^2)


@dataclass(frozen=True)
class RobustSpec:
    draws: int
    statistic: str  # "mean" or "cvarA"

    @property
    def cvar_level(self) -> float | None:
        m = _CVAR.match(self.statistic)
        return float(m.group(1)) if m else None


@dataclass(frozen=True)
class Constraint:
    """A requirement bound: ``min <= value(name) <= max`` (either side may be absent).

    ``probability`` None: the bound holds on every draw of the tuning (the worst draw); a number P: it
    holds on at least a share P of them (a chance constraint; docs/tuning.md#chance-constraints).
    """

    name: str  # a requirement name, e.g. "peak.uF"
    max: float | None = None
    min: float | None = None
    probability: float | None = None

    def violation(self, value: float | None) -> float:
        """How far ``value`` is outside the bound (0 when met; ``math.inf`` when undefined).

        >>> Constraint("peak.uF", max=25.0).violation(27.5)
        2.5
        """
        if value is None or not math.isfinite(value):
            return math.inf
        return max(0.0, value - self.max if self.max is not None else 0.0, self.min - value if self.min is not None else 0.0)

    def margin(self, value: float | None) -> float | None:
        """How far ``value`` is inside the bound, in the requirement's unit (negative: broken; None: undefined).

        >>> Constraint("peak.uF", max=25.0).margin(20.0), Constraint("min.uF", min=2.0).margin(1.5)
        (5.0, -0.5)
        """
        if value is None or not math.isfinite(value):
            return None
        sides = [self.max - value if self.max is not None else math.inf, value - self.min if self.min is not None else math.inf]
        return float(min(sides))

    def describe(self) -> str:
        """``"<= 25"``, ``">= 2"`` or ``"in [2, 25]"``, then ``" with probability >= 0.95"`` for a chance constraint.

        >>> Constraint("peak.uF", max=25.0, probability=0.95).describe()
        '<= 25 with probability >= 0.95'
        """
        if self.max is not None and self.min is not None:
            text = f"in [{self.min:g}, {self.max:g}]"
        else:
            text = f"<= {self.max:g}" if self.max is not None else f">= {self.min:g}"
        return text if self.probability is None else f"{text} with probability >= {self.probability:g}"

    def tightened(self, margin: float) -> Constraint:
        """The bound moved inwards by ``margin`` of its size: what the tuning holds, so that held-out draws meet the declared one.

        >>> Constraint("tv.uF", max=80.0).tightened(0.05).max, Constraint("min.uF", min=2.0).tightened(0.1).min
        (76.0, 2.2)
        """
        return dataclasses.replace(
            self,
            max=None if self.max is None else self.max - margin * abs(self.max),
            min=None if self.min is None else self.min + margin * abs(self.min),
        )


@dataclass(frozen=True)
class TuningSpec:
    gains: tuple[GainRange, ...]
    trials: int = 100
    seed: int = 0
    batch: int = DEFAULT_BATCH  # trials asked together (see DEFAULT_BATCH)
    sampler: str = "tpe"
    objective: str = "rmse"
    weights: Mapping[str, float] | None = None
    effort_weight: float = 0.0
    chatter_weight: float = 0.0
    multi_objective: bool = False
    refine: bool = True
    refine_iterations: int = 20
    refine_starts: int = 1
    refine_gradient: str = "smoothed"  # REFINE_GRADIENTS (tuning/gradient_model.py)
    holdout: int = 20
    constraint_margin: float = 0.0  # fraction of each bound the search and the refinement keep in reserve
    robust: RobustSpec | None = None
    constraints: tuple[Constraint, ...] = ()
    requirements: RequirementSettings = field(default_factory=RequirementSettings)
    conditions: FlightConditions | None = None  # [tuning.actuators] ...: merged over the study's for tune only

    def designed(self) -> TuningSpec:
        """The spec the search and the refinement use: every constraint :meth:`~Constraint.tightened` by ``constraint_margin``."""
        if not self.constraint_margin:
            return self
        return dataclasses.replace(self, constraints=tuple(c.tightened(self.constraint_margin) for c in self.constraints))

    def channel_weights(self) -> dict[str, float]:
        return {c: (self.weights or {}).get(c, 1.0) for c in TRACKED}

    def metric_weights(self) -> dict[str, float]:
        """The tuning cost, the one definition: its weight on each metric key ``"<metric>.<channel>"``.

        The cost is linear in the Table 1 metrics: the channel weights on the objective (``rmse`` or
        ``mae``), ``chatter_weight`` on every ``chatter.*`` and, unless ``multi_objective`` (effort is
        then the second objective), ``effort_weight`` on every ``effort.*``; a key not listed weighs 0.
        :class:`workbench.tuning.objective.CostModel` builds the cost from it, and
        :func:`workbench.sensitivity.gradients.cost_weights` (the sensitivity's cost, the bench) reads it.

        Example::

            >>> w = DEFAULT_COST.metric_weights()
            >>> w["rmse.z"], w["chatter.z"], w.get("mae.z", 0.0)
            (1.0, 0.0, 0.0)
        """
        out = {f"{self.objective}.{c}": v for c, v in self.channel_weights().items()}
        out.update({f"chatter.{c}": self.chatter_weight for c in TRACKED})
        if not self.multi_objective:
            out.update({f"effort.{c}": self.effort_weight for c in TRACKED})
        return out


# The cost of a study without [tuning]: every default (Table 1's RMSE summed over z (m) and the angles (deg)).
DEFAULT_COST = TuningSpec(gains=())


def _int(field: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise TuningSpecError(field, f"must be an integer in [{lo}, {hi}], got {v!r}")
    return v


def _float(field: str, v: Any, lo: float = 0.0) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
        raise TuningSpecError(field, f"must be a finite number{f' >= {lo:g}' if math.isfinite(lo) else ''}, got {v!r}")
    return float(v)


def _bool(field: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise TuningSpecError(field, f"must be true or false, got {v!r}")
    return v


def _choice(field: str, v: Any, allowed: tuple[str, ...]) -> str:
    if v not in allowed:
        raise TuningSpecError(field, f"must be one of {', '.join(allowed)}{suggest(str(v), allowed)}, got {v!r}")
    return str(v)


def _range(name: str, v: Any) -> GainRange:
    field = f"tuning.gains.{name}"
    if not isinstance(v, dict):
        raise TuningSpecError(field, "must be a table { low = …, high = …, log = false } or { ratio = [lo, hi] }")
    if "ratio" in v:
        extra = set(v) - set(RATIO_FIELDS)
        r = v["ratio"]
        if extra or not isinstance(r, list) or len(r) != 2:
            raise TuningSpecError(field, "ratio form is { ratio = [lo, hi] } with 0 < lo < hi <= 1")
        lo, hi = (_float(field, x) for x in r)
        if not 0 < lo < hi <= 1:
            raise TuningSpecError(field, f"ratio bounds must satisfy 0 < lo < hi <= 1, got [{lo:g}, {hi:g}]")
        return GainRange(name, lo, hi, log=False, ratio=True)
    for key in v:
        if key not in RANGE_FIELDS:
            raise TuningSpecError(f"{field}.{key}", f"unknown field{suggest(key, RANGE_FIELDS)}; allowed: low, high, log")
    if "low" not in v or "high" not in v:
        raise TuningSpecError(field, "needs low and high")
    low, high = _float(f"{field}.low", v["low"], -math.inf), _float(f"{field}.high", v["high"], -math.inf)
    log = _bool(f"{field}.log", v.get("log", False))
    if not low < high:
        raise TuningSpecError(field, f"needs low < high, got [{low:g}, {high:g}]")
    if log and low <= 0:
        raise TuningSpecError(field, "a log range needs low > 0")
    return GainRange(name, low, high, log=log)


def _constraint(name: str, v: Any) -> Constraint:
    field = f'tuning.constraints."{name}"'
    if name not in REQUIREMENT_NAMES:
        raise TuningSpecError(field, f"unknown requirement{suggest(name, REQUIREMENT_NAMES)}; see docs/requirements.md")
    if not isinstance(v, dict) or not set(v) & {"max", "min"} or set(v) - set(BOUND_FIELDS):
        raise TuningSpecError(field, "must be { max = … } and/or { min = … }, optionally with probability = P (0 < P <= 1)")
    hi = _float(f"{field}.max", v["max"], -math.inf) if "max" in v else None
    lo = _float(f"{field}.min", v["min"], -math.inf) if "min" in v else None
    if hi is not None and lo is not None and not lo <= hi:
        raise TuningSpecError(field, f"needs min <= max, got [{lo:g}, {hi:g}]")
    probability = None
    if "probability" in v:
        probability = _float(f"{field}.probability", v["probability"])
        if not 0.0 < probability <= 1.0:
            raise TuningSpecError(f"{field}.probability", f"must be in (0, 1], got {probability:g}")
    return Constraint(name, max=hi, min=lo, probability=probability)


def _settings(v: Any) -> RequirementSettings:
    if not isinstance(v, dict):
        raise TuningSpecError("tuning.requirements", "must be a table { band = 0.02, tail = 0.1, after = … }")
    for key in v:
        if key not in SETTINGS_FIELDS:
            raise TuningSpecError(
                f"tuning.requirements.{key}", f"unknown field{suggest(key, SETTINGS_FIELDS)}; allowed: {', '.join(SETTINGS_FIELDS)}"
            )
    band = _float("tuning.requirements.band", v.get("band", 0.02))
    tail = _float("tuning.requirements.tail", v.get("tail", 0.1))
    for key, x in (("band", band), ("tail", tail)):
        if not 0 < x < 1:
            raise TuningSpecError(f"tuning.requirements.{key}", f"must be in (0, 1), got {x:g}")
    after = _float("tuning.requirements.after", v["after"]) if "after" in v else None
    return RequirementSettings(band=band, tail=tail, after=after)


def parse_tuning(table: Mapping[str, Any], dt: float | None = None) -> TuningSpec:
    """Validate a ``[tuning]`` table (names of gains are checked against the controller later);
    ``dt`` (s), the study's step, validates a ``[tuning.sampling]`` rate.

    >>> spec = parse_tuning({"gains": {"eps": {"low": 0.1, "high": 1.0}}, "actuators": {"T_min": 0, "T_max": 5.4}})
    >>> spec.conditions.actuators
    Actuators(T_min=0.0, T_max=5.4, tau=None)
    """
    for key in table:
        if key not in FIELDS:
            raise TuningSpecError(f"tuning.{key}", f"unknown field{suggest(key, FIELDS)}; allowed: {', '.join(FIELDS)}")
    gains = table.get("gains")
    if not isinstance(gains, dict) or not gains:
        raise TuningSpecError("tuning.gains", "needs at least one gain to tune: [tuning.gains] name = { low, high }")
    weights = table.get("weights", {})
    if not isinstance(weights, dict):
        raise TuningSpecError("tuning.weights", "must be a table { z = 1.0, phi = 1.0, … }")
    for key in weights:
        if key not in TRACKED:
            raise TuningSpecError(f"tuning.weights.{key}", f"unknown channel{suggest(key, TRACKED)}; allowed: z, phi, theta, psi")
    robust = None
    if "robust" in table:
        r = table["robust"]
        if not isinstance(r, dict) or set(r) - set(ROBUST_FIELDS):
            raise TuningSpecError("tuning.robust", 'must be { draws = K, statistic = "mean" | "cvar0.9" }')
        stat = r.get("statistic", "mean")
        level = _CVAR.match(stat) if isinstance(stat, str) else None
        if stat != "mean" and not (level is not None and 0.0 < float(level.group(1)) < 1.0):
            raise TuningSpecError("tuning.robust.statistic", f'must be "mean" or "cvarA" with 0 < A < 1, got {stat!r}')
        robust = RobustSpec(draws=_int("tuning.robust.draws", r.get("draws", 8), 1, 10_000), statistic=stat)
    sampler = _choice("tuning.sampler", table.get("sampler", "tpe"), SAMPLERS)
    multi = _bool("tuning.multi_objective", table.get("multi_objective", False))
    if multi and sampler not in ("nsga2", "random", "tpe"):
        raise TuningSpecError("tuning.sampler", "multi_objective needs nsga2 (or tpe / random)")
    weights = {k: _float(f"tuning.weights.{k}", v) for k, v in weights.items()}
    effort = _float("tuning.effort_weight", table.get("effort_weight", 0.0))
    chatter = _float("tuning.chatter_weight", table.get("chatter_weight", 0.0))
    if chatter == 0.0 and (multi or effort == 0.0) and all(weights.get(c, 1.0) == 0.0 for c in TRACKED):
        others = "chatter_weight" if multi else "effort_weight and chatter_weight"
        raise TuningSpecError("tuning.weights", f"all weights are 0 ({others} too): the cost is 0 for any gains")
    return TuningSpec(
        gains=tuple(_range(k, v) for k, v in gains.items()),
        trials=_int("tuning.trials", table.get("trials", 100), 0, MAX_TRIALS),
        batch=_int("tuning.batch", table.get("batch", DEFAULT_BATCH), 1, MAX_BATCH),
        seed=_int("tuning.seed", table.get("seed", 0), 0, 2**32 - 1),
        sampler=sampler,
        objective=_choice("tuning.objective", table.get("objective", "rmse"), OBJECTIVES),
        weights=weights,
        effort_weight=effort,
        chatter_weight=chatter,
        multi_objective=multi,
        refine=_bool("tuning.refine", table.get("refine", True)),
        refine_iterations=_int("tuning.refine_iterations", table.get("refine_iterations", 20), 0, 10_000),
        refine_starts=_int("tuning.refine_starts", table.get("refine_starts", 1), 1, MAX_REFINE_STARTS),
        refine_gradient=_choice("tuning.refine_gradient", table.get("refine_gradient", "smoothed"), REFINE_GRADIENTS),
        holdout=_int("tuning.holdout", table.get("holdout", 20), 0, 10_000),
        constraint_margin=_margin(table.get("constraint_margin", 0.0)),
        robust=robust,
        constraints=tuple(_constraint(k, v) for k, v in _table("tuning.constraints", table.get("constraints", {})).items()),
        requirements=_settings(table.get("requirements", {})),
        conditions=_conditions(table, dt),
    )


def _conditions(table: Mapping[str, Any], dt: float | None) -> FlightConditions | None:
    """The ``[tuning.<section>]`` flight conditions, parsed by the study's own parser."""
    sub = {k: table[k] for k in CONDITION_SECTIONS if k in table}
    if "sampling" in sub and dt is None:
        raise TuningSpecError("tuning.sampling", "needs the study's [simulation] dt to check the rate")
    try:
        return parse_conditions(sub, dt if dt is not None else math.nan)
    except FlightSpecError as exc:
        raise TuningSpecError(f"tuning.{exc.field}", exc.rule) from None


def _margin(v: Any) -> float:
    x = _float("tuning.constraint_margin", v)
    if not x < MAX_MARGIN:
        raise TuningSpecError("tuning.constraint_margin", f"must be in [0, {MAX_MARGIN:g}), got {x:g}")
    return x


def _table(field: str, v: Any) -> Mapping[str, Any]:
    if not isinstance(v, dict):
        raise TuningSpecError(field, "must be a table")
    return v
