"""Discretisation error estimates: the estimator, RK4's order, the paper study against a fine reference,
the digits the tables print, the self-check and the CLI's JSON key."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys

import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT, shortened

from workbench.analysis.discretisation import (
    estimate_study,
    flatten,
    richardson,
    run_metrics,
    smooth_loop_order,
    trapezoid_metrics,
)
from workbench.paper.checks.discretisation import RELATIVE_TOLERANCE, check_discretisation, check_rk4_order
from workbench.paper.checks.resources import Resources
from workbench.reports.tables import DECIMALS, format_measured, table1
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

# 10 s: the initial transient (2 m step, 7-16 deg tilt), the reaching phase and the start of the
# sliding phase of every channel, and the ESOs' settling (Fig. 6: < 10 s).  Both sources of the error
# (the metric's end points, the sign terms switching every step) are in it; the rest of the 30 s is
# more of the same sliding phase.
REFERENCE_DURATION = 10.0


def test_richardson_first_order_and_fallback():
    c = 0.3
    r = richardson([1 + c, 1 + c / 2, 1 + c / 4])
    assert r.monotone and r.order == pytest.approx(1.0) and r.error == pytest.approx(c)
    r4 = richardson([2 + c, 2 + c / 16, 2 + c / 256])
    assert r4.order == pytest.approx(4.0) and r4.error == pytest.approx(c)
    flat = richardson([1.0, 1.2, 1.1])  # differences grow back: no order, the plain |d1|
    assert not flat.monotone and flat.order is None and flat.error == pytest.approx(0.2)
    assert not richardson([1.0, 1.1, 1.05]).monotone  # shrinking, but the sign changes
    assert richardson([1.0, 1.0, 1.0]).error == 0.0


def test_smooth_loop_has_order_four():
    e = smooth_loop_order("state")
    for key, fit in e.fits.items():
        assert fit.order == pytest.approx(4.0, abs=0.3), key


def test_grid_mean_metric_is_first_order_even_on_a_smooth_loop():
    """Where the order goes: Table 1's mean over the N+1 grid points is a first-order quadrature."""
    grid, trap = smooth_loop_order("grid"), smooth_loop_order("trapezoid")
    assert grid.fits["rmse.y"].order == pytest.approx(1.0, abs=0.3)
    assert trap.fits["rmse.y"].order == pytest.approx(2.0, abs=0.3)


def test_trapezoid_metrics_against_closed_form():
    t = np.linspace(0.0, 2.0, 2001)
    E = np.vstack([np.sin(np.pi * t)] * 4)
    m = trapezoid_metrics(t, E)
    assert m["rmse.z"] == pytest.approx(math.sqrt(0.5), rel=1e-6)
    assert m["mae.psi"] == pytest.approx(2 / math.pi, rel=1e-5)


def test_paper_study_estimate_matches_a_reference_at_dt_over_8():
    """|m(dt) - m(dt/8)| lies within 0.5 .. 2 times the estimated error, for every Table 1 metric."""
    study = shortened(load_study(PAPER_STUDY), REFERENCE_DURATION)
    dt = study.simulation.dt
    e = estimate_study(study)
    reference = run_metrics(build_experiment(shortened(study, REFERENCE_DURATION, dt / 8)))
    assert set(e.error) == {f"{f}.{c}" for f in ("rmse", "mae") for c in ("z", "phi", "theta", "psi")}
    for key, err in e.error.items():
        ratio = abs(e.values[0][key] - reference[key]) / err
        assert 0.5 <= ratio <= 2.0, (key, ratio, err)


def _decimals(text: str) -> int:
    return len(text.split(".")[1]) if "." in text else 0


@pytest.mark.parametrize("seed", range(3))
def test_formatter_never_prints_more_digits_than_the_error_supports(seed):
    rng = np.random.default_rng(seed)
    for value, error in zip(rng.uniform(-50, 50, 400) * 10.0 ** rng.integers(-3, 3, 400), 10.0 ** rng.uniform(-8, 2, 400)):
        text = format_measured(value, error)
        shown, _, err = text.partition(" ± ")
        lead = math.floor(math.log10(float(err)))  # place of the printed error's (only) digit
        assert len(re.sub(r"[^0-9]", "", f"{float(err):.0e}".split("e")[0])) == 1
        last = -_decimals(shown) if "." in shown else len(shown.rstrip("0")) - len(shown.lstrip("-"))
        assert last >= min(lead, -DECIMALS), text  # the value's last digit no finer than the error's
        assert abs(float(shown) - value) <= 0.5 * 10.0 ** max(last, lead) * (1 + 1e-9), text
        assert _decimals(shown) <= DECIMALS


def test_table_prints_the_estimate_beside_each_value():
    m = {
        "rmse": {"z": 0.719034, "phi": 0.840417, "theta": 2.10760, "psi": 1.856341},
        "mae": {"z": 0.61805, "phi": 0.164483, "theta": 0.447479, "psi": 0.303514},
    }
    err = {
        "rmse.z": 2.8e-5,
        "rmse.phi": 5.5e-4,
        "rmse.theta": 9.7e-4,
        "rmse.psi": 1.13e-3,
        "mae.z": 5.1e-5,
        "mae.phi": 1.1e-4,
        "mae.theta": 2.6e-4,
        "mae.psi": 2.5e-4,
    }
    text = table1({"ntsm-dsc": m}, {"ntsm-dsc": err})
    assert "1.856 ± 0.001" in text and "0.8404 ± 0.0006" in text and "0.7190 ± 3e-05" in text
    assert table1({"ntsm-dsc": m}) == table1({"ntsm-dsc": m}, {})  # without estimates: as before
    assert "1.8563" in table1({"ntsm-dsc": m})


@pytest.mark.slow
def test_check_holds_at_the_shipped_dt_and_fails_on_a_coarse_one():
    res = Resources(study_path=PAPER_STUDY)
    shipped = check_discretisation(res)
    assert shipped.verdict == "holds", shipped.summary
    assert max(shipped.evidence["relative_error"].values()) < RELATIVE_TOLERANCE
    coarse = check_discretisation(res, dt=0.002)
    assert coarse.verdict == "fails" and coarse.evidence["counterexample"], coarse.summary
    assert check_rk4_order(res).verdict == "holds"


def test_simulate_json_carries_the_discretisation_key(write_study, tmp_path):
    study = write_study(PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 1.0"))
    out = tmp_path / "r.json"
    proc = subprocess.run(
        [sys.executable, "-m", "workbench", "simulate", str(study), "--discretisation", "--json", str(out)],
        check=False,
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stderr
    assert " ± " in proc.stdout and "observed order" in proc.stdout
    d = json.loads(out.read_text())
    assert set(d["discretisation"]["error"]) == set(flatten(d["metrics"]))
    assert "observed_order" in d["discretisation"] and d["metrics"]["rmse"]  # existing keys unchanged


def test_the_bench_rows_of_the_discretisation_print():
    from benchmarks.measure import discretisation
    from benchmarks.runner import format_table

    study = shortened(load_study(PAPER_STUDY), 0.5)
    d = discretisation(study)
    assert d["smooth_state_order"] == pytest.approx(4.0, abs=0.3)
    res = {
        "simulation": {"warm_s": 0.1, "build_s": 0.1},
        "simulation_vm": {"warm_s": 0.2, "build_s": 0.1},
        "discretisation": d,
        "machine": {"platform": "p", "cpu_count": 1},
        "study": "s",
        "duration_s": 0.5,
        "dt_s": 0.001,
        "repeats": 1,
        "versions": {},
        "jit": {"compiler_version": "", "flags": [], "vm_block_steps": 20, "cache_dir": ""},
    }
    text = format_table(res)
    assert "trapezoid metrics (remedy)" in text and "discretisation order, smooth loop (RK4)" in text


def test_study_option_turns_the_estimate_on_and_is_validated(write_study, tmp_path):
    text = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 0.5")
    on = write_study(text + "\n[discretisation]\ncheck = true\n", "on.toml")
    assert load_study(on).discretisation.check is True and load_study(PAPER_STUDY).discretisation is None
    proc = subprocess.run([sys.executable, "-m", "workbench", "simulate", str(on)], check=False, cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0 and "observed order" in proc.stdout, proc.stderr
    bad = write_study(text + "\n[discretisation]\ncheck = 1\n", "bad.toml")
    proc = subprocess.run([sys.executable, "-m", "workbench", "simulate", str(bad)], check=False, cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 2 and "discretisation.check" in proc.stderr and len(proc.stderr.splitlines()) == 1
