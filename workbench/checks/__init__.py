"""Mechanical derivation checks of the paper's claims, and self-checks of our implementation.

A check is a frozen record (:class:`~workbench.checks.record.Check`); the
registry (:data:`~workbench.checks.registry.REGISTRY`) lists every check
function, each taking the shared :class:`~workbench.checks.resources.Resources`
and, for tests, deliberately wrong inputs as keyword arguments.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from workbench.checks.record import KINDS, METHODS, VERDICTS, Check

if TYPE_CHECKING:
    from workbench.checks.registry import RunResult


@dataclass(frozen=True)
class ReportedRun:
    """A run of every check with its written report (for ``workbench reproduce``)."""

    result: RunResult
    paths: tuple[Path, ...]  # index.md, index.html, checks.json

    @property
    def page(self) -> Path:
        """The HTML report (``index.html``), the page a reproduction links to."""
        return next(p for p in self.paths if p.suffix == ".html")

    def summary(self) -> str:
        s = self.result.summary()
        parts = [f"{k}: " + ", ".join(f"{n} {v}" for v, n in s["by_kind_and_verdict"][k].items() if n)
                 for k in KINDS if s["by_kind"][k]]
        ok = "all self-checks hold" if s["self_checks_pass_strict"] else \
            ("self-checks pass with warnings" if s["self_checks_pass"] else "SELF-CHECKS FAIL")
        return f"{s['total']} checks ({'; '.join(parts)}); {ok}"


def run_report(directory: Path, study: Path | None = None) -> ReportedRun:
    """Run every check and write ``index.md``, ``index.html`` and ``checks.json`` into ``directory``."""
    from workbench.checks.registry import run
    from workbench.checks.report import write_json, write_report
    from workbench.checks.resources import Resources, default_study
    from workbench.provenance import provenance

    result = run(Resources(study_path=study or default_study()))
    md, page = write_report(Path(directory), result)
    js = Path(directory) / "checks.json"
    write_json(js, result, provenance(""))
    return ReportedRun(result, (md, page, js))


__all__ = ["KINDS", "METHODS", "VERDICTS", "Check", "ReportedRun", "run_report"]
