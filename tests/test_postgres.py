"""Distributed tuning on a real PostgreSQL server: two concurrent worker processes share one study.

.ci/run starts the server (.ci/postgres.sh) and sets WORKBENCH_PG_URL; without it the test is skipped.
"""

from __future__ import annotations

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
    procs = [subprocess.Popen([sys.executable, "-m", "workbench", "tune", str(path), "--storage", URL, "--study-name",
                               name, "--out", str(tmp_path / f"w{k}"), "--json", str(tmp_path / f"w{k}.json")],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT) for k in range(2)]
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
