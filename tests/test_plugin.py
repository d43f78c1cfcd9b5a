"""The example plug-in package (examples/workbench-stsmc), installed as a real package by pip.

CI installs it (``.ci/run``: ``pip install ./examples/workbench-stsmc``) and sets
``WORKBENCH_REQUIRE_PLUGIN=1`` so that a missing install fails instead of skipping.  Every
command runs in a subprocess, exactly as a user types it, on the plug-in's study shortened.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

import pytest
from conftest import ROOT

EXAMPLE = ROOT / "examples" / "workbench-stsmc"
DURATION = 2.0

try:
    distribution("workbench-stsmc")
    INSTALLED = True
except PackageNotFoundError:
    INSTALLED = False
if not INSTALLED and os.environ.get("WORKBENCH_REQUIRE_PLUGIN") == "1":
    raise RuntimeError("workbench-stsmc is not installed (pip install ./examples/workbench-stsmc)")
pytestmark = pytest.mark.skipif(not INSTALLED, reason="pip install ./examples/workbench-stsmc (CI does)")


def workbench(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "workbench", *map(str, args)], cwd=cwd, capture_output=True, text=True, check=False)
    assert out.returncode == 0, f"workbench {' '.join(map(str, args))}: {out.stderr}"
    return out


@pytest.fixture(scope="module")
def study(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("stsmc")
    text = (EXAMPLE / "stsmc.toml").read_text()
    path = folder / "stsmc.toml"
    path.write_text(text.replace("duration = 30.0", f"duration = {DURATION}"))
    return path


def test_the_package_passes_its_contract_suite() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(EXAMPLE / "tests")],
        capture_output=True,
        text=True,
        check=False,
        cwd=EXAMPLE,
    )
    assert out.returncode == 0, out.stdout + out.stderr


@pytest.mark.slow
def test_simulate_compare_gains(study: Path) -> None:
    d = study.parent
    sim = workbench("simulate", study, "--json", "sim.json", "--plots", "plots", cwd=d)
    assert "stsmc" in sim.stdout
    record = json.loads((d / "sim.json").read_text())
    assert record["controller"] == "stsmc" and record["diverged"] is None
    cmp = workbench("compare", study, "--json", "cmp.json", "--plots", "cmp", cwd=d)
    assert "super-twisting SMC (plug-in)" in cmp.stdout and "proposed (ntsm-dsc)" in cmp.stdout
    both = json.loads((d / "cmp.json").read_text())
    assert both["controllers"] == ["stsmc", "ntsm-dsc"]
    assert all(v is None for v in both["diverged"].values())
    assert (d / "cmp" / "tracking.png").is_file()
    table = workbench("gains", "--kind", "stsmc", cwd=d)
    assert "a_z^2 >= 2*b_z" in table.stdout and "lam_att[axis]" in table.stdout


@pytest.mark.slow
def test_tune_sensitivity_montecarlo(study: Path) -> None:
    d = study.parent
    workbench("tune", study, "--trials", "3", "--out", d / "tune", "--json", "tune.json", cwd=d)
    tuned = json.loads((d / "tune.json").read_text())
    assert set(tuned["best_gains"]) == {
        "lam_z",
        "kl_z",
        "lam_att[phi]",
        "lam_att[theta]",
        "lam_att[psi]",
        "kl_att[phi]",
        "kl_att[theta]",
        "kl_att[psi]",
    }
    workbench("simulate", study, "--gains", d / "tune" / "tuned-gains.toml", cwd=d)
    workbench("sensitivity", study, "--duration", "1", "--json", "sens.json", "--top", "3", cwd=d)
    sens = json.loads((d / "sens.json").read_text())
    assert sens["controller"] == "stsmc" and "a_att[theta]" in sens["gradients"]["rmse.theta"]
    workbench("montecarlo", study, "--runs", "2", "--json", "mc.json", cwd=d)
    assert json.loads((d / "mc.json").read_text())["controller"] == "stsmc"
    workbench("montecarlo", study, "--runs", "2", "--baseline", cwd=d)


@pytest.mark.slow
def test_reproduce_report_with_the_plugin(study: Path) -> None:
    d = study.parent
    workbench(
        "reproduce", "--study", study, "--gains", "none", "--duration", "1", "--runs", "2", "--no-checks", "--out", d / "report", cwd=d
    )
    report = (d / "report" / "index.md").read_text()
    assert "super-twisting SMC (plug-in), ours" in report and "The baseline: proposed (ntsm-dsc)" in report
    assert json.loads((d / "report" / "results.json").read_text())["filter_sweep"] is None
