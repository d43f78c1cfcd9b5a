"""The results of a sensitivity analysis: reported gradients, their verdicts and elasticities, and the rankings.

>>> elasticity(2.0, 4.0, 1.5)  # p/J dJ/dp
0.75
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from workbench.model.plant import PLANT_SPECS, TRACKED
from workbench.sensitivity.gradients import METRIC_KEYS
from workbench.sensitivity.verdict import Verdict
from workbench.study.build import Experiment
from workbench.study.sensitivity_spec import EXACT

COST = "cost"
EFFORT = "effort"
COST_KEYS: tuple[str, ...] = tuple(f"rmse.{c}" for c in TRACKED)
EFFORT_KEYS: tuple[str, ...] = tuple(f"effort.{c}" for c in TRACKED)
# every reported key: the 16 metrics, the total effort, the tuning cost
KEYS: tuple[str, ...] = METRIC_KEYS + (EFFORT, COST)
# time-series seeds: this many top gains of the cost, plus each channel's top RMSE gain (no panel stays empty)
TIME_SERIES_COST_GAINS = 4


def elasticity(value: float, J: float, gradient: float) -> float | None:
    """``∂ln J/∂ln p = p/J · ∂J/∂p``; ``None`` where ``J = 0``, ``p = 0`` or a term is not finite."""
    if J == 0.0 or value == 0.0 or not all(math.isfinite(x) for x in (value, J, gradient)):
        return None
    return value / J * gradient


def undefined_reason(value: float, J: float) -> str:
    """Why :func:`elasticity` is ``None`` (for the notes)."""
    if J == 0.0:
        return "J = 0"
    if value == 0.0:
        return "p = 0"
    return "not finite"


def elasticities(values: np.ndarray, J: float, gradients: np.ndarray) -> np.ndarray:
    """Vectorised :func:`elasticity`; NaN where undefined."""
    out = [elasticity(float(p), float(J), float(g)) for p, g in zip(values, gradients)]
    return np.array([np.nan if e is None else e for e in out])


def ranking(names: Sequence[str], elast: np.ndarray) -> tuple[tuple[str, float | None], ...]:
    """``(name, elasticity)`` by decreasing ``|elasticity|`` (stable), undefined ones last as ``None``."""
    defined = [j for j in range(len(names)) if np.isfinite(elast[j])]
    order = sorted(defined, key=lambda j: -abs(float(elast[j])))
    rest = [j for j in range(len(names)) if not np.isfinite(elast[j])]
    return tuple((names[j], float(elast[j])) for j in order) + tuple((names[j], None) for j in rest)


def reported_slots(experiment: Experiment, plant: bool = False) -> tuple[str, ...]:
    """Slot names of the controller gains (``name[phi]`` … for per-axis ones), then the plant's if ``plant``."""
    specs = tuple(experiment.model.controller.gain_specs) + (PLANT_SPECS if plant else ())
    return tuple(n for s in specs for n in s.slot_names())


@dataclass(frozen=True)
class MetricSensitivities:
    """Metric values, reported gradients (NaN where unreliable), their verdicts and elasticities over ``slots``."""

    slots: tuple[str, ...]
    values: np.ndarray  # p at the slots
    metrics: Mapping[str, float]  # key -> J
    gradients: Mapping[str, np.ndarray]  # key -> dJ/dp over slots (NaN where unreliable)
    cost_gradient_s: float  # the cost's adjoint sweeps
    gradient_s: float  # every gradient (cost sweeps included)
    cost_gradient_cpu_s: float = math.nan  # CPU time of the cost's sweeps, all threads (independent of host load)
    verdicts: Mapping[str, tuple[Verdict, ...]] = field(default_factory=dict)  # key -> one per slot
    method: Mapping[str, object] = field(default_factory=lambda: {"method": EXACT})
    estimates: Mapping[str, Mapping[str, np.ndarray]] = field(default_factory=dict)  # key -> name -> raw estimate
    elasticities: Mapping[str, np.ndarray] = field(init=False)  # key -> p/J dJ/dp, NaN where undefined

    def __post_init__(self) -> None:
        e = {k: elasticities(self.values, self.metrics[k], g) for k, g in self.gradients.items()}
        object.__setattr__(self, "elasticities", e)

    def trustworthy_share(self, key: str = COST) -> float:
        """Share of the slots whose ``key`` gradient is reported."""
        return float(np.mean(np.isfinite(self.gradients[key]))) if self.slots else 1.0

    def ranking(self, key: str = COST) -> tuple[tuple[str, float | None], ...]:
        return ranking(self.slots, self.elasticities[key])

    def top(self, n: int, key: str = COST, nonzero: bool = False) -> tuple[str, ...]:
        """The ``n`` slots of largest ``|elasticity|`` of ``key`` (defined ones; with ``nonzero`` not exactly 0)."""
        ranked = [s for s, e in self.ranking(key) if e is not None and (e != 0.0 or not nonzero)]
        return tuple(ranked[:n])

    def undefined(self) -> tuple[tuple[str, str, str], ...]:
        """``(key, slot, reason)`` of every undefined elasticity: the verdict's reason where the gradient is null."""

        def reason(k: str, j: int) -> str:
            if not np.isfinite(self.gradients[k][j]) and k in self.verdicts:
                return f"gradient unreliable: {self.verdicts[k][j].reason}"
            return undefined_reason(float(self.values[j]), self.metrics[k])

        return tuple((k, s, reason(k, j)) for k, e in self.elasticities.items() for j, s in enumerate(self.slots) if not np.isfinite(e[j]))


def time_series_slots(ms: MetricSensitivities, top: int = TIME_SERIES_COST_GAINS) -> tuple[str, ...]:
    """Seeds of the forward sweep: the ``top`` gains of the cost, then the top gain of each ``rmse.*`` not yet in."""
    seeds = list(ms.top(top, COST, nonzero=True))
    for key in COST_KEYS:
        best = ms.top(1, key, nonzero=True)
        if best and best[0] not in seeds:
            seeds.append(best[0])
    return tuple(seeds)
