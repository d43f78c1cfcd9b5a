"""Distributed tuning on a real PostgreSQL server: concurrent worker processes share one study, its total
``trials``, distinct sampler seeds and no repeated parameters.

.ci/run starts the server (.ci/postgres.sh) and sets WORKBENCH_PG_URL; without it the test is skipped.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import time
import uuid

import optuna
import pytest
from conftest import ROOT

URL = os.environ.get("WORKBENCH_PG_URL")
pytestmark = pytest.mark.skipif(not URL, reason="WORKBENCH_PG_URL not set (.ci/run starts PostgreSQL and sets it)")

STUDY = """
name = "pg"
[simulation]
duration = 2.0
dt = 0.001
[reference]
z = "1"
[controller]
kind = "ntsm-dsc"
[tuning]
trials = 150
seed = 9
refine = false
holdout = 0
[tuning.gains]
eps = { low = 0.1, high = 5.0, log = true }
lambda1 = { low = 0.5, high = 5.0, log = true }
"""


def test_two_workers_share_one_study_without_losing_or_duplicating_trials(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(STUDY)
    name = f"pg-{uuid.uuid4().hex[:8]}"
    t0 = time.time()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "workbench",
                "tune",
                str(path),
                "--storage",
                URL,
                "--study-name",
                name,
                "--out",
                str(tmp_path / f"w{k}"),
                "--json",
                str(tmp_path / f"w{k}.json"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for k in range(2)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    wall = time.time() - t0
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err
    per_worker = [json.loads((tmp_path / f"w{k}.json").read_text())["search_trials_this_worker"] for k in range(2)]
    trials = optuna.load_study(study_name=name, storage=URL).get_trials()
    numbers = [t.number for t in trials]
    assert len(numbers) == len(set(numbers)), "duplicate trial numbers"
    assert len(trials) == sum(per_worker), (len(trials), per_worker)
    assert all(t.state.is_finished() for t in trials), "a trial was left running"
    assert min(per_worker) > 0, f"one worker did nothing: {per_worker}"
    assert len(trials) >= 150
    print(f"2 workers: {len(trials)} trials ({per_worker}) in {wall:.1f} s")


FRESH_STUDY = STUDY.replace("trials = 150", "trials = 12").replace("duration = 2.0", "duration = 0.5")
WORKERS = 3


@pytest.fixture
def fresh_database():
    """A database created for this test (no optuna tables yet); dropped afterwards."""
    import psycopg

    admin = URL.rsplit("/", 1)[0]
    name = f"wb_fresh_{uuid.uuid4().hex[:10]}"
    with psycopg.connect(f"{admin}/postgres", autocommit=True) as con:
        con.execute(f"CREATE DATABASE {name}")
    try:
        yield f"{admin}/{name}"
    finally:
        with psycopg.connect(f"{admin}/postgres", autocommit=True) as con:
            con.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")


def test_workers_started_at_the_same_instant_on_a_fresh_database_all_succeed(tmp_path, fresh_database):
    path = tmp_path / "s.toml"
    path.write_text(FRESH_STUDY)
    cmd = [sys.executable, "-m", "workbench", "tune", str(path), "--storage", fresh_database, "--study-name", "fresh"]
    t0 = time.time()
    procs = [
        subprocess.Popen([*cmd, "--out", str(tmp_path / f"w{k}")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        for k in range(WORKERS)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    wall = time.time() - t0
    assert [p.returncode for p in procs] == [0] * WORKERS, [err for _, err in outs]
    summaries = optuna.get_all_study_summaries(storage=fresh_database)
    assert [s.study_name for s in summaries] == ["fresh"]
    trials = optuna.load_study(study_name="fresh", storage=fresh_database).get_trials()
    assert all(t.state.is_finished() for t in trials)
    assert len(trials) >= 12
    print(f"{WORKERS} workers on a fresh database: {len(trials)} trials in {wall:.1f} s")


SHARE_WORKERS, SHARE_TRIALS, SHARE_BATCH = 4, 40, 4


def test_four_workers_share_the_total_trials_and_never_repeat_parameters(tmp_path, fresh_database):
    path = tmp_path / "s.toml"
    text = STUDY.replace("trials = 150", f"trials = {SHARE_TRIALS}\nbatch = {SHARE_BATCH}").replace("duration = 2.0", "duration = 0.5")
    path.write_text(text)
    cmd = [sys.executable, "-m", "workbench", "tune", str(path), "--storage", fresh_database, "--study-name", "share"]
    procs = [
        subprocess.Popen([*cmd, "--out", str(tmp_path / f"w{k}")], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        for k in range(SHARE_WORKERS)
    ]
    outs = [p.communicate(timeout=600) for p in procs]
    assert [p.returncode for p in procs] == [0] * SHARE_WORKERS, [err for _, err in outs]
    study = optuna.load_study(study_name="share", storage=fresh_database)
    trials = study.get_trials()
    repeats = sum(n - 1 for n in collections.Counter(tuple(sorted(t.params.items())) for t in trials).values())
    seeds = [w["seed"] for w in study.user_attrs["workers"]]
    by_worker = collections.Counter(t.user_attrs["worker"] for t in trials)
    assert len(trials) <= SHARE_TRIALS + (SHARE_WORKERS - 1) * SHARE_BATCH
    assert len(trials) >= SHARE_TRIALS and all(t.state.is_finished() for t in trials)
    assert repeats == 0
    assert len(seeds) == SHARE_WORKERS and len(set(seeds)) == SHARE_WORKERS and seeds[0] == 9  # worker 0: the study's seed
    assert len(by_worker) >= 2  # trials sampled by more than one worker's seed
    counts = sorted(by_worker.values())
    print(f"{SHARE_WORKERS} workers at batch {SHARE_BATCH}: {len(trials)} trials, {repeats} repeats, seeds {seeds}, per worker {counts}")


class SlowCost:
    """A cost that takes ``seconds`` per batch (no simulation): a batch slower than the grace period."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds

    def evaluate(self, P, threads=None):
        from workbench.tuning.objective import Evaluation

        time.sleep(self.seconds)
        return [Evaluation(float(P[:, i].sum()), 0.0) for i in range(P.shape[1])]


def test_a_batch_slower_than_the_grace_period_is_not_failed_as_stale(monkeypatch):
    import threading
    import tomllib

    from optuna.trial import TrialState

    from workbench.study.build import build_experiment
    from workbench.study.schema import parse_study
    from workbench.tuning.optimize import global_search
    from workbench.tuning.space import SearchSpace
    from workbench.tuning.storage import fail_stale, heartbeat_settings, open_storage

    monkeypatch.setenv("WORKBENCH_HEARTBEAT_S", "1")
    monkeypatch.setenv("WORKBENCH_GRACE_S", "2")
    _, grace = heartbeat_settings()
    study = parse_study(tomllib.loads(FRESH_STUDY.replace("trials = 12", "trials = 2")))
    exp = build_experiment(study)
    space = SearchSpace.build(study.tuning.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))
    owner, other = open_storage(URL), open_storage(URL)
    name = f"slow-{uuid.uuid4().hex[:8]}"
    ostudy = optuna.create_study(storage=owner.storage, study_name=name)
    search = threading.Thread(target=global_search, args=(ostudy, SlowCost(2 * grace), space, study.tuning, 1))
    search.start()
    time.sleep(grace + 1)  # the first batch is in flight, past the grace period
    failed = fail_stale(optuna.load_study(study_name=name, storage=other.storage), other)
    search.join()
    states = [t.state for t in optuna.load_study(study_name=name, storage=other.storage).get_trials()]
    assert failed == 0
    assert states == [TrialState.COMPLETE, TrialState.COMPLETE]
