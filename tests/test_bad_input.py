"""The bad-input corpus through the CLI entry point: one line naming file, field and rule; exit 2; no traceback."""

from __future__ import annotations

import pytest
from conftest import PAPER_STUDY
from test_study_validation import CASES

from workbench.cli.main import main

SHORT = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 0.05")

EXPRESSIONS = [
    "t.real",
    "(1).__class__",
    "__import__('os').system('true')",
    "lambda: 1",
    "[t][0]",
    "sin(x=t)",
    "foo(t)",
    "getattr(t, 'x')",
    "t if t else 1",
    "2^t",
    "",
    "9**9**9**9",
    "0/0",
    "1e300*1e300*sin(t)",
    "log(0)+t",  # non-finite constants: expression errors, not divergences
]


def _run(args, capsys):
    code = main(args)
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize("text, field, rule", CASES, ids=[c[1] or c[2] for c in CASES])
def test_study_corpus_through_the_cli(text, field, rule, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code, err = _run(["simulate", str(path)], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert str(path) in lines[0] and rule in lines[0] and (field in lines[0])


@pytest.mark.parametrize("expr", EXPRESSIONS)
def test_expressions_outside_the_grammar(expr, tmp_path, capsys):
    path = tmp_path / "e.toml"
    path.write_text(SHORT.replace('phi = "0.1*sin(0.5*t)"', f"phi = {expr!r}"))
    code, err = _run(["simulate", str(path)], capsys)
    assert code == 2 and "reference.phi" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_unreadable_and_missing_files(tmp_path, capsys):
    folder = tmp_path / "a_folder.toml"
    folder.mkdir()
    for path, rule in ((folder, "cannot read"), (tmp_path / "none.toml", "file not found")):
        code, err = _run(["simulate", str(path)], capsys)
        assert code == 2 and rule in err and str(path) in err


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["montecarlo", str(PAPER_STUDY), "--runs", "0"], "--runs"),
        (["montecarlo", str(PAPER_STUDY), "--threads", "0"], "--threads"),
        (["tune", str(PAPER_STUDY), "--workers", "0"], "--workers"),
        (["tune", str(PAPER_STUDY), "--storage", "redis://x", "--trials", "1", "--duration", "0.05"], "--storage"),
        (
            ["tune", str(PAPER_STUDY), "--storage", "postgresql://nobody:x@127.0.0.1:1/none", "--duration", "0.05", "--trials", "1"],
            "cannot connect",
        ),
        (["simulate", str(PAPER_STUDY), "--trajectory", "x.txt"], ".csv or .npz"),
        (["simulate", str(PAPER_STUDY), "--gains", "/nonexistent/g.toml"], "gains file not found"),
    ],
)
def test_bad_command_lines(args, fragment, capsys, tmp_path):
    if "--storage" in args or args[0] == "tune":
        args = [*args, "--out", str(tmp_path / "o")]
    code, err = _run(args, capsys)
    assert code == 2 and fragment in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "fragment_text, rule",
    [
        ("[controller.gains]\nlamda1 = 1.0\n", "did you mean 'lambda1'"),
        ("[controller.gains]\nL2 = 9.0\n", "L1^2 >= 4*L2"),
        ("[controler.gains]\neps = 1.0\n", "did you mean 'controller'"),
        ("", "empty gains file"),
        ("[controller]\nkind = 'x'\n", "only a [controller.gains]"),
    ],
)
def test_bad_gains_fragments(fragment_text, rule, tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text(SHORT)
    gains = tmp_path / "g.toml"
    gains.write_text(fragment_text)
    code, err = _run(["simulate", str(study), "--gains", str(gains)], capsys)
    assert code == 2 and rule in err and str(gains) in err and "Traceback" not in err
