"""Outputs of a run: the terminal table, index.md and index.html (no network, no JS); the JSON document is
:meth:`~workbench.paper.checks.result.CheckReport.to_json`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from workbench.document import (
    Block,
    Bullets,
    Document,
    Entry,
    Link,
    Para,
    Ref,
    Section,
    Table,
    Term,
    anchor,
    text_table,
    to_html,
    to_markdown,
)
from workbench.io import atomic_write_bytes
from workbench.paper.checks.record import KINDS, VERDICTS, Check
from workbench.paper.checks.registry import NOTES_MAP
from workbench.paper.checks.result import PAPER, CheckReport

SUMMARY_WIDTH = 110  # characters of evidence per table row
TITLE = "Mechanical derivation checks"
READINGS_NAME = "docs/paper-readings.md"
VERDICT_NOTE = {
    "holds": "the claim follows for every sampled state and admissible gain",
    "fails": "a counterexample is given (a finding about the paper, not an error of the run)",
    "conditional": "holds only under the extra condition named",
    "inconclusive": "the evidence decides neither way",
}


READINGS = Path(__file__).resolve().parents[3] / "docs" / "paper-readings.md"  # the readings the checks test


def readings_link(directory: Path) -> str | None:
    """The relative link from a report written into ``directory`` to docs/paper-readings.md, or None
    when the readings are not there (an installed package: they are in the source repository).

    >>> readings_link(Path("reports/paper/checks"))  # from a checkout's root
    '../../../docs/paper-readings.md'
    """
    if not READINGS.is_file():
        return None
    return Path(os.path.relpath(READINGS, Path(directory).resolve())).as_posix()


def _cut(text: str, width: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= width else text[: width - 1] + "…"


def table(result: CheckReport) -> str:
    """The terminal's table of a run: one line per check (evidence cut to :data:`SUMMARY_WIDTH`) and the counts."""
    rows = [(c.id, ",".join(c.equations), c.kind, c.verdict, _cut(c.summary, SUMMARY_WIDTH)) for c in result.checks]
    rows += [(i, "", "self", "ERROR", _cut(m, SUMMARY_WIDTH)) for i, m in result.errors]
    s = result.summary()
    counts = ", ".join(
        f"{k}: " + ", ".join(f"{n} {v}" for v, n in s["by_kind_and_verdict"][k].items() if n) for k in KINDS if s["by_kind"][k]
    )
    return "\n".join(
        [text_table(("id", "equations", "kind", "verdict", "evidence"), rows, left=range(5)), "", f"{s['total']} checks ({counts})"]
    )


def compact(v: Any) -> str:
    """Structured evidence as text: one JSON line per list item or dict entry."""
    if isinstance(v, list):
        return "\n".join(json.dumps(x, ensure_ascii=False) for x in v)
    if isinstance(v, dict):
        return "\n".join(f"{k}: {json.dumps(x, ensure_ascii=False)}" for k, x in v.items())
    return str(v)


def _findings(result: CheckReport) -> list[Check]:
    return [c for c in result.checks if c.kind == "paper" and c.verdict in ("fails", "conditional")]


def _details(c: Check) -> Entry:
    terms = [
        Term("equations", ", ".join(c.equations)),
        Term("claim", c.claim),
        Term("method", c.method),
        Term("kind", c.kind),
        Term("verdict", c.verdict, css=c.verdict),
    ]
    if c.condition:
        terms.append(Term("condition", c.condition))
    for k, v in c.to_json()["evidence"].items():
        structured = isinstance(v, (dict, list)) and bool(v)
        terms.append(Term(k, compact(v) if structured else str(v), pre=structured))
    return Entry(c.id, tuple(terms))


def page(result: CheckReport, readings: str | None) -> Document:
    """The report of a run as a :class:`~workbench.document.Document` (rendered by :func:`to_markdown`,
    :func:`to_html`); ``readings``: the link to docs/paper-readings.md (:func:`readings_link`), None if absent.

    >>> from workbench.paper.checks import run_checks
    >>> [s.title for s in page(run_checks(only=["notes.p2"]), None).sections]
    ['Summary', 'All checks', 'Findings about the paper (fails, conditional)', 'Readings of the paper', 'Details']
    """
    s = result.summary()
    by_id = {c.id: c for c in result.checks}
    counts = Table(
        ("kind", *VERDICTS),
        tuple((k, *(str(s["by_kind_and_verdict"][k][v]) for v in VERDICTS)) for k in KINDS),
        caption="Checks by kind and verdict",
    )
    checks = Table(
        ("id", "equations", "kind", "verdict", "evidence"),
        tuple((Ref(c.id, f"#{anchor(c.id)}"), ", ".join(c.equations), c.kind, c.verdict, c.summary) for c in result.checks),
        row_classes=tuple(c.verdict for c in result.checks),
        text=True,
    )
    findings = Bullets(
        tuple(
            f"{c.id} ({', '.join(c.equations)}), {c.verdict}: {c.claim}" + (f" — condition: {c.condition}" if c.condition else "")
            for c in _findings(result)
        )
    )
    source: Block = (
        Para(f"{READINGS_NAME} is in the source repository (not installed with the package).")
        if readings is None
        else Link("The readings are ", READINGS_NAME, readings, "; each with the checks that test it.")
    )
    notes = Table(
        ("reading", "checks"),
        tuple((item, ", ".join(f"{i}: {by_id[i].verdict}" for i in ids if i in by_id)) for item, ids in NOTES_MAP),
        text=True,
    )
    sections = [
        Section(
            "Summary",
            (
                Para(f"Paper: {PAPER}. workbench check: {s['total']} checks."),
                counts,
                Bullets(tuple(f"{v}: {VERDICT_NOTE[v]}" for v in VERDICTS)),
            ),
        ),
        Section("All checks", (checks,)),
        Section("Findings about the paper (fails, conditional)", (findings,)),
        Section("Readings of the paper", (source, notes)),
    ]
    if result.errors:
        sections.append(Section("Errors (checks that crashed: bugs)", (Bullets(tuple(f"{i}: {m}" for i, m in result.errors)),)))
    sections.append(Section("Details", tuple(_details(c) for c in result.checks)))
    return Document(TITLE, tuple(sections))


def markdown(result: CheckReport, readings: str | None) -> str:
    """``index.md`` of a run (:func:`page` in Markdown)."""
    return to_markdown(page(result, readings))


def html_page(result: CheckReport, readings: str | None) -> str:
    """``index.html`` of a run (:func:`page` in HTML: self-contained, no script)."""
    return to_html(page(result, readings)) + "\n"


def write_report(directory: Path, result: CheckReport) -> tuple[Path, Path]:
    """Write ``index.md`` and ``index.html`` of ``result`` into ``directory``; the readings linked from there.

    >>> import tempfile
    >>> from workbench.paper.checks import run_checks
    >>> folder = Path(tempfile.mkdtemp()) / "checks"
    >>> [p.name for p in write_report(folder, run_checks(only=["notes.p2"]))]
    ['index.md', 'index.html']
    """
    md, html_file = directory / "index.md", directory / "index.html"
    readings = readings_link(directory)
    atomic_write_bytes(md, markdown(result, readings).encode())
    atomic_write_bytes(html_file, html_page(result, readings).encode())
    return md, html_file
