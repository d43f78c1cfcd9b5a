"""The one document model and its renderers: tables (cells, links, row classes), entries, text tables,
and the derivation checks' page rendered through them (anchors that resolve, the readings link)."""

from __future__ import annotations

import os
import re
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from conftest import ROOT

from workbench.document import (
    Document,
    Entry,
    Ref,
    Section,
    Table,
    Term,
    anchor,
    md_table,
    text_table,
    to_html,
    to_markdown,
)
from workbench.paper.checks import report
from workbench.paper.checks.record import SUMMARY, Check
from workbench.paper.checks.result import CheckReport


class _Page(HTMLParser):
    """The ids, hrefs and classed rows of an HTML page, read by the standard library's parser."""

    def __init__(self, page: str) -> None:
        super().__init__()
        self.ids: set[str] = set()
        self.hrefs: list[str] = []
        self.row_classes: list[str] = []
        self.cells_per_row: list[int] = []
        self.feed(page)

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(str(a["id"]))
        if tag == "a" and a.get("href"):
            self.hrefs.append(str(a["href"]))
        if tag == "tr":
            self.row_classes.append(a.get("class") or "")
            self.cells_per_row.append(0)
        if tag in ("td", "th"):
            self.cells_per_row[-1] += 1


def _md_cells(line: str) -> list[str]:
    """The cells of a Markdown table row, split on the pipes that are not escaped."""
    return [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]


@pytest.mark.parametrize(
    "title, github",
    [
        ("theorem1.24_line2", "theorem124_line2"),  # dots dropped, underscores kept
        ("Readings of the paper", "readings-of-the-paper"),
        ("Findings about the paper (fails, conditional)", "findings-about-the-paper-fails-conditional"),
    ],
)
def test_anchor_is_the_one_github_gives_a_heading(title: str, github: str) -> None:
    assert anchor(title) == github


def test_a_pipe_or_a_newline_in_a_cell_stays_in_its_markdown_cell() -> None:
    head, rule, row = md_table(["a", "b", "c"], [["|e| < 1", "two\nlines", Ref("x|y", "#x")]])
    assert len(_md_cells(head)) == len(_md_cells(row)) == 3 and rule == "|---|---|---|"
    assert _md_cells(row)[1] == "two lines" and _md_cells(row)[2] == "[x\\|y](#x)"


def test_html_table_rows_carry_their_classes_and_links_resolve_to_entries() -> None:
    doc = Document(
        "T",
        (
            Section(
                "All",
                (
                    Table(
                        ("id", "verdict"),
                        ((Ref("a.one", f"#{anchor('a.one')}"), "holds"), (Ref("b.two", f"#{anchor('b.two')}"), "fails")),
                        row_classes=("holds", "fails"),
                        text=True,
                    ),
                ),
            ),
            Section(
                "Details",
                (Entry("a.one", (Term("verdict", "holds", css="holds"),)), Entry("b.two", (Term("evidence", "line 1\nline 2", pre=True),))),
            ),
        ),
    )
    page = _Page(to_html(doc))
    assert page.row_classes == ["", "holds", "fails"]  # the head row has none
    assert page.hrefs == ["#aone", "#btwo"] and {h[1:] for h in page.hrefs} <= page.ids
    assert "<table class='text'>" in to_html(doc) and "<pre>line 1\nline 2</pre>" in to_html(doc)
    md = to_markdown(doc)
    assert "| [a.one](#aone) | holds |" in md and "### b.two" in md
    assert "- **evidence**:\n\n  ```\n  line 1\n  line 2\n  ```" in md


def test_text_table_aligns_columns_without_trailing_blanks() -> None:
    out = text_table(["id", "n", "note"], [["a", "10", "long note"], ["bbb", "2", "x"]], left=(0, 2))
    lines = out.split("\n")
    assert lines == ["id    n  note", "a    10  long note", "bbb   2  x"]  # n right-aligned, note left


def _result() -> CheckReport:
    def mk(cid: str, kind: str, verdict: str) -> Check:
        return Check(
            cid,
            ("1", "2"),
            "a | claim",
            "symbolic",
            verdict,
            kind,
            {SUMMARY: "|x| small", "rows": [1, 2]},
            "cond" if verdict == "conditional" else None,
        )

    return CheckReport((mk("p.one", "paper", "fails"), mk("p.two", "paper", "conditional"), mk("self.one", "self", "holds")), ())


def test_checks_page_links_every_check_to_its_details_and_colours_rows_by_verdict(tmp_path: Path) -> None:
    md, html_file = report.write_report(tmp_path / "a" / "b", _result())
    page = _Page(html_file.read_text())
    checks = [h for h in page.hrefs if h.startswith("#")]
    assert checks == ["#pone", "#ptwo", "#selfone"] and {h[1:] for h in checks} <= page.ids
    assert [c for c in page.row_classes if c] == ["fails", "conditional", "holds"]
    rows = [line for line in md.read_text().splitlines() if line.startswith("| [")]
    assert len(rows) == 3 and all(len(_md_cells(r)) == 5 for r in rows)  # "|x| small" did not split a cell
    assert all(f"### {cid}" in md.read_text() for cid in ("p.one", "p.two", "self.one"))


@pytest.mark.parametrize("folder", ["rep", "deep/er/rep"])
def test_the_readings_link_resolves_from_wherever_the_report_is_written(tmp_path: Path, folder: str) -> None:
    directory = tmp_path / folder
    _, html_file = report.write_report(directory, _result())
    links = [h for h in _Page(html_file.read_text()).hrefs if h.endswith("paper-readings.md")]
    assert len(links) == 1
    assert Path(os.path.normpath(directory / links[0])) == ROOT / "docs" / "paper-readings.md"


def test_without_the_readings_file_the_page_names_it_without_a_dead_link(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(report, "READINGS", tmp_path / "absent.md")
    md, html_file = report.write_report(tmp_path / "rep", _result())
    assert not [h for h in _Page(html_file.read_text()).hrefs if h.endswith(".md")]
    assert "docs/paper-readings.md is in the source repository" in md.read_text()


def test_the_committed_checks_report_links_the_readings_that_exist() -> None:
    """reports/paper/checks/ is the one committed copy (workbench reproduce writes it): its links resolve."""
    folder = ROOT / "reports" / "paper" / "checks"
    links = [h for h in _Page((folder / "index.html").read_text()).hrefs if not h.startswith("#")]
    assert links and all((folder / h).resolve().is_file() for h in links)
    tracked = subprocess.run(
        ["git", "ls-files", "reports/checks"], cwd=ROOT, capture_output=True, text=True, check=False
    ).stdout  # workbench check's default folder: written, never committed
    assert not tracked.strip()


def test_a_study_name_is_escaped_in_markdown_as_in_html():
    from workbench.document import Document, to_html, to_markdown

    doc = Document("Tuning: <b>x_y</b> [z](w)", ())
    assert to_markdown(doc).splitlines()[0] == r"# Tuning: \<b\>x\_y\</b\> \[z\](w)"
    assert "<b>" not in to_html(doc)
