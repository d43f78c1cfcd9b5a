"""Crash safety of tuning: SIGKILL loses no completed trial, SIGINT stops cleanly, SQLite is one process;
library workers sharing one SQLite file share its trials."""

from __future__ import annotations

import collections
import json
import signal
import sqlite3
import subprocess
import sys
import time

import pytest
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


@pytest.mark.slow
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


@pytest.mark.slow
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


@pytest.mark.slow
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


WORKER_SCRIPT = """
import sys, time, tomllib
import numpy as np
import optuna
from workbench.study.build import build_experiment
from workbench.study.schema import parse_study
from workbench.tuning.objective import Evaluation
from workbench.tuning.optimize import global_search, make_sampler, worker_seed
from workbench.tuning.space import SearchSpace
from workbench.tuning.storage import StorageHandle, claim_worker, exclusive
import dataclasses

study = parse_study(tomllib.loads(open(sys.argv[1]).read()))
exp = build_experiment(study)
space = SearchSpace.build(study.tuning.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))


class Cost:  # the distance to a point inside the box, a little time per batch so that the workers interleave
    def evaluate(self, P, threads=None):
        time.sleep(0.2)
        return [Evaluation(float(np.sum((P[:, i] - P[:, 0]) ** 2)), 0.0) for i in range(P.shape[1])]


optuna.logging.set_verbosity(optuna.logging.WARNING)
url = sys.argv[2]
handle = StorageHandle(storage=optuna.storages.RDBStorage(url, engine_kwargs={"connect_args": {"timeout": 60}}), url=url)
ostudy = optuna.load_study(study_name="shared", storage=handle.storage)
worker = claim_worker(ostudy, handle, lambda k: {"seed": worker_seed(study.tuning.seed, k)})
ostudy.sampler = make_sampler(dataclasses.replace(study.tuning, seed=worker_seed(study.tuning.seed, worker)))
while len(ostudy.user_attrs["workers"]) < int(sys.argv[3]):  # start together
    time.sleep(0.05)
print(worker, global_search(ostudy, Cost(), space, study.tuning, 1, shared=True, lock=lambda: exclusive(handle)))
"""


@pytest.mark.slow
def test_workers_on_one_sqlite_file_share_trials_seeds_and_the_total(tmp_path):
    """The CLI refuses a second process on one SQLite file; library workers given the file as a shared storage
    (as on a server) get distinct worker numbers and seeds, store exactly ``trials`` and never repeat parameters."""
    import optuna

    workers, trials, batch = 3, 24, 4
    path, db = tmp_path / "s.toml", tmp_path / "o.db"
    path.write_text(STUDY.replace("trials = 400", f'trials = {trials}\nbatch = {batch}\nsampler = "random"'))
    url = f"sqlite:///{db}"
    optuna.create_study(storage=url, study_name="shared")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER_SCRIPT, str(path), url, str(workers)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for _ in range(workers)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0] * workers, [err for _, err in outs]
    numbers = sorted(int(out.split()[0]) for out, _ in outs)
    stored = optuna.load_study(study_name="shared", storage=url)
    ts = stored.get_trials()
    repeats = sum(n - 1 for n in collections.Counter(tuple(sorted(t.params.items())) for t in ts).values())
    seeds = [w["seed"] for w in stored.user_attrs["workers"]]
    assert numbers == list(range(workers))
    assert seeds[0] == 5 and len(set(seeds)) == workers  # worker 0 keeps the study's seed
    assert len(ts) <= trials + (workers - 1) * batch and len(ts) == trials  # reserved under the lock: the exact total
    assert repeats == 0 and all(t.state.is_finished() for t in ts)
    assert sum(int(out.split()[1]) for out, _ in outs) == trials
