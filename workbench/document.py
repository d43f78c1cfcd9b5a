"""A tiny document model rendered to Markdown and to self-contained HTML: the one renderer and stylesheet.

Every report page is a :class:`Document`: the reproduction (:mod:`workbench.paper.report`), the
tune report and the derivation checks (:mod:`workbench.paper.checks.report`, whose verdict-coloured rows,
links to anchors and per-check definition lists are :class:`Table` ``row_classes``, :class:`Ref` cells
and :class:`Entry` blocks).  :func:`text_table` is the terminal's table.  It imports nothing of the
workbench, so every layer may use it."""

from __future__ import annotations

import html
import re
from collections.abc import Container, Iterable, Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Para:
    text: str


@dataclass(frozen=True)
class Bullets:
    items: tuple[str, ...]


@dataclass(frozen=True)
class Ref:
    """A link inside a table cell: ``[text](href)``; ``href`` relative to the document or ``#anchor``."""

    text: str
    href: str


Cell = str | Ref


@dataclass(frozen=True)
class Table:
    """A table; ``row_classes``: the HTML class of each row (e.g. a verdict colour, Markdown has none);
    ``text``: every column left-aligned (prose cells), else the columns after the second right-aligned."""

    head: tuple[str, ...]
    rows: tuple[tuple[Cell, ...], ...]
    caption: str = ""
    row_classes: tuple[str, ...] = ()
    text: bool = False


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


@dataclass(frozen=True)
class Term:
    """One entry of an :class:`Entry`: ``name: value``; ``pre``: a multi-line value shown as is;
    ``css``: the HTML class of the value."""

    name: str
    value: str
    pre: bool = False
    css: str = ""


@dataclass(frozen=True)
class Entry:
    """A sub-heading (its anchor :func:`anchor` of the title, which a :class:`Ref` can link to) and its terms."""

    title: str
    terms: tuple[Term, ...]


Block = Para | Bullets | Table | Image | Code | Link | Entry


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


def anchor(title: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation but ``-`` and ``_`` dropped, spaces ``-``
    (the HTML renderer gives an :class:`Entry` the same id, so one ``#anchor`` works in both).

    >>> anchor("theorem1.24_line2")
    'theorem124_line2'
    """
    return re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")


def _md_cell(cell: Cell) -> str:
    if isinstance(cell, Ref):
        return f"[{_md_cell(cell.text)}]({cell.href})"
    return " ".join(cell.split()).replace("|", "\\|")  # one line, and a literal | stays in its cell


def md_table(head: Sequence[str], rows: Iterable[Sequence[Cell]]) -> list[str]:
    """The lines of a Markdown table (cells on one line, ``|`` escaped).

    Example::

        >>> md_table(["a", "b"], [["1", "|x|"]])
        ['| a | b |', '|---|---|', '| 1 | \\\\|x\\\\| |']
    """
    return ["| " + " | ".join(map(_md_cell, head)) + " |", "|" + "---|" * len(head)] + [
        "| " + " | ".join(map(_md_cell, r)) + " |" for r in rows
    ]


def text_table(head: Sequence[str], body: Sequence[Sequence[str]], left: Container[int] = (0,)) -> str:
    """A plain-text table: columns two spaces apart, as wide as their widest cell; the columns in
    ``left`` aligned left, the others right (every text table the commands print); no trailing blanks.

    Example::

        >>> print(text_table(["name", "value"], [["a", "1.5"], ["bb", "10"]]))
        name  value
        a       1.5
        bb       10
    """
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i in left else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row).rstrip() for row in [head, *body])


MARKDOWN_SPECIAL = re.compile(r"([\\`*_\[\]<>#|])")


def md_escape(text: str) -> str:
    r"""``text`` with Markdown's special characters escaped, for names a user chose (a study's name).

    >>> print(md_escape("a_b <script>"))
    a\_b \<script\>
    """
    return MARKDOWN_SPECIAL.sub(r"\\\1", text)


def to_markdown(doc: Document) -> str:
    out = [f"# {md_escape(doc.title)}", ""]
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
            elif isinstance(b, Entry):
                out += [f"### {b.title}", ""] + [line for t in b.terms for line in _md_term(t)] + [""]
    return "\n".join(out)


def _md_term(t: Term) -> list[str]:
    if t.pre:
        return [f"- **{t.name}**:", "", "  ```", *(f"  {line}" for line in t.value.split("\n")), "  ```"]
    return [f"- **{t.name}**: {t.value}"]


CSS = """body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;line-height:1.45;color:#222}
table{border-collapse:collapse;margin:.6em 0 1.2em;font-size:.92em}th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#eee}td:first-child,th:first-child,td:nth-child(2){text-align:left}img{max-width:100%;border:1px solid #ddd}
figure{margin:1em 0 2em}figcaption{font-style:italic;color:#444}pre{background:#f6f6f6;padding:.8em;overflow-x:auto}
h2{border-bottom:2px solid #ddd;padding-bottom:.2em;margin-top:2em}caption{caption-side:top;text-align:left;font-style:italic}
td{vertical-align:top}table.text td,table.text th{text-align:left}dt{font-weight:bold}dd{margin:0 0 .4em 1.5em}
.holds{background:#e6f4e6}.fails{background:#f9dede}.conditional{background:#fdf3d6}.inconclusive{background:#e8e8f4}"""


def html_page(title: str, body: Iterable[str]) -> str:
    """A self-contained HTML page: the shell, :data:`CSS` and the ``body`` lines.

    Example::

        >>> html_page("T", ["<p>x</p>"]).splitlines()[2]
        '<title>T</title>'
    """
    return "\n".join(
        [
            "<!DOCTYPE html>",
            "<html lang='en'><head><meta charset='utf-8'>",
            f"<title>{html.escape(title)}</title>",
            f"<style>{CSS}</style></head><body>",
            *body,
            "</body></html>",
        ]
    )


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
                out.append(_html_table(b))
            elif isinstance(b, Image):
                out.append(f"<figure><img src='{e(b.path)}' alt='{e(b.caption)}'><figcaption>{e(b.caption)}</figcaption></figure>")
            elif isinstance(b, Code):
                out.append(f"<pre>{e(b.text)}</pre>")
            elif isinstance(b, Link):
                out.append(f"<p>{e(b.before)}<a href='{e(b.href)}'>{e(b.text)}</a>{e(b.after)}</p>")
            elif isinstance(b, Entry):
                out.append(f"<h3 id='{e(anchor(b.title))}'>{e(b.title)}</h3><dl>" + "".join(map(_html_term, b.terms)) + "</dl>")
    return html_page(doc.title, out)


def _html_cell(cell: Cell) -> str:
    if isinstance(cell, Ref):
        return f"<a href='{html.escape(cell.href)}'>{html.escape(cell.text)}</a>"
    return html.escape(cell)


def _html_table(b: Table) -> str:
    e = html.escape
    cap = f"<caption>{e(b.caption)}</caption>" if b.caption else ""
    head = "".join(f"<th>{e(h)}</th>" for h in b.head)
    classes = b.row_classes or ("",) * len(b.rows)
    rows = "".join(
        (f"<tr class='{e(c)}'>" if c else "<tr>") + "".join(f"<td>{_html_cell(v)}</td>" for v in r) + "</tr>"
        for r, c in zip(b.rows, classes)
    )
    table = "<table class='text'>" if b.text else "<table>"
    return f"{table}{cap}<thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>"


def _html_term(t: Term) -> str:
    e = html.escape
    value = f"<pre>{e(t.value)}</pre>" if t.pre else e(t.value)
    return f"<dt>{e(t.name)}</dt>" + (f"<dd class='{e(t.css)}'>" if t.css else "<dd>") + f"{value}</dd>"
