"""A check is data: one frozen record per mechanically checked claim.

``kind = "paper"`` records are findings about the paper (a ``"fails"`` verdict
is a finding, not an error); ``kind = "self"`` records check our own
implementation against an independent derivation.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

VERDICTS: tuple[str, ...] = ("holds", "fails", "conditional", "inconclusive")
KINDS: tuple[str, ...] = ("paper", "self")
METHODS: tuple[str, ...] = ("symbolic", "ad-vs-closed-form", "sampling", "simulation")
RECORD_KEYS: tuple[str, ...] = ("id", "equations", "claim", "method", "verdict", "condition", "kind", "evidence")

# Standard evidence keys (a check uses those that apply, plus its own).
SUMMARY = "summary"  # one line for the terminal table (required)
RESIDUAL = "residual"  # the residual expression, as text
MAX_RESIDUAL = "max_residual"  # largest residual over the samples
TOLERANCE = "tolerance"
DOMAIN = "domain"
SAMPLES = "samples"
SEED = "seed"
COUNTEREXAMPLE = "counterexample"  # {name: repr(float)} -- exact, verifiable by hand
CONDITION_FOUND = "condition_found"


@dataclass(frozen=True)
class Check:
    """One checked claim and its verdict."""

    id: str
    equations: tuple[str, ...]
    claim: str
    method: str
    verdict: str
    kind: str
    evidence: Mapping[str, Any] = field(default_factory=dict)
    condition: str | None = None

    def __post_init__(self) -> None:
        if self.verdict not in VERDICTS:
            raise ValueError(f"{self.id}: verdict {self.verdict!r} not in {VERDICTS}")
        if self.kind not in KINDS:
            raise ValueError(f"{self.id}: kind {self.kind!r} not in {KINDS}")
        if self.method not in METHODS:
            raise ValueError(f"{self.id}: method {self.method!r} not in {METHODS}")
        if not all(isinstance(e, str) for e in self.equations):
            raise ValueError(f"{self.id}: equation numbers must be strings")
        if (self.verdict == "conditional") != (self.condition is not None):
            raise ValueError(f"{self.id}: a condition is given exactly when the verdict is 'conditional'")
        if SUMMARY not in self.evidence:
            raise ValueError(f"{self.id}: evidence needs a one-line {SUMMARY!r}")
        object.__setattr__(self, "equations", tuple(self.equations))
        object.__setattr__(self, "evidence", MappingProxyType(dict(self.evidence)))  # read-only, like the record

    @property
    def summary(self) -> str:
        return str(self.evidence[SUMMARY])

    def to_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "equations": list(self.equations),
            "claim": self.claim,
            "method": self.method,
            "verdict": self.verdict,
            "condition": self.condition,
            "kind": self.kind,
            "evidence": jsonable(self.evidence),
        }


# One row of a check's JSON evidence (``results.json``): exact numbers as strings, lists, None, nested rows.
Evidence = dict[str, Any]


# Scaled residuals below this are the round-off of double arithmetic (every tolerance of the checks is >= 1e-12
# or exactly 0): their digits differ from one CPU's libm to another's, so the summaries print the bound only.
ROUND_OFF = 1e-12


def residual_text(x: float) -> str:
    """A scaled residual for a summary line: ``"< 1e-12"`` at round-off level, else three digits.

    >>> residual_text(1.5e-15), residual_text(-3e-14), residual_text(2.5e-3)
    ('< 1e-12', '< 1e-12', '2.50e-03')
    """
    return f"< {ROUND_OFF:g}" if abs(x) < ROUND_OFF else f"{x:.2e}"


def exact(x: float) -> str:
    """A float printed exactly (``repr``), so a counterexample can be re-entered by hand."""
    return repr(float(x))


def point(values: Mapping[str, float]) -> dict[str, str]:
    """A sample point, every coordinate printed exactly."""
    return {k: exact(v) for k, v in values.items()}


def decide(literal_ok: bool, conditional_ok: bool | None = None, condition: str | None = None) -> tuple[str, str | None]:
    """Verdict from the claim as printed and, if given, the claim under an extra condition.

    ``holds`` if the printed claim holds; ``conditional`` (with ``condition``) if
    only the conditioned one does; ``fails`` otherwise.
    """
    if literal_ok:
        return "holds", None
    if conditional_ok:
        if condition is None:
            raise ValueError("a conditional verdict needs its condition")
        return "conditional", condition
    return "fails", None


def jsonable(obj: Any) -> Any:
    """Evidence as plain JSON: numpy scalars to float/int, tuples to lists, non-finite floats to text."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "tolist") and getattr(obj, "ndim", 0) > 0:  # numpy arrays
        return jsonable(obj.tolist())
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, int):
        return int(obj)
    if hasattr(obj, "item") and not isinstance(obj, Sequence):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else repr(obj)
    return str(obj)
