"""The CLI through a real subprocess, as a user runs it."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import PAPER_STUDY
from test_golden import stable

from workbench.cli.main import main

SHORT = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 1.5")


def workbench(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "workbench", *args], check=False, capture_output=True, text=True, cwd=cwd, timeout=600)


def test_simulate_writes_contract_json_trajectory_and_plots(write_study, tmp_path):
    study = write_study(SHORT, "short.toml")
    out = workbench(
        "simulate",
        str(study),
        "--json",
        str(tmp_path / "r.json"),
        "--trajectory",
        str(tmp_path / "tr.csv"),
        "--plots",
        str(tmp_path / "fig"),
    )
    assert out.returncode == 0, out.stderr
    assert "RMSE" in out.stdout and "MAE" in out.stdout
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["study"] == "paper-4.1" and result["controller"] == "ntsm-dsc"
    assert set(result["metrics"]) >= {"rmse", "mae"}
    for metric in ("rmse", "mae"):
        assert set(result["metrics"][metric]) == {"z", "phi", "theta", "psi"}
    assert set(result["timing"]) == {"build_s", "simulate_s"}
    assert result["provenance"]["study_sha256"] and result["provenance"]["versions"]["casadi"]

    # independent check: MAE/RMSE recomputed with plain numpy from the exported columns
    with open(tmp_path / "tr.csv") as fh:
        rows = list(csv.reader(fh))
    head, data = rows[0], np.array(rows[1:], dtype=float)
    col = {n: data[:, i] for i, n in enumerate(head)}
    assert data.shape[0] == 1501 and np.allclose(col["t"], np.arange(1501) * 1e-3)
    for ch, scale in (("z", 1.0), ("phi", 180 / np.pi), ("theta", 180 / np.pi), ("psi", 180 / np.pi)):
        e = scale * (col[ch] - col[f"ref_{ch}"])
        assert abs(result["metrics"]["rmse"][ch] - np.sqrt(np.mean(e**2))) < 1e-9
        assert abs(result["metrics"]["mae"][ch] - np.mean(np.abs(e))) < 1e-9
    for name in ("tracking.png", "errors.png"):
        assert (tmp_path / "fig" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_npz_trajectory_has_named_columns(write_study, tmp_path):
    study = write_study(SHORT.replace("duration = 1.5", "duration = 0.2"), "s.toml")
    out = workbench("simulate", str(study), "--trajectory", str(tmp_path / "tr.npz"))
    assert out.returncode == 0, out.stderr
    data = np.load(tmp_path / "tr.npz")
    for name in ("t", "z", "Z2hat", "alpha_f[psi]", "uF", "u3", "est_theta", "obs_err_z", "dist_phi"):
        assert data[name].shape == (201,)


def test_bad_study_one_line_exit_2_no_traceback(write_study):
    study = write_study(SHORT.replace("L2 = 0.2", "L2 = 0.3"), "bad.toml")
    out = workbench("simulate", str(study))
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr
    assert str(study) in lines[0] and "controller.gains.L2" in lines[0] and "L1^2 >= 4*L2" in lines[0]


def test_debug_shows_the_traceback(write_study):
    study = write_study("[simulation]\n", "empty.toml")
    out = workbench("--debug", "simulate", str(study))
    assert out.returncode == 2 and "Traceback" in out.stderr


def test_missing_file_and_bad_trajectory_suffix(tmp_path):
    out = workbench("simulate", str(tmp_path / "missing.toml"))
    assert out.returncode == 2 and "file not found" in out.stderr and "Traceback" not in out.stderr
    out = workbench("simulate", str(PAPER_STUDY), "--trajectory", str(tmp_path / "x.txt"))
    assert out.returncode == 2 and ".csv or .npz" in out.stderr


def test_diverging_simulation_is_reported_and_results_kept(write_study, tmp_path):
    text = SHORT.replace('d5 = "0.6*cos(0.5*t)"', 'd5 = "200*t"')
    study = write_study(text, "diverge.toml")
    out = workbench("simulate", str(study), "--json", str(tmp_path / "r.json"))
    assert out.returncode == 3, out.stderr
    assert "left the domain" in out.stderr and "theta" in out.stderr and "Traceback" not in out.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["diverged"]["time"] > 0


def test_a_diverged_run_is_flagged_in_the_table_its_metrics_stop_there_and_plots_mark_it(write_study, tmp_path):
    import numpy as np

    from workbench.analysis.metrics import metrics_from_errors, tracking_errors
    from workbench.analysis.run import run_study
    from workbench.study.schema import load_study

    study = write_study(SHORT.replace('d5 = "0.6*cos(0.5*t)"', 'd5 = "200*t"'), "diverge.toml")
    out = workbench("simulate", str(study), "--plots", str(tmp_path / "fig"), "--json", str(tmp_path / "r.json"))
    assert out.returncode == 3
    t_div = json.loads((tmp_path / "r.json").read_text())["diverged"]["time"]
    assert f"diverged at t = {t_div:g} s" in out.stdout and "ntsm-dsc *" in out.stdout
    res = run_study(load_study(study))
    E = np.asarray(tracking_errors(res.experiment.model.signal_names, res.trajectory.signals))
    before = res.trajectory.t < t_div
    expected = metrics_from_errors(E[:, before])  # metrics over [0, t_div) only
    for m in ("rmse", "mae"):
        np.testing.assert_allclose([res.metrics[m][c] for c in expected[m]], list(expected[m].values()), rtol=1e-12)
    assert np.all(np.isfinite([v for m in res.metrics.values() for v in m.values()]))
    assert (tmp_path / "fig" / "errors.png").is_file()


@pytest.mark.parametrize("command", ["simulate", "compare", "montecarlo"])
@pytest.mark.parametrize(
    "value, rule",
    [
        ("-1", "must be a finite number of seconds > 0"),
        ("inf", "finite number"),
        ("abc", "is not a number of seconds"),
        ("0.0005", "whole multiple of dt"),
    ],
)
def test_a_bad_duration_exits_2_with_one_line(command, value, rule, write_study, capsys):
    study = write_study(SHORT)
    assert main([command, str(study), "--duration", value]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "--duration" in lines[0] and rule in lines[0], lines


def _json(capsys, tmp_path, *args: str) -> tuple[str, dict]:
    """The command's printed lines and its ``--json`` record without wall times and provenance."""
    assert main([*args, "--json", str(tmp_path / "r.json")]) == 0
    return capsys.readouterr().out, stable(json.loads((tmp_path / "r.json").read_text()))


def test_duration_runs_simulate_compare_and_montecarlo_on_that_horizon(write_study, tmp_path, capsys):
    """``--duration 0.3`` on a 1.5 s study is the study written with ``duration = 0.3``: same grid, same records."""
    long = write_study(SHORT, "long.toml")
    short = write_study(SHORT.replace("duration = 1.5", "duration = 0.3"), "short.toml")
    printed, by_flag = _json(capsys, tmp_path, "simulate", str(long), "--duration", "0.3", "--trajectory", str(tmp_path / "tr.npz"))
    t = np.load(tmp_path / "tr.npz")["t"]
    assert t.shape == (301,) and t[-1] == 0.3 and "T = 0.3 s" in printed
    assert by_flag == _json(capsys, tmp_path, "simulate", str(short))[1]
    for command, extra in (("compare", ()), ("montecarlo", ("--runs", "2"))):
        by_flag = _json(capsys, tmp_path, command, str(long), "--duration", "0.3", *extra)[1]
        assert by_flag == _json(capsys, tmp_path, command, str(short), *extra)[1], command
        assert by_flag != _json(capsys, tmp_path, command, str(long), *extra)[1], command
