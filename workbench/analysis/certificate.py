"""A certificate of gains on held-out draws: per constrained requirement the pass count, its rate and
Clopper–Pearson lower bound, the worst value and the margin; one verdict.

A requirement is certified when the lower bound of its pass rate, at the confidence asked for,
reaches its probability (the constraint's own, else the certificate's).  A run that fails (diverges,
leaves the domain) or leaves the requirement undefined counts as a failed draw.  Definitions:
docs/certification.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.analysis.chance import badness, clopper_pearson_lower, passes_to_certify
from workbench.analysis.montecarlo import run_seeds
from workbench.analysis.requirements import unit
from workbench.model.plant import TRACKED
from workbench.study.tuning_spec import Constraint

DEFAULT_DRAWS = 200
DEFAULT_PROBABILITY = 0.95
DEFAULT_CONFIDENCE = 0.95
# the certification's run seeds come from their own stream: seed + this, disjoint from the tuning's
CERTIFY_SEED_OFFSET = 2_000_003
# what a flight hangs on besides the declared bounds: the tracking transient and the tilt; when not
# declared, their worst over the draws is shown beside the verdict (not certified, but not hidden)
TRANSIENT = (*(f"{f}.{c}" for f in ("overshoot", "settling_time") for c in TRACKED), "peak_tilt")


@dataclass(frozen=True)
class RequirementCertificate:
    """One constrained requirement over the held-out draws."""

    constraint: Constraint
    probability: float  # the share of draws it must hold on
    passes: int
    draws: int
    lower_bound: float  # Clopper–Pearson, one-sided, at the certificate's confidence
    worst: float | None  # the worst value over the draws where it is defined (None: nowhere)
    undefined: int  # draws where it is undefined or the run failed (counted as not passing)
    needed: int | None  # the passes these draws need for this probability (None: more draws needed)

    @property
    def rate(self) -> float:
        return self.passes / self.draws

    @property
    def margin(self) -> float | None:
        """The worst value's distance inside the bound (negative: broken in some draw)."""
        return self.constraint.margin(self.worst)

    @property
    def certified(self) -> bool:
        return self.lower_bound >= self.probability

    def record(self) -> dict[str, Any]:
        c = self.constraint
        return {
            "name": c.name,
            "unit": unit(c.name),
            "bound": {"max": c.max, "min": c.min},
            "probability": self.probability,
            "passes": self.passes,
            "draws": self.draws,
            "rate": self.rate,
            "lower_bound": self.lower_bound,
            "worst": self.worst,
            "margin": self.margin,
            "undefined": self.undefined,
            "passes_needed": self.needed,
            "certified": self.certified,
        }


@dataclass(frozen=True)
class Undeclared:
    """A transient requirement no constraint declares: its worst over the draws that ran (None: undefined
    in all of them, a settling time that never settled) and in how many it is undefined."""

    name: str
    worst: float | None
    undefined: int

    def shown(self, ran: int) -> str:
        """``overshoot.z 118 %``, ``settling_time.z 30 s (did not settle in 12 of 500 draws)``."""
        why = "did not settle" if self.name.startswith("settling_time.") else "undefined"
        missing = f"{why} in {self.undefined} of {ran} draws"
        if self.worst is None:
            return f"{self.name} {missing}"
        value = f"{100 * self.worst:.3g} %" if unit(self.name) == "fraction" else f"{self.worst:.3g} {unit(self.name)}"
        return f"{self.name} {value}" + (f" ({missing})" if self.undefined else "")


@dataclass(frozen=True)
class Certificate:
    """The verdict over ``draws`` held-out draws at ``confidence``; :meth:`record` is its JSON."""

    draws: int
    confidence: float
    seed: int  # the stream the run seeds were derived from (see :func:`held_out_seeds`)
    failed_runs: int  # runs that diverged or left the domain (they fail every requirement)
    requirements: tuple[RequirementCertificate, ...]
    undeclared: tuple[Undeclared, ...] = ()  # the TRANSIENT requirements no constraint declares

    @property
    def certified(self) -> bool:
        return all(r.certified for r in self.requirements)

    @property
    def verdict(self) -> str:
        return "certified" if self.certified else "not certified"

    @property
    def failing(self) -> tuple[str, ...]:
        return tuple(r.constraint.name for r in self.requirements if not r.certified)

    def advice(self) -> str:
        """One line: why the verdict; for the requirements that fail, grouped by cause, what to try."""
        if self.certified:
            return f"every requirement's {self.confidence:g}-confidence lower bound reaches its probability on {self.draws} draws"
        groups: dict[str, list[str]] = {}
        for r in self.requirements:
            if r.certified:
                continue
            if r.needed is not None and r.passes >= r.needed - max(1, self.draws // 100):
                hint = "a few passes short: more --draws may certify them"
            elif r.passes == 0:
                hint = "broken in every draw: retune with it as a constraint, or widen the bound"
            elif r.passes < r.draws:
                hint = "broken in some draws: tune with [tuning.robust] draws and these as chance constraints, or widen their bounds"
            else:
                least = math.ceil(math.log(1.0 - self.confidence) / math.log(r.probability))
                hint = f"{self.draws} draws cannot show {r.probability:g} even if every draw passes: use --draws {least} or more"
            groups.setdefault(hint, []).append(
                f"{r.constraint.name} {r.constraint.describe()} ({r.passes}/{r.draws} pass, {r.needed or '-'} needed)"
            )
        return "; ".join(f"{', '.join(names)}: {hint}" for hint, names in groups.items())

    def scope(self) -> str:
        """One line on what the verdict does not cover: the undeclared transient's worst values ("" if none).

        >>> cert = Certificate(9, 0.95, 0, 0, (), (Undeclared("overshoot.z", 1.2, 0), Undeclared("settling_time.z", None, 9)))
        >>> cert.scope().split(";")[0]
        'not declared, so not certified: worst overshoot.z 120 %, settling_time.z did not settle in 9 of 9 draws'
        """
        if not self.undeclared:
            return ""
        shown = ", ".join(u.shown(self.draws - self.failed_runs) for u in self.undeclared)
        return f"not declared, so not certified: worst {shown}; bound them in [tuning.constraints] to certify them"

    def record(self) -> dict[str, Any]:
        return {
            "verdict": self.verdict,
            "certified": self.certified,
            "draws": self.draws,
            "confidence": self.confidence,
            "seed": self.seed,
            "failed_runs": self.failed_runs,
            "requirements": [r.record() for r in self.requirements],
            "advice": self.advice(),
            "undeclared": {u.name: {"worst": u.worst, "undefined": u.undefined} for u in self.undeclared},
        }


def held_out_seeds(seed: int, draws: int, exclude: Sequence[int] | np.ndarray = ()) -> np.ndarray:
    """``draws`` run seeds from the certification's stream of ``seed``, none of them in ``exclude``
    (the tuning's own draws), so a certificate never reuses a draw the gains were tuned on.

    >>> s = held_out_seeds(0, 5, exclude=run_seeds(0, 8))
    >>> len(set(s.tolist())), bool(set(s.tolist()) & set(run_seeds(0, 8).tolist()))
    (5, False)
    """
    banned = {int(s) for s in exclude}
    extra = 0
    while True:
        candidates = [int(s) for s in run_seeds(seed + CERTIFY_SEED_OFFSET, draws + extra)]
        kept = list(dict.fromkeys(s for s in candidates if s not in banned))
        if len(kept) >= draws:
            return np.array(kept[:draws], dtype=np.uint64)
        extra += draws - len(kept)


def worst_of(c: Constraint, values: Sequence[float | None]) -> float | None:
    """The defined value that is worst for ``c`` (None: none defined).

    >>> worst_of(Constraint("min.uF", min=2.0), [3.0, 1.5, None])
    1.5
    """
    known = [v for v in values if v is not None and math.isfinite(v)]
    return max(known, key=lambda v: badness(c, v)) if known else None


def certify_runs(
    per_run: Sequence[Mapping[str, Any]],
    constraints: Sequence[Constraint],
    *,
    confidence: float = DEFAULT_CONFIDENCE,
    probability: float | None = None,
    seed: int = 0,
) -> Certificate:
    """The certificate of Monte Carlo runs (``MonteCarloRuns.per_run``: a ``"requirements"`` mapping, or None
    for a failed run); ``probability`` overrides every constraint's own (default: its own, else 0.95).

    >>> c = Constraint("peak.uF", max=25.0)
    >>> cert = certify_runs([{"requirements": {"peak.uF": 20.0}}] * 199 + [{"requirements": None}], [c])
    >>> cert.verdict, cert.requirements[0].passes, round(cert.requirements[0].lower_bound, 4)
    ('certified', 199, 0.9765)
    """
    if not per_run:
        raise ValueError("a certificate needs at least one run")
    n = len(per_run)
    rows = []
    for c in constraints:
        values = [None if r.get("requirements") is None else r["requirements"].get(c.name) for r in per_run]
        share = probability if probability is not None else c.probability if c.probability is not None else DEFAULT_PROBABILITY
        k = sum(1 for v in values if c.violation(v) == 0.0)
        rows.append(
            RequirementCertificate(
                constraint=c,
                probability=share,
                passes=k,
                draws=n,
                lower_bound=clopper_pearson_lower(k, n, confidence),
                worst=worst_of(c, values),
                undefined=sum(1 for v in values if v is None or not math.isfinite(v)),
                needed=passes_to_certify(share, n, confidence),
            )
        )
    failed = sum(1 for r in per_run if r.get("requirements") is None)
    rest = undeclared(per_run, constraints)
    return Certificate(draws=n, confidence=confidence, seed=seed, failed_runs=failed, requirements=tuple(rows), undeclared=rest)


def undeclared(per_run: Sequence[Mapping[str, Any]], constraints: Sequence[Constraint]) -> tuple[Undeclared, ...]:
    """The :data:`TRANSIENT` requirements of the runs that no constraint declares: each defined in some run,
    and a settling time undefined in every run of a channel whose overshoot is defined (a step it never
    settled from; undefined for lack of a step, it is left out).

    >>> runs = [{"requirements": {"overshoot.z": 0.4, "settling_time.z": None}}, {"requirements": None}]
    >>> [(u.name, u.worst, u.undefined) for u in undeclared(runs, [])]
    [('overshoot.z', 0.4, 0), ('settling_time.z', None, 1)]
    """
    declared = {c.name for c in constraints}
    ran = [r["requirements"] for r in per_run if r.get("requirements") is not None]
    out = []
    for name in (n for n in TRANSIENT if n not in declared):
        defined = [float(v) for r in ran if (v := r.get(name)) is not None and math.isfinite(v)]
        step = f"overshoot.{name.partition('.')[2]}"
        never_settled = name.startswith("settling_time.") and any(name in r and r.get(step) is not None for r in ran)
        if defined or never_settled:
            out.append(Undeclared(name, max(defined) if defined else None, len(ran) - len(defined)))
    return tuple(out)
