"""Mechanical derivation checks of the paper's claims, and self-checks of our implementation.

A check is a frozen record (:class:`~workbench.paper.checks.record.Check`); the registry
(:data:`~workbench.paper.checks.registry.REGISTRY`) lists every check function, each taking the shared
:class:`~workbench.paper.checks.resources.Resources` and, for tests, deliberately wrong inputs as keyword
arguments.  :func:`run_checks` runs them into a :class:`CheckReport`.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from workbench.errors import InputError
from workbench.io import atomic_write_json
from workbench.paper.checks.record import KINDS
from workbench.paper.checks.registry import REGISTRY, run, select
from workbench.paper.checks.report import write_report
from workbench.paper.checks.resources import Resources, default_study
from workbench.paper.checks.result import CheckReport
from workbench.paper.digits import RESULTS_DIGITS
from workbench.provenance import portable_provenance

JSON_FILE = "checks.json"  # beside index.md and index.html in a reproduction's checks folder


def check_ids() -> tuple[str, ...]:
    """The id of every check, in the order they run.

    >>> check_ids()[:2]
    ('sliding.f2_closed_form', 'sliding.f2prime_closed_form')
    """
    return tuple(i for i, _ in REGISTRY)


def run_checks(study: Path | None = None, only: Sequence[str] | None = None, progress: Callable[[str], None] | None = None) -> CheckReport:
    """The checks whose id matches a glob of ``only`` (all when None) on ``study`` (default: the shipped
    ``paper``); an :class:`~workbench.errors.InputError` when no id matches.

    >>> run_checks(only=["notes.p2"]).checks[0].verdict
    'holds'
    """
    entries = select(only)
    if not entries:
        raise InputError(f"--only {' '.join(only or ())}: no check id matches (see workbench check --list)")
    path = study if study is not None else default_study()
    report = run(Resources(study_path=path), entries, progress)
    digest = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else ""
    return CheckReport(report.checks, report.errors, digest)


@dataclass(frozen=True)
class ReportedRun:
    """A run of every check with its written report (for ``workbench reproduce``)."""

    result: CheckReport
    paths: tuple[Path, ...]  # index.md, index.html, checks.json

    @property
    def page(self) -> Path:
        """The HTML report (``index.html``), the page a reproduction links to."""
        return next(p for p in self.paths if p.suffix == ".html")

    def summary(self) -> str:
        s = self.result.summary()
        parts = [f"{k}: " + ", ".join(f"{n} {v}" for v, n in s["by_kind_and_verdict"][k].items() if n) for k in KINDS if s["by_kind"][k]]
        ok = (
            "all self-checks hold"
            if s["self_checks_pass_strict"]
            else ("self-checks pass with warnings" if s["self_checks_pass"] else "SELF-CHECKS FAIL")
        )
        return f"{s['total']} checks ({'; '.join(parts)}); {ok}"


def run_report(directory: Path, study: Path | None = None) -> ReportedRun:
    """Run every check and write ``index.md``, ``index.html`` and ``checks.json`` into ``directory``, numbers
    to :data:`~workbench.paper.digits.RESULTS_DIGITS` and no machine facts: the same files on every machine."""
    report = run_checks(study).rounded(RESULTS_DIGITS)
    md, page = write_report(Path(directory), report)
    js = Path(directory) / JSON_FILE
    atomic_write_json(js, report.to_json(portable_provenance(report.study_sha256)))
    return ReportedRun(report, (md, page, js))


__all__ = ["CheckReport", "ReportedRun", "check_ids", "run_checks", "run_report"]
