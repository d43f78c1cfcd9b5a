"""compare, montecarlo and reproduce: same metric code, seeded batches, failures kept, linked files exist."""

from __future__ import annotations

import csv
import json
import re
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT, shortened

from workbench.analysis.comparison import compare
from workbench.analysis.metrics import TrackingMetrics, metrics_from_errors, tracking_errors
from workbench.analysis.montecarlo import draws, run_montecarlo, run_seeds
from workbench.simulation.lanes import AGREEMENT_RTOL
from workbench.study.build import build_experiment
from workbench.study.schema import load_study, parse_study

SHORT = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 2.0")


def workbench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "workbench", *args], check=False, capture_output=True, text=True, timeout=900, cwd=ROOT)


def test_compare_metrics_are_simulates_and_match_plain_numpy(write_study, tmp_path):
    study = write_study(SHORT, "short.toml")
    assert workbench("compare", str(study), "--json", str(tmp_path / "c.json")).returncode == 0
    for role, kind in (("", "ntsm-dsc"), ("--baseline", "ftdsc")):
        args = ["simulate", str(study), "--trajectory", str(tmp_path / f"{kind}.csv"), "--json", str(tmp_path / f"{kind}.json")]
        assert workbench(*args, *([role] if role else [])).returncode == 0
        with open(tmp_path / f"{kind}.csv") as fh:
            rows = list(csv.reader(fh))
        col = {n: np.array([float(r[i]) for r in rows[1:]]) for i, n in enumerate(rows[0])}
        cmp = json.loads((tmp_path / "c.json").read_text())["metrics"][kind]
        sim = json.loads((tmp_path / f"{kind}.json").read_text())["metrics"]
        for ch, k in (("z", 1.0), ("phi", 180 / np.pi), ("theta", 180 / np.pi), ("psi", 180 / np.pi)):
            e = k * (col[ch] - col[f"ref_{ch}"])
            assert cmp["rmse"][ch] == sim["rmse"][ch]
            assert abs(cmp["rmse"][ch] - np.sqrt(np.mean(e**2))) < 1e-9
            assert abs(cmp["mae"][ch] - np.mean(np.abs(e))) < 1e-9
    record = json.loads((tmp_path / "c.json").read_text())
    assert abs(record["ratio"]["ntsm-dsc"]["mae"]["z"] - record["metrics"]["ntsm-dsc"]["mae"]["z"] / 0.0870) < 1e-12


def test_symbolic_metrics_equal_the_numpy_metric_code():
    exp = build_experiment(shortened(load_study(PAPER_STUDY), 1.0))
    tr = exp.simulation.run(exp.x0, exp.p)
    numeric = metrics_from_errors(np.asarray(tracking_errors(exp.model.signal_names, tr.signals)))
    out = TrackingMetrics(exp.simulation).function(x0=exp.x0, p=exp.p, w=exp.w)
    rmse, mae = (np.asarray(out[k]).ravel() for k in ("rmse", "mae"))
    np.testing.assert_allclose(rmse, list(numeric["rmse"].values()), rtol=1e-12)
    np.testing.assert_allclose(mae, list(numeric["mae"].values()), rtol=1e-12)
    # effort and chatter against plain numpy on the exported controls
    U = np.array([tr[n] for n in ("uF", "u1", "u2", "u3")])
    hover = np.array([1.1 * 9.81, 0, 0, 0])[:, None]
    np.testing.assert_allclose(np.asarray(out["effort"]).ravel(), np.sqrt(np.mean((U - hover) ** 2, axis=1)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(out["chatter"]).ravel(), np.abs(np.diff(U, axis=1)).sum(axis=1) / 1.0, rtol=1e-12)


def _mc_experiment(extra: str = ""):
    data = tomllib.loads(SHORT.replace("duration = 2.0", "duration = 1.0") + extra)
    return build_experiment(parse_study(data), montecarlo=True)


def test_montecarlo_same_seed_identical_and_batch_equals_loop():
    exp = _mc_experiment()
    a = run_montecarlo(exp, 5, seed=7, threads=2)
    b = run_montecarlo(exp, 5, seed=7, threads=1)
    np.testing.assert_array_equal(a.signals, b.signals)
    assert a.per_run == b.per_run
    c = run_montecarlo(exp, 5, seed=8, threads=2)
    assert not np.array_equal(a.W, c.W)
    for k, s in enumerate(a.run_seeds):  # a loop of single runs (the batch runs in SIMD lanes)
        tr = exp.simulation.run(exp.x0, exp.p, draws(s, exp.model.scenario.w.numel()))
        np.testing.assert_allclose(a.signals[k, 2], tr["err_theta"], rtol=0, atol=AGREEMENT_RTOL * max(1.0, np.abs(tr["err_theta"]).max()))
    assert a.W.shape == (13, 5) and np.all((a.W >= 0) & (a.W < 1))


def test_montecarlo_reports_failed_runs_with_their_seed():
    extra = '\n[montecarlo.disturbance]\nd5 = "max(rand1 - 0.5, 0)*4000*t"\n'
    exp = _mc_experiment(extra)
    res = run_montecarlo(exp, 8, seed=3)
    k = exp.model.scenario.w_names.index("rand1")
    expected_fail = {i for i in range(8) if res.W[k, i] > 0.5}
    assert 0 < len(expected_fail) < 8
    assert {f["run"] for f in res.failed} == expected_fail
    assert len(res.per_run) == 8 and all(r["metrics"] is None for r in res.failed)
    again = run_montecarlo(exp, 1, seed=0, only_seeds=np.array([res.failed[0]["run_seed"]]))
    assert len(again.failed) == 1 and again.failed[0]["failure"] == res.failed[0]["failure"]
    assert set(res.run_seeds.tolist()) == set(run_seeds(3, 8).tolist())


def test_compare_in_process_labels_both_controllers():
    runs = compare(shortened(load_study(PAPER_STUDY), 0.5))
    assert set(runs) == {"ntsm-dsc", "ftdsc"}
    assert runs["ftdsc"].experiment.model.nx == 24 and runs["ntsm-dsc"].experiment.model.nx == 32


@pytest.mark.slow
def test_reproduce_short_horizon_writes_every_linked_file(tmp_path):
    out = tmp_path / "reports" / "paper"
    res = workbench("reproduce", "--duration", "1.0", "--runs", "3", "--out", str(out))
    assert res.returncode == 0, res.stderr
    html = (out / "index.html").read_text()
    md = (out / "index.md").read_text()
    links = set(re.findall(r"src='([^']+)'", html))
    assert len(links) >= 2 * 6 + 2 * 2 + 1
    for link in links | set(re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)):
        assert (out / link).is_file(), link
    pages = set(re.findall(r"href='([^'#]+)'", html))  # the checks report and timings.json, inside --out
    assert {"checks/index.html", "timings.json"} <= pages and all((out / p).is_file() for p in pages), pages
    assert (out / "results.json").is_file()
    results = json.loads((out / "results.json").read_text())
    assert set(results["gain_sets"]) == {"printed", "filter-fix"}
    assert results["provenance"]["study_sha256"]
    assert "reconstruction" in html and "Provenance" in html
