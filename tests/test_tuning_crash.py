"""Crash safety of tuning: SIGKILL loses no completed trial, SIGINT stops cleanly, SQLite is one process."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time

from conftest import ROOT

STUDY = """
name = "crash"
[simulation]
duration = 1.0
dt = 0.001
[reference]
z = "1"
[controller]
kind = "ntsm-dsc"
[tuning]
trials = 400
seed = 5
refine = false
holdout = 0
[tuning.gains]
eps = { low = 0.1, high = 5.0, log = true }
lambda1 = { low = 0.5, high = 5.0, log = true }
"""


def _start(path, out, *extra):
    return subprocess.Popen(
        [sys.executable, "-m", "workbench", "tune", str(path), "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )


def _count(db, state="COMPLETE"):
    try:
        with sqlite3.connect(db) as con:
            return con.execute("select count(*) from trials where state = ?", (state,)).fetchone()[0]
    except sqlite3.OperationalError:
        return 0


def _wait_for(db, n, proc, timeout=300):
    t0 = time.time()
    while _count(db) < n:
        assert proc.poll() is None, proc.stderr.read()
        assert time.time() - t0 < timeout
        time.sleep(0.2)


def test_sigkill_loses_no_completed_trial_and_restart_continues(tmp_path):
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(STUDY)
    db = out / "optuna.db"
    proc = _start(path, out)
    _wait_for(db, 15, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    with sqlite3.connect(db) as con:
        before = dict(con.execute("select number, state from trials").fetchall())
        values = dict(con.execute("select trial_id, value from trial_values").fetchall())
    completed = {n for n, s in before.items() if s == "COMPLETE"}
    assert len(completed) >= 15
    path.write_text(STUDY.replace("trials = 400", f"trials = {len(before) + 5}"))
    res = subprocess.run(
        [sys.executable, "-m", "workbench", "tune", str(path), "--out", str(out), "--json", str(tmp_path / "r.json")],
        check=False,
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    with sqlite3.connect(db) as con:
        after = dict(con.execute("select number, state from trials").fetchall())
        values_after = dict(con.execute("select trial_id, value from trial_values").fetchall())
    assert all(after[n] == "COMPLETE" for n in completed)  # every completed trial kept
    assert all(values_after[k] == v for k, v in values.items())
    assert "RUNNING" not in after.values()  # a trial in flight at the kill is failed as stale, not left running
    assert len(after) == len(before) + 5
    record = json.loads((tmp_path / "r.json").read_text())
    assert record["trials"]["complete"] >= len(completed)


def test_sigint_stops_cleanly_and_saves(tmp_path):
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(STUDY)
    proc = _start(path, out)
    _wait_for(out / "optuna.db", 5, proc)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stdout
    assert json.loads((out / "result.json").read_text())["interrupted"] is True
    assert (out / "tuned-gains.toml").is_file()
    assert _count(out / "optuna.db", "RUNNING") == 0


def test_second_process_on_one_sqlite_file_is_refused(tmp_path):
    path, out = tmp_path / "s.toml", tmp_path / "out"
    path.write_text(STUDY)
    first = _start(path, out)
    try:
        _wait_for(out / "optuna.db", 2, first)
        second = subprocess.run(
            [sys.executable, "-m", "workbench", "tune", str(path), "--out", str(out)],
            check=False,
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
        assert second.returncode == 2
        assert "PostgreSQL" in second.stderr and "Traceback" not in second.stderr
        assert len(second.stderr.strip().splitlines()) == 1
    finally:
        first.kill()
        first.wait()
