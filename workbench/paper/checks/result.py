"""The result of a run of the checks: :class:`CheckReport`, its counts and its JSON document."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, TypedDict

from workbench.paper.checks.record import KINDS, ROUND_OFF, VERDICTS, Check
from workbench.paper.digits import rounded

SCHEMA = "workbench.check/1"
PAPER = "Niu, Ban, Zhang, Gong, Yu, Algorithms 2021, 14, 315"


class CheckError(TypedDict):
    """A check that raised: its id and the one-line message."""

    id: str
    message: str


class RunSummary(TypedDict):
    """Counts of a run of checks (the document's ``summary``)."""

    total: int
    by_verdict: dict[str, int]
    by_kind: dict[str, int]
    by_kind_and_verdict: dict[str, dict[str, int]]
    errors: list[CheckError]
    self_checks_pass: bool
    self_checks_pass_strict: bool


@dataclass(frozen=True)
class CheckReport:
    """Every check's record, and the checks that raised (a bug of ours, counted as a failed self-check).

    >>> from workbench.paper.checks.record import SUMMARY
    >>> held = Check("self.a", ("1",), "claim", "symbolic", "holds", "self",
    ...              {SUMMARY: "s", "max_residual": 1.2e-15, "value": 3.14159})
    >>> report = CheckReport((held,))
    >>> report.summary()["by_kind"], report.self_checks_pass(strict=True), report.failures()
    ({'paper': 0, 'self': 1}, True, [])
    >>> report.rounded(3).to_json({})["checks"][0]["evidence"]
    {'summary': 's', 'max_residual': 0.0, 'value': 3.14}
    """

    checks: tuple[Check, ...]
    errors: tuple[tuple[str, str], ...] = ()  # (id, message) of the checks that raised
    study_sha256: str = ""  # of the study the simulation checks ran on ("" when not recorded)

    def summary(self) -> RunSummary:
        by_kind = {k: {v: sum(1 for c in self.checks if c.kind == k and c.verdict == v) for v in VERDICTS} for k in KINDS}
        return {
            "total": len(self.checks),
            "by_verdict": {v: sum(1 for c in self.checks if c.verdict == v) for v in VERDICTS},
            "by_kind": {k: sum(1 for c in self.checks if c.kind == k) for k in KINDS},
            "by_kind_and_verdict": by_kind,
            "errors": [{"id": i, "message": m} for i, m in self.errors],
            "self_checks_pass": self.self_checks_pass(strict=False),
            "self_checks_pass_strict": self.self_checks_pass(strict=True),
        }

    def self_checks_pass(self, strict: bool) -> bool:
        """No self-check fails and none raised; ``strict``: none is inconclusive or conditional either."""
        bad = {"fails"} | ({"inconclusive", "conditional"} if strict else set())
        return not self.errors and not any(c.verdict in bad for c in self.checks if c.kind == "self")

    def failures(self) -> list[str]:
        """Ids of the self-checks that do not hold, then of the checks that raised."""
        return [c.id for c in self.checks if c.kind == "self" and c.verdict != "holds"] + [i for i, _ in self.errors]

    def rounded(self, digits: int) -> CheckReport:
        """The report with every number of the evidence to ``digits`` significant digits and round-off
        (below :data:`~workbench.paper.checks.record.ROUND_OFF`) as 0: the same text on every machine."""
        return dataclasses.replace(
            self, checks=tuple(dataclasses.replace(c, evidence=rounded(c.to_json()["evidence"], digits, ROUND_OFF)) for c in self.checks)
        )

    def to_json(self, provenance: dict[str, Any]) -> dict[str, Any]:
        """The document of ``workbench check --json`` (schema :data:`SCHEMA`) with ``provenance``."""
        return {
            "schema": SCHEMA,
            "paper": PAPER,
            "checks": [c.to_json() for c in self.checks],
            "summary": self.summary(),
            "provenance": provenance,
        }
