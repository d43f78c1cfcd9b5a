"""Distributed tuning on a real PostgreSQL server: concurrent worker processes share one study, its total
``trials``, distinct sampler seeds and no repeated parameters.

.ci/run starts the server (.ci/postgres.sh) and sets WORKBENCH_PG_URL; without it the test is skipped.
"""

from __future__ import annotations

import collections
import json
import os
import shutil
import subprocess
import sys
import tempfile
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


def _as_postgres(*statements: str) -> subprocess.CompletedProcess:
    """``psql`` as the server's superuser, one transaction per statement (CREATE TABLESPACE needs its own)."""
    commands = " ".join(f'-c "{sql}"' for sql in statements)
    return subprocess.run(["su", "postgres", "-c", f"psql -q -v ON_ERROR_STOP=1 {commands}"], capture_output=True, text=True, check=False)


def _used_kib(folder: str) -> int:
    st = os.statvfs(folder)
    return (st.f_blocks - st.f_bfree) * st.f_frsize // 1024


@pytest.fixture
def tiny_database():
    """A database whose tablespace is a tmpfs the test resizes (root, mount, the server on this machine)."""
    import psycopg

    folder = tempfile.mkdtemp(prefix="wb-pg-disk-")
    os.chmod(folder, 0o755)  # the server's user must reach it
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=32m", "tmpfs", folder], capture_output=True, check=False).returncode:
        pytest.skip("cannot mount a tmpfs here (not root)")
    shutil.chown(folder, "postgres", "postgres")
    space, name = (f"wb_tiny_{uuid.uuid4().hex[:10]}" for _ in range(2))
    user = psycopg.conninfo.conninfo_to_dict(URL)["user"]
    admin = URL.rsplit("/", 1)[0]
    made = _as_postgres(f"CREATE TABLESPACE {space} LOCATION '{folder}'", f"GRANT CREATE ON TABLESPACE {space} TO {user}")
    try:
        if made.returncode:
            pytest.skip(f"cannot create a tablespace as postgres: {made.stderr.strip()}")
        with psycopg.connect(f"{admin}/postgres", autocommit=True) as con:
            con.execute(f"CREATE DATABASE {name} TABLESPACE {space}")
        yield f"{admin}/{name}", folder
    finally:  # room first: the server's checkpoints fail while any tablespace is full
        subprocess.run(["mount", "-o", "remount,size=32m", folder], check=False)
        with psycopg.connect(f"{admin}/postgres", autocommit=True) as con:
            con.execute(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)")
        _as_postgres(f"DROP TABLESPACE IF EXISTS {space}")
        subprocess.run(["umount", folder], check=False)
        os.rmdir(folder)


@pytest.mark.slow
def test_a_full_disk_on_the_database_server_exits_2_naming_it_and_the_same_command_continues(tmp_path, tiny_database):
    url, folder = tiny_database
    path = tmp_path / "s.toml"
    path.write_text(FRESH_STUDY.replace("duration = 0.5", "duration = 0.05"))
    command = [sys.executable, "-m", "workbench", "tune", str(path), "--storage", url, "--certify-draws", "0", "--out", str(tmp_path / "o")]
    # the failed worker's reservation cannot be withdrawn on a full disk: it expires after the grace period
    env = {**os.environ, "WORKBENCH_HEARTBEAT_S": "1", "WORKBENCH_GRACE_S": "2"}
    assert subprocess.run([*command, "--trials", "2"], capture_output=True, cwd=ROOT, env=env, check=False).returncode == 0  # the schema
    subprocess.run(["mount", "-o", f"remount,size={_used_kib(folder) + 48}k", folder], check=True)  # a few pages left
    full = subprocess.run([*command, "--trials", "5000"], capture_output=True, text=True, cwd=ROOT, env=env, check=False)
    line = full.stderr.replace("\r", "\n").strip().splitlines()[-1]
    shown = url.replace(":workbench@", ":***@")
    assert full.returncode == 2 and line.startswith(f"workbench: error: {shown}: No space left on device (database server: "), line
    assert line.endswith("the trials committed before it are kept"), line
    kept = optuna.load_study(study_name="pg", storage=url).get_trials()
    assert 2 < len(kept) < 5000 and all(t.state.is_finished() for t in kept)
    subprocess.run(["mount", "-o", "remount,size=32m", folder], check=True)
    more = subprocess.run([*command, "--trials", str(len(kept) + 3)], capture_output=True, text=True, cwd=ROOT, env=env, check=False)
    assert more.returncode == 0, more.stderr
    after = optuna.load_study(study_name="pg", storage=url).get_trials()
    assert [t.params for t in after[: len(kept)]] == [t.params for t in kept] and len(after) == len(kept) + 3
