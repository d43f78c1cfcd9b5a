"""A tiny document model rendered to Markdown and to self-contained HTML: the one renderer and stylesheet.

The report pages (:mod:`workbench.reports`, the tune report) are :class:`Document` s; the checks page
(:mod:`workbench.checks.report`) writes its own rows (verdict classes, anchors) but through the same
page shell (:func:`html_page`), stylesheet (:data:`CSS`) and Markdown table rows (:func:`md_table`).
It imports nothing of the workbench, so every layer may use it."""

from __future__ import annotations

import html
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Para:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Table:
    head: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    caption: str = ""


@dataclass(frozen=True)
class Image:
    path: str  # relative to the document
    caption: str


@dataclass(frozen=True)
class Code:
    text: str


@dataclass(frozen=True)
class Link:
    """A paragraph ``before [text](href) after``; ``href`` relative to the document."""

    before: str
    text: str
    href: str
    after: str = ""


Block = Para | Bullets | Table | Image | Code | Link


@dataclass(frozen=True)
class Section:
    title: str
    blocks: tuple[Block, ...] = field(default_factory=tuple)


@dataclass(frozen=True)
class Document:
    title: str
    sections: tuple[Section, ...]

    def images(self) -> list[str]:
        return [b.path for s in self.sections for b in s.blocks if isinstance(b, Image)]


def md_table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    """The lines of a Markdown table.

    Example::

        >>> md_table(["a", "b"], [["1", "2"]])
        ['| a | b |', '|---|---|', '| 1 | 2 |']
    """
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + ["| " + " | ".join(r) + " |" for r in rows]


def to_markdown(doc: Document) -> str:
    out = [f"# {doc.title}", ""]
    for s in doc.sections:
        out += [f"## {s.title}", ""]
        for b in s.blocks:
            if isinstance(b, Para):
                out += [b.text, ""]
            elif isinstance(b, Bullets):
                out += [f"- {item}" for item in b.items] + [""]
            elif isinstance(b, Table):
                if b.caption:
                    out += [f"*{b.caption}*", ""]
                out += [*md_table(b.head, b.rows), ""]
            elif isinstance(b, Image):
                out += [f"![{b.caption}]({b.path})", "", f"*{b.caption}*", ""]
            elif isinstance(b, Code):
                out += ["```", b.text, "```", ""]
            elif isinstance(b, Link):
                out += [f"{b.before}[{b.text}]({b.href}){b.after}", ""]
    return "\n".join(out)


CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;line-height:1.45;color:#222}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.92em}th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#eee}td:first-child,th:first-child,td:nth-child(2){text-align:left}img{max-width:100%;border:1px solid #ddd}
figure{margin:1em 0 2em}figcaption{font-style:italic;color:#444}pre{background:#f6f6f6;padding:.8em;overflow-x:auto}
h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}caption{caption-side:top;text-align:left;font-style:italic}"""


def html_page(title: str, body: Iterable[str], extra_css: str = "") -> str:
    """A self-contained HTML page: the shell, :data:`CSS` (plus ``extra_css``) and the ``body`` lines.

    Example::

        >>> html_page("T", ["<p>x</p>"]).splitlines()[2]
        '<title>T</title>'
    """
    return "\n".join(["<!DOCTYPE html>", "<html lang='en'><head><meta charset='utf-8'>",
                      f"<title>{html.escape(title)}</title>", f"<style>{CSS}{extra_css}</style></head><body>",
                      *body, "</body></html>"])


def to_html(doc: Document) -> str:
    e = html.escape
    out = [f"<h1>{e(doc.title)}</h1>"]
    for s in doc.sections:
        out.append(f"<h2>{e(s.title)}</h2>")
        for b in s.blocks:
            if isinstance(b, Para):
                out.append(f"<p>{e(b.text)}</p>")
            elif isinstance(b, Bullets):
                out.append("<ul>" + "".join(f"<li>{e(i)}</li>" for i in b.items) + "</ul>")
            elif isinstance(b, Table):
                cap = f"<caption>{e(b.caption)}</caption>" if b.caption else ""
                head = "".join(f"<th>{e(h)}</th>" for h in b.head)
                rows = "".join("<tr>" + "".join(f"<td>{e(c)}</td>" for c in r) + "</tr>" for r in b.rows)
                out.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
            elif isinstance(b, Image):
                out.append(f"<figure><img src='{e(b.path)}' alt='{e(b.caption)}'><figcaption>{e(b.caption)}</figcaption></figure>")
            elif isinstance(b, Code):
                out.append(f"<pre>{e(b.text)}</pre>")
            elif isinstance(b, Link):
                out.append(f"<p>{e(b.before)}<a href='{e(b.href)}'>{e(b.text)}</a>{e(b.after)}</p>")
    return html_page(doc.title, out)
