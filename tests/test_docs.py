"""The README and docs/ against the repository: lengths, links, cited code, the command table, the examples."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from workbench.cli.main import COMMANDS

README = ROOT / "README.md"
DOCS = ROOT / "docs"
PAGES = sorted(DOCS.glob("*.md"))
README_MAX_LINES = 250  # a front door, not a manual
LINK = re.compile(r"\]\(([^)\s]+)\)")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
# a path of the repository as the pages cite it: a top-level folder, then a file with an extension
REPO_PATH = re.compile(r"^(?:workbench|studies|reports|tools|benchmarks|examples|tests|docs|\.ci)/[\w./-]*\.\w+$")
CITED_SOURCE = re.compile(r"workbench/[\w/]+\.py")
IDENTIFIER = re.compile(r"^[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)?$")
DATED = re.compile(r"\b(?:session|issue)s? \d+", re.I)


def _texts() -> dict[Path, str]:
    return {p: p.read_text(encoding="utf-8") for p in (README, *PAGES)}


def test_readme_is_a_front_door() -> None:
    lines = README.read_text(encoding="utf-8").splitlines()
    assert len(lines) <= README_MAX_LINES, f"README.md has {len(lines)} lines (at most {README_MAX_LINES})"


def test_no_dated_history() -> None:
    found = [(p.name, m.group(0)) for p, text in _texts().items() for m in DATED.finditer(text)]
    assert not found, found


def test_relative_links_resolve() -> None:
    broken = []
    for page, text in _texts().items():
        for target in LINK.findall(text):
            if "://" in target or target.startswith(("#", "mailto:")):
                continue
            path = (page.parent / target.split("#")[0]).resolve()
            if not path.exists():
                broken.append((page.name, target))
    assert not broken, broken


def test_cited_repository_paths_exist() -> None:
    cited = [
        (page.name, span)
        for page, text in _texts().items()
        for span in CODE_SPAN.findall(text)
        if REPO_PATH.match(span) and not any(part.isupper() for part in span.split("/"))
    ]  # NAME: a placeholder
    missing = [(page, span) for page, span in cited if not (ROOT / span).exists()]
    assert cited and not missing, missing


def test_cited_functions_are_defined_where_cited() -> None:
    """Every ``Code:`` paragraph of the flight-conditions page names functions and the files that define them."""
    text = (DOCS / "flight-conditions.md").read_text(encoding="utf-8")
    paragraphs = [p for p in text.split("\n\n") if "Code:" in p]
    assert len(paragraphs) >= 9  # the eight semantics and the hold steps
    wrong = []
    for para in paragraphs:
        code = para[para.index("Code:") :]
        sources = "\n".join((ROOT / f).read_text(encoding="utf-8") for f in CITED_SOURCE.findall(code))
        assert sources, para
        for name in (s for s in CODE_SPAN.findall(code) if IDENTIFIER.match(s)):
            owner, _, member = name.rpartition(".")
            if owner and not re.search(rf"^class {owner}\b", sources, re.M):
                wrong.append(name)
            if not re.search(rf"^\s*(?:def|class) {member}\b", sources, re.M):
                wrong.append(name)
    assert not wrong, wrong


def test_readme_command_table_lists_every_command() -> None:
    text = README.read_text(encoding="utf-8")
    listed = set(re.findall(r"^\| `workbench ([a-z-]+)", text, re.M))
    assert listed == set(COMMANDS), listed ^ set(COMMANDS)


def test_every_page_is_in_the_site_navigation() -> None:
    nav = set(re.findall(r":\s*([\w-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text(encoding="utf-8"), re.M))
    assert nav == {p.name for p in PAGES}, nav ^ {p.name for p in PAGES}


def _hook():
    spec = importlib.util.spec_from_file_location("docs_cli_hook", DOCS / "hooks" / "cli.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_generated_command_reference_has_every_command_and_flag() -> None:
    hook = _hook()
    page = hook.on_page_markdown((DOCS / "cli.md").read_text(encoding="utf-8"), None, None, None)
    assert hook.CLI_MARKER not in page
    for name in COMMANDS:
        assert f"## `workbench {name}`" in page
    assert "`--duration S`" in page.split("## `workbench simulate`")[1].split("## `workbench")[0]
    gains = hook.on_page_markdown("<!-- workbench:gains ntsm-dsc -->", None, None, None)
    assert "| lambda1 | 0.2 |" in gains and "| L1+L2 |" in gains


@pytest.mark.parametrize("source", [README], ids=["README"])
def test_python_examples_run(source: Path, tmp_path: Path) -> None:
    blocks = re.findall(r"^```python\n(.*?)^```$", source.read_text(encoding="utf-8"), re.S | re.M)
    assert blocks
    script = tmp_path / "example.py"
    script.write_text("\n\n".join(blocks))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    out = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, env=env, check=False)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
