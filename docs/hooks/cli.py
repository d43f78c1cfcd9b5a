"""MkDocs hook: pages generated at build time from the real command line, so that they cannot drift.

``<!-- workbench:cli -->`` becomes the reference of every command and flag, read from
``workbench.cli.main.parser()``; ``<!-- workbench:gains KIND -->`` becomes the output of
``workbench gains --kind KIND --markdown``.  The docstrings' Sphinx roles (``:class:`Study```) are
rendered as plain code in the API pages.  Registered under ``hooks:`` in mkdocs.yml.
"""

from __future__ import annotations

import argparse
import contextlib
import html
import io
import os
import re
from typing import Any

CLI_MARKER = "<!-- workbench:cli -->"
GAINS_MARKER = re.compile(r"<!-- workbench:gains ([a-z0-9_-]+) -->")
# ":class:<code>Study</code>" as mkdocstrings renders a Sphinx role; "Example::" before a doctest block
SPHINX_ROLE = re.compile(r":(?:class|meth|func|mod|attr|data|exc|obj):(?=<code>)")
LITERAL_BLOCK = re.compile(r"(\w)::</p>")
USAGE_WIDTH = "88"  # columns of the usage lines (argparse reads COLUMNS): the width of a code block


def on_page_markdown(markdown: str, page: Any, config: Any, files: Any) -> str:
    if CLI_MARKER in markdown:
        markdown = markdown.replace(CLI_MARKER, cli_reference())
    return GAINS_MARKER.sub(lambda m: gains_table(m.group(1)), markdown)


def on_page_content(html_text: str, page: Any, config: Any, files: Any) -> str:
    return LITERAL_BLOCK.sub(r"\1:</p>", SPHINX_ROLE.sub("", html_text))


def cli_reference() -> str:
    """Every command of ``workbench``: its description, usage and a table of its arguments."""
    from workbench.cli.main import parser

    previous = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = USAGE_WIDTH
    try:
        top = parser()
        parts = ["## Global flags", "", _arguments(top, skip_help=True)]
        for name, sub in _subcommands(top).items():
            usage = sub.format_usage().strip().removeprefix("usage: ")
            parts += [
                f"## `workbench {name}`",
                "",
                _cell(sub.description or ""),
                "",
                "```text",
                usage,
                "```",
                "",
                _arguments(sub, skip_help=True),
            ]
        return "\n".join(parts)
    finally:
        if previous is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = previous


def _subcommands(top: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in top._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise RuntimeError("workbench's parser has no sub-commands")


def _arguments(p: argparse.ArgumentParser, skip_help: bool) -> str:
    rows = ["| argument | default | meaning |", "|---|---|---|"]
    for a in p._actions:
        if a.help == argparse.SUPPRESS or isinstance(a, argparse._SubParsersAction):
            continue
        if skip_help and isinstance(a, argparse._HelpAction):
            continue
        rows.append(f"| {_name(a)} | {_default(a)} | {_cell(a.help or '')} |")
    return "\n".join(rows) + "\n"


def _name(a: argparse.Action) -> str:
    if not a.option_strings:
        return f"`{a.metavar or a.dest}`"
    flag = ", ".join(a.option_strings)
    if a.nargs == 0:
        return f"`{flag}`"
    if a.choices is not None:
        return f"`{flag} {{{','.join(map(str, a.choices))}}}`"
    return f"`{flag} {a.metavar or a.dest.upper()}`"


def _default(a: argparse.Action) -> str:
    if a.nargs == 0 or a.default in (None, argparse.SUPPRESS) or not a.option_strings:
        return ""
    return f"`{a.default}`"


def _cell(text: str) -> str:
    """Help text as one Markdown table cell: one line, HTML escaped, pipes escaped."""
    return html.escape(" ".join(text.split()), quote=False).replace("|", "\\|")


def gains_table(kind: str) -> str:
    """``workbench gains --kind KIND --markdown``, run in this process."""
    from workbench.cli.main import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["gains", "--kind", kind, "--markdown"])
    if code != 0:
        raise RuntimeError(f"workbench gains --kind {kind} exited {code}")
    return out.getvalue()
