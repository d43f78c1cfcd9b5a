"""Outputs of a run: the terminal table, the JSON document, index.md and index.html (no network, no JS)."""

from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Any

from workbench.checks.record import KINDS, VERDICTS, Check
from workbench.checks.registry import NOTES_MAP, RunResult
from workbench.document import html_page as html_shell
from workbench.document import md_table
from workbench.io import atomic_write_bytes, atomic_write_json

SUMMARY_WIDTH = 110  # characters of evidence per table row
SCHEMA = "workbench.check/1"
PAPER = "Niu, Ban, Zhang, Gong, Yu, Algorithms 2021, 14, 315"
VERDICT_NOTE = {
    "holds": "the claim follows for every sampled state and admissible gain",
    "fails": "a counterexample is given (a finding about the paper, not an error of the run)",
    "conditional": "holds only under the extra condition named",
    "inconclusive": "the evidence decides neither way",
}


READINGS = Path(__file__).resolve().parents[2] / "docs" / "paper-readings.md"  # the readings the checks test
READINGS_LINK = "../../docs/paper-readings.md"  # from reports/checks/, where the published report lives


def _cut(text: str, width: int) -> str:
    text = " ".join(text.split())
    return text if len(text) <= width else text[: width - 1] + "…"


def table(result: RunResult) -> str:
    head = ("id", "equations", "kind", "verdict", "evidence")
    rows = [(c.id, ",".join(c.equations), c.kind, c.verdict, _cut(c.summary, SUMMARY_WIDTH)) for c in result.checks]
    rows += [(i, "", "self", "ERROR", _cut(m, SUMMARY_WIDTH)) for i, m in result.errors]
    widths = [max(len(r[k]) for r in (head, *rows)) for k in range(4)]
    lines = ["  ".join(f"{v:<{w}}" for v, w in zip(r[:4], widths)) + "  " + r[4] for r in (head, *rows)]
    s = result.summary()
    counts = ", ".join(f"{k}: " + ", ".join(f"{n} {v}" for v, n in s["by_kind_and_verdict"][k].items() if n)
                       for k in KINDS if s["by_kind"][k])
    lines += ["", f"{s['total']} checks ({counts})"]
    return "\n".join(lines)


def document(result: RunResult, provenance: dict[str, Any]) -> dict[str, Any]:
    return {"schema": SCHEMA, "paper": PAPER, "checks": [c.to_json() for c in result.checks],
            "summary": result.summary(), "provenance": provenance}


def write_json(path: Path, result: RunResult, provenance: dict[str, Any]) -> None:
    atomic_write_json(path, document(result, provenance))


def compact(v: Any) -> str:
    """Structured evidence as text: one JSON line per list item or dict entry."""
    if isinstance(v, list):
        return "\n".join(json.dumps(x, ensure_ascii=False) for x in v)
    if isinstance(v, dict):
        return "\n".join(f"{k}: {json.dumps(x, ensure_ascii=False)}" for k, x in v.items())
    return str(v)


def _evidence_lines(c: Check) -> list[str]:
    out = []
    for k, v in c.to_json()["evidence"].items():
        if isinstance(v, (dict, list)) and v:
            out.append(f"- **{k}**:\n\n  ```\n  " + compact(v).replace("\n", "\n  ") + "\n  ```")
        else:
            out.append(f"- **{k}**: {v}")
    return out


def _findings(result: RunResult) -> list[Check]:
    return [c for c in result.checks if c.kind == "paper" and c.verdict in ("fails", "conditional")]


def markdown(result: RunResult, readings: str = READINGS_LINK) -> str:
    s = result.summary()
    by_id = {c.id: c for c in result.checks}
    lines = ["# Mechanical derivation checks", "", f"Paper: {PAPER}.  `workbench check` — {s['total']} checks.", ""]
    lines += md_table(["kind", *VERDICTS], [[k, *(str(s["by_kind_and_verdict"][k][v]) for v in VERDICTS)] for k in KINDS])
    lines += ["", "Verdicts: " + "; ".join(f"**{v}**: {VERDICT_NOTE[v]}" for v in VERDICTS) + ".", "",
              "## All checks", ""]
    lines += md_table(["id", "equations", "kind", "verdict", "evidence"],
                      [[f"[{c.id}](#{_anchor(c.id)})", ", ".join(c.equations), c.kind, c.verdict, _md_cell(c.summary)]
                       for c in result.checks])
    lines += ["", "## Findings about the paper (fails, conditional)", ""]
    for c in _findings(result):
        extra = f" — condition: {c.condition}" if c.condition else ""
        lines.append(f"- **{c.id}** ({', '.join(c.equations)}), {c.verdict}: {c.claim}{extra}")
    lines += ["", f"## Readings of the paper ([docs/paper-readings.md]({readings}))", ""]
    lines += md_table(["reading", "checks"], [[_md_cell(item), ", ".join(f"{i}: {by_id[i].verdict}" for i in ids if i in by_id)]
                                              for item, ids in NOTES_MAP])
    if result.errors:
        lines += ["", "## Errors (checks that crashed: bugs)", ""] + [f"- {i}: {m}" for i, m in result.errors]
    lines += ["", "## Details", ""]
    for c in result.checks:
        lines += [f"### {c.id}", "", f"- **equations**: {', '.join(c.equations)}", f"- **claim**: {c.claim}",
                  f"- **method**: {c.method}", f"- **kind**: {c.kind}", f"- **verdict**: {c.verdict}"]
        if c.condition:
            lines.append(f"- **condition**: {c.condition}")
        lines += _evidence_lines(c) + [""]
    return "\n".join(lines) + "\n"


def _anchor(cid: str) -> str:
    return cid.lower().replace(".", "")  # the anchor GitHub gives "### id"


def _md_cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


# the verdict colours and top-aligned evidence cells, on top of the one stylesheet (workbench.document.CSS)
VERDICT_CSS = ("td,th{vertical-align:top;text-align:left}"
               ".holds{background:#e6f4e6}.fails{background:#f9dede}.conditional{background:#fdf3d6}"
               ".inconclusive{background:#e8e8f4}")


def html_page(result: RunResult, readings: str = READINGS_LINK) -> str:
    e = html.escape
    s = result.summary()
    by_id = {c.id: c for c in result.checks}
    out = ["<h1>Mechanical derivation checks</h1>", f"<p>Paper: {e(PAPER)}. {s['total']} checks.</p>",
           "<table><tr><th>kind</th>" + "".join(f"<th>{v}</th>" for v in VERDICTS) + "</tr>"]
    out += ["<tr><td>" + k + "</td>" + "".join(f"<td>{s['by_kind_and_verdict'][k][v]}</td>" for v in VERDICTS)
            + "</tr>" for k in KINDS]
    out += ["</table>", "<ul>" + "".join(f"<li><b>{v}</b>: {e(VERDICT_NOTE[v])}</li>" for v in VERDICTS) + "</ul>",
            "<h2>All checks</h2>",
            "<table><tr><th>id</th><th>equations</th><th>kind</th><th>verdict</th><th>evidence</th></tr>"]
    out += [f"<tr class='{c.verdict}'><td><a href='#{e(c.id)}'>{e(c.id)}</a></td><td>{e(', '.join(c.equations))}</td>"
            f"<td>{c.kind}</td><td>{c.verdict}</td><td>{e(c.summary)}</td></tr>" for c in result.checks]
    out += ["</table>", "<h2>Findings about the paper (fails, conditional)</h2><ul>"]
    out += [f"<li><b>{e(c.id)}</b> ({e(', '.join(c.equations))}), {c.verdict}: {e(c.claim)}"
            + (f" — <i>condition</i>: {e(c.condition)}" if c.condition else "") + "</li>" for c in _findings(result)]
    out += ["</ul>", f"<h2>Readings of the paper (<a href=\"{e(readings)}\">docs/paper-readings.md</a>)</h2>"
            "<table><tr><th>reading</th><th>checks</th></tr>"]
    out += [f"<tr><td>{e(item)}</td><td>" + ", ".join(f"{e(i)}: {by_id[i].verdict}" for i in ids if i in by_id)
            + "</td></tr>" for item, ids in NOTES_MAP]
    out.append("</table>")
    if result.errors:
        out += ["<h2>Errors (checks that crashed: bugs)</h2><ul>"]
        out += [f"<li>{e(i)}: {e(m)}</li>" for i, m in result.errors] + ["</ul>"]
    out.append("<h2>Details</h2>")
    for c in result.checks:
        out += [f"<h3 id='{e(c.id)}'>{e(c.id)}</h3><dl>", f"<dt>equations</dt><dd>{e(', '.join(c.equations))}</dd>",
                f"<dt>claim</dt><dd>{e(c.claim)}</dd>", f"<dt>method</dt><dd>{c.method}</dd>",
                f"<dt>kind</dt><dd>{c.kind}</dd>", f"<dt>verdict</dt><dd class='{c.verdict}'>{c.verdict}</dd>"]
        if c.condition:
            out.append(f"<dt>condition</dt><dd>{e(c.condition)}</dd>")
        for k, v in c.to_json()["evidence"].items():
            shown = f"<pre>{e(compact(v))}</pre>" if isinstance(v, (dict, list)) and v else e(str(v))
            out.append(f"<dt>{e(k)}</dt><dd>{shown}</dd>")
        out.append("</dl>")
    return html_shell("Mechanical derivation checks", out, VERDICT_CSS) + "\n"


def write_report(directory: Path, result: RunResult) -> tuple[Path, Path]:
    md, page = directory / "index.md", directory / "index.html"
    readings = Path(os.path.relpath(READINGS, directory.resolve())).as_posix()
    atomic_write_bytes(md, markdown(result, readings).encode())
    atomic_write_bytes(page, html_page(result, readings).encode())
    return md, page
