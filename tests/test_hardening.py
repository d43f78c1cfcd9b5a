"""Hardening: output paths from study contents, bad flags, memory bounds, non-finite constants."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from studies import TINY_TUNE
from workbench.cli.main import main
from workbench.io import folder_lock, safe_folder
from workbench.paper.checks.report import readings_link


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


def _tagged(slug: str, name: str) -> str:
    """The folder of a name that had to be reduced: the reduction, '-', 8 hex digits of sha256(name)."""
    return f"{slug}-{hashlib.sha256(name.encode()).hexdigest()[:8]}"


@pytest.mark.parametrize(
    ("name", "folder"),
    [("../paper", _tagged("paper", "../paper")), ("x/../../y", _tagged("x-..-..-y", "x/../../y")), ("{tmp}/abs", None), ("..", None)],
)
def test_a_study_name_never_writes_outside_the_output_folder(name, folder, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    study = tmp_path / "s.toml"
    name = name.format(tmp=tmp_path)  # an absolute path inside tmp_path: a write there would be seen
    if name.startswith("/"):
        folder = _tagged(name.replace("/", "-").lstrip("-"), name)
    study.write_text(TINY_TUNE.format(name=name))
    before = _files(tmp_path)
    monkeypatch.chdir(work)
    code = main(["tune", str(study), "--trials", "1"])
    new = _files(tmp_path) - before
    outside = [p for p in new if not p.is_relative_to(work / "reports" / "tune")]
    assert outside == []
    if folder is None:
        assert code == 2 and new == set()
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "name" in err[0], err
    else:
        assert code == 0, capsys.readouterr().err
        assert (work / "reports" / "tune" / folder / "result.json").is_file()


@pytest.mark.parametrize(
    "names",
    [
        ("../x", "~/x", "x/", "x "),
        ("a b", "a-b", "a/b", "a\tb", ".a-b"),
        ("café", "cafè", "caf"),
        ("paper-4.1", "_paper-4.1", "paper-4.1-"),
    ],
)
def test_names_that_reduce_alike_get_distinct_folders_and_a_clean_name_is_kept(names):
    folders = [safe_folder(Path("reports/tune"), n, "name") for n in names]
    assert len(set(folders)) == len(names), folders
    for n, f in zip(names, folders, strict=True):
        assert f.parent == Path("reports/tune")
        assert f.name == n if re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*(?<!-)", n) else f.name.endswith(_tagged("", n)), (n, f)


def test_two_study_names_that_reduce_alike_tune_into_two_folders(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for name in ("../x", "~/x"):
        study = tmp_path / f"s{len(name)}.toml"
        study.write_text(TINY_TUNE.format(name=name))
        assert main(["tune", str(study), "--trials", "1"]) == 0, capsys.readouterr().err
    folders = sorted(p.parent.name for p in (tmp_path / "reports" / "tune").glob("*/optuna.db"))
    assert folders == sorted([_tagged("x", "../x"), _tagged("x", "~/x")])
    assert not (tmp_path / "reports" / "tune" / "x").exists()


def _run(code: str, cwd: Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, *flags, "-c", code],
        capture_output=True,
        text=True,
        cwd=cwd,
        check=False,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )


@pytest.mark.slow
@pytest.mark.parametrize("installed", [True, False])
def test_cmaes_sampler_runs_or_is_refused_before_any_trial(installed, tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(
        TINY_TUNE.format(name="cma").replace("trials = 1", 'trials = 3\nsampler = "cmaes"') + "lambda1 = { low = 0.5, high = 5.0 }\n"
    )
    block = "" if installed else "sys.modules['cmaes'] = None; "
    res = _run(
        f"import sys; {block}from workbench.cli.main import main; sys.exit(main(['tune', {str(study)!r}, '--out', 'out']))", tmp_path
    )
    if installed:
        assert res.returncode == 0, res.stderr
        assert json.loads((tmp_path / "out" / "result.json").read_text())["trials"]["complete"] == 3
    else:
        lines = res.stderr.strip().splitlines()
        assert res.returncode == 2 and len(lines) == 1, res.stderr
        assert "sampler" in lines[0] and "cmaes" in lines[0]
        assert not (tmp_path / "out" / "optuna.db").exists()  # refused before the storage was opened


PAPER = str(ROOT / "studies" / "paper.toml")
FLAGS = {
    "reproduce": ("--duration", "--runs", "--seed"),
    "montecarlo": ("--runs", "--seed"),
    "tune": ("--duration", "--seed"),
    "sensitivity": ("--duration",),
}
BAD = {"--duration": ("0.0005", "0", "-1", "nan", "inf", "abc"), "--runs": ("0", "-3", "100001", "x"), "--seed": ("-1", str(2**32), "1.5")}
CASES = [(cmd, flag, value) for cmd, flags in FLAGS.items() for flag in flags for value in BAD[flag]]


@pytest.mark.parametrize(("command", "flag", "value"), CASES)
def test_bad_horizon_runs_and_seed_flags_exit_2_with_one_line(command, flag, value, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    study = ["--study", PAPER] if command == "reproduce" else [PAPER]
    out = ["--out" if command in ("reproduce", "tune") else "--json", "out"]
    args = [command, *study, flag, value, *out]
    code = main(args)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2, err
    assert len(err) == 1 and flag in err[0], err
    assert list(tmp_path.iterdir()) == []  # refused before any work


def test_a_montecarlo_that_cannot_fit_is_refused_before_any_run(tmp_path, monkeypatch, capsys):
    from workbench.simulation.batch import Batch

    def no_run(*args, **kwargs):
        raise AssertionError("a run was started")

    monkeypatch.setattr(Batch, "evaluate", no_run)
    monkeypatch.setenv("WORKBENCH_MEMORY_MB", "200")  # 72 MiB beyond the process itself; 50 runs of 30 s need ~200
    code = main(["montecarlo", PAPER, "--json", str(tmp_path / "mc.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "need about" in err[0] and "MiB" in err[0] and "available" in err[0]
    assert not (tmp_path / "mc.json").exists()


def test_montecarlo_keeps_signals_of_the_figure_runs_only_and_reduces_every_run():
    import numpy as np
    from conftest import shortened

    from workbench.analysis.montecarlo import FIGURE_RUNS, run_montecarlo
    from workbench.study.build import build_experiment
    from workbench.study.schema import load_study

    exp = build_experiment(shortened(load_study(PAPER), 0.05), montecarlo=True)
    runs = FIGURE_RUNS + 7
    res = run_montecarlo(exp, runs, seed=5, threads=2)
    assert res.signals.shape[0] == FIGURE_RUNS and len(res.per_run) == runs
    last = res.per_run[-1]  # a run whose signals were not kept: its metrics equal those of the run alone
    alone = run_montecarlo(exp, 1, seed=0, only_seeds=np.array([last["run_seed"]]))
    assert alone.per_run[0]["metrics"] == last["metrics"]
    # the envelope covers every run: at least as wide as the kept runs, and wider somewhere
    assert np.all(res.envelope_low <= res.signals.min(axis=0)) and np.all(res.envelope_high >= res.signals.max(axis=0))
    assert np.any(res.envelope_high > res.signals.max(axis=0))


@pytest.mark.slow
def test_docstrings_are_not_data_the_code_runs_under_python_OO(tmp_path):
    out = tmp_path / "c.json"
    res = subprocess.run(
        [sys.executable, "-OO", "-m", "workbench", "check", "--only", "settling.eso_bound", "--json", str(out), "--no-report"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=False,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert res.returncode == 0, res.stderr
    (record,) = json.loads(out.read_text())["checks"]
    assert "θ1" in record["evidence"]["assumptions"]
    probe = _run(
        "from workbench.paper.report import baseline_doc, build_document; "
        "assert 'omega' in baseline_doc('ftdsc') and build_document.__doc__ is None",
        tmp_path,
        "-OO",
    )
    assert probe.returncode == 0, probe.stderr


def test_check_report_is_written_as_one_set(tmp_path, monkeypatch, capsys):
    report = tmp_path / "rep"
    report.mkdir()
    (report / "notes.txt").write_text("mine")
    command = ["check", "--only", "notes.p2", "--report", str(report)]
    assert main(command) == 0
    assert capsys.readouterr().out.splitlines()[-2:] == [f"report: {report / 'index.md'}", f"report: {report / 'index.html'}"]
    first = {p.name: p.read_bytes() for p in report.iterdir()}
    assert sorted(first) == ["index.html", "index.md", "notes.txt"] and os.listdir(tmp_path) == ["rep"]
    link = readings_link(report)
    assert link is None or f"]({link}" in first["index.md"].decode()  # the links are those of the folder, not of its stage

    def half_written(directory: Path, result: object) -> None:
        (directory / "index.md").write_text("half")
        raise OSError(errno.ENOSPC, "No space left on device", str(directory / "index.html"))

    monkeypatch.setattr("workbench.cli.check.write_report", half_written)
    assert main(command) == 2
    assert {p.name: p.read_bytes() for p in report.iterdir()} == first and os.listdir(tmp_path) == ["rep"]  # the old set, whole
    capsys.readouterr()
    with folder_lock(tmp_path / ".rep.lock", "another"):
        assert main(command) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"--report {report}: another process (pid {os.getpid()})" in err[0], err


@pytest.mark.parametrize("where", [".", "..", "mount"])
def test_a_report_set_never_replaces_the_working_folder_or_a_mount_point(where, tmp_path, monkeypatch, capsys):
    inner = tmp_path / "work"
    inner.mkdir()
    monkeypatch.chdir(inner)
    if where == "mount":
        monkeypatch.setattr(os.path, "ismount", lambda p: Path(p) == inner / "mnt")
        where = "mnt"
        (inner / "mnt").mkdir()
    before = sorted(tmp_path.rglob("*"))
    assert main(["check", "--only", "notes.p2", "--report", where]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"workbench: error: --report {where}: is ") and "use a folder inside it" in err[0], err
    assert sorted(tmp_path.rglob("*")) == before and inner.is_dir()
