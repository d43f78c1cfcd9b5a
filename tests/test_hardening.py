"""Hardening: output paths from study contents, bad flags, memory bounds, non-finite constants."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

from workbench.cli.main import main

TUNE_STUDY = """
name = {name!r}
[simulation]
duration = 0.2
dt = 0.001
[reference]
z = "1"
[controller]
kind = "ntsm-dsc"
[tuning]
trials = 1
seed = 3
refine = false
holdout = 0
[tuning.gains]
eps = {{ low = 0.1, high = 5.0, log = true }}
"""


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*") if p.is_file()}


@pytest.mark.parametrize(("name", "folder"), [("../paper", "paper"), ("x/../../y", "x-..-..-y"), ("{tmp}/abs", None), ("..", None)])
def test_a_study_name_never_writes_outside_the_output_folder(name, folder, tmp_path, monkeypatch, capsys):
    work = tmp_path / "work"
    work.mkdir()
    study = tmp_path / "s.toml"
    name = name.format(tmp=tmp_path)  # an absolute path inside tmp_path: a write there would be seen
    folder = folder or (name.replace("/", "-").lstrip("-") if name.startswith("/") else None)
    study.write_text(TUNE_STUDY.format(name=name))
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
        TUNE_STUDY.format(name="cma").replace("trials = 1", 'trials = 3\nsampler = "cmaes"') + "lambda1 = { low = 0.5, high = 5.0 }\n"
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
