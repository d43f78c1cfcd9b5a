"""``workbench export``: the generated C controller against ``simulate`` (software in the loop).

The two implementations are the workbench's native loop (its own law) and the same plant closed by
the C step through ctypes; a double export must agree to 1e-9 relative on every Table 1 metric,
requirement and command trajectory.  Each run is 2 s of the study (the agreement is per sample).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

import numpy as np
import pytest

import workbench as wb
from tests.needs import needs_compiler
from workbench.analysis.run import run_study
from workbench.cli.main import main
from workbench.export.compiled import STRICT_FLAGS, ExportedController
from workbench.export.sil import close_loop, expected_commands
from workbench.export.use_case import DOUBLE_TOLERANCE, ExportResult, compare, export, sampled_study
from workbench.model.plant import STATE_NAMES
from workbench.study.build import build_experiment
from workbench.study.overrides import with_duration

pytestmark = needs_compiler()

ROOT = Path(__file__).resolve().parents[1]
SHORT = 2.0  # s: 1000 samples at 500 Hz
RATE = 500.0
# Float: each of the step's ~700 operations rounds at 2^-24 (6e-8); the closed loop is contracting, so the
# per-sample command error stays near the step's own (measured about 1e-5 relative on the metrics and the
# commands of studies/flight.toml over 30 s); the bounds leave a factor of ten.
FLOAT_METRICS = 1e-4
FLOAT_COMMANDS = 1e-3

try:
    distribution("workbench-stsmc")
    PLUGIN = True
except PackageNotFoundError:
    PLUGIN = False
if not PLUGIN and os.environ.get("WORKBENCH_REQUIRE_PLUGIN") == "1":  # as tests/test_plugin.py
    raise RuntimeError("workbench-stsmc is not installed (pip install ./examples/workbench-stsmc)")
needs_plugin = pytest.mark.skipif(not PLUGIN, reason="pip install ./examples/workbench-stsmc (CI does)")
STSMC = ROOT / "examples" / "workbench-stsmc" / "stsmc.toml"


def _study(name: str, **overrides: object) -> wb.Study:
    return wb.load_study(name, overrides={"simulation.duration": SHORT, **overrides})


def _assert_agrees(result: ExportResult, tolerance: float) -> None:
    v = result.verification
    assert v is not None
    assert v.metrics <= tolerance, v
    assert v.requirements <= tolerance, v
    assert v.commands <= tolerance, v
    assert v.sanitizer_clean and v.main_agrees, v


@pytest.mark.parametrize(
    ("study", "role", "overrides"),
    [
        ("paper", "controller", {}),
        ("paper", "baseline", {}),
        pytest.param(str(STSMC), "controller", {}, marks=needs_plugin),
    ],
    ids=["ntsm-dsc", "ftdsc", "stsmc"],
)
def test_idealised_study_at_a_rate_agrees_with_simulate(tmp_path: Path, study: str, role: str, overrides: dict[str, object]) -> None:
    result = export(_study(study, **overrides).spec, tmp_path, rate=RATE, verify=True, cost=False, role=role)
    _assert_agrees(result, DOUBLE_TOLERANCE)
    assert result.kind == {"controller": _study(study).spec.controller.kind, "baseline": "ftdsc"}[role]


@pytest.mark.slow
@pytest.mark.parametrize("role", ["controller", "baseline"])
def test_flight_study_agrees_with_simulate(tmp_path: Path, role: str) -> None:
    result = export(_study("studies/flight.toml").spec, tmp_path, verify=True, cost=False, role=role)
    _assert_agrees(result, DOUBLE_TOLERANCE)
    assert result.sizes["N_CMD"] == 8  # uF, u1..u3 and the four clipped rotor thrusts


@pytest.mark.slow
@needs_plugin
def test_flight_study_with_the_plugin_controller_agrees_with_simulate(tmp_path: Path) -> None:
    """The example plug-in's super-twisting law (its gains) under studies/flight.toml's conditions."""
    flight = _study("studies/flight.toml").spec
    spec = dataclasses.replace(flight, controller=_study(str(STSMC)).spec.controller)
    result = export(spec, tmp_path, verify=True, cost=False)
    assert result.kind == "stsmc"
    _assert_agrees(result, DOUBLE_TOLERANCE)
    assert result.sizes["N_CMD"] == 8


def test_law_input_is_the_end_of_the_delay_line_else_the_measurement() -> None:
    """``FlightModel.law_input`` on random states: the last delay entry (flight.toml, delay 1), and
    with no delay the noisy, low-passed measurement: the low-pass states on the noisy channels."""
    rng = np.random.default_rng(0)
    for delay in (1, 0):
        exp = build_experiment(_study("studies/flight.toml", **{"sampling.delay": delay}).spec)
        fm = exp.model.flight
        assert fm is not None
        names = fm.state_names
        x, v = rng.normal(size=len(names)), np.asarray(exp.V, dtype=float)[:, 0]
        got = np.asarray(fm.law_input(0.0, x, exp.p, exp.w, v), dtype=float).ravel()
        if delay:
            first = names.index(f"delayed{delay}[{STATE_NAMES[0]}]")
            expected = x[first : first + len(STATE_NAMES)]
        else:
            expected = np.array([x[names.index(f"lowpass[{n}]")] if f"lowpass[{n}]" in names else x[i] for i, n in enumerate(STATE_NAMES)])
        np.testing.assert_array_equal(got, expected)


@pytest.mark.slow
def test_float_export_deviation_is_bounded(tmp_path: Path) -> None:
    result = export(_study("studies/flight.toml").spec, tmp_path, precision="float", verify=True, cost=False)
    v = result.verification
    assert v is not None and v.tolerance is None and v.sanitizer_clean and v.main_agrees
    assert 0 < v.metrics <= FLOAT_METRICS  # > 0: the float code really runs in the loop
    assert 0 < v.commands <= FLOAT_COMMANDS


def test_gain_changed_in_params_at_run_time_matches_simulate_with_that_gain(tmp_path: Path) -> None:
    base = _study("paper")
    export(base.spec, tmp_path, rate=RATE, cost=False)
    controller = wb.load_exported(tmp_path)
    gains = {"lambda1": 2.0, "eps2[theta]": 4.0}
    controller.set("lambda1", gains["lambda1"])
    controller.set("eps2[theta]", gains["eps2[theta]"])
    changed = sampled_study(base.with_gains(gains).spec, RATE)
    exp = build_experiment(changed)
    reference = run_study(changed)
    run = close_loop(exp, controller)
    figures = compare(exp, reference.trajectory, reference.metrics, run, controller.cmd_names)
    assert max(figures["metrics"], figures["requirements"], figures["commands"]) <= DOUBLE_TOLERANCE
    # and the change matters: the default gains' commands differ from these by far more than the tolerance
    default = run_study(sampled_study(base.spec, RATE))
    moved = np.abs(expected_commands(exp, default.trajectory, controller.cmd_names) - run.commands).max()
    assert moved > 1e-3


def test_generated_code_compiles_strictly_without_heap_or_mutable_state(tmp_path: Path) -> None:
    result = export(_study("studies/flight.toml").spec, tmp_path, cost=False, prefix="fc")
    obj = tmp_path / "fc.o"
    subprocess.run(["cc", *STRICT_FLAGS, "-c", str(tmp_path / "fc.c"), "-o", str(obj)], check=True)
    symbols = [ln.split() for ln in subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()]
    defined = {s[-1]: s[-2] for s in symbols if len(s) == 3}
    undefined = {s[-1] for s in symbols if len(s) == 2 and s[0] == "U"}
    assert not [n for n, kind in defined.items() if kind in "BbDdCGgSs"], defined  # no writable static data
    assert {n for n, kind in defined.items() if kind == "T"} == {"fc_init", "fc_step"}
    assert defined["fc_default_params"] == "R"
    assert undefined <= {"atan", "cos", "sin", "exp", "log", "sqrt", "pow", "fabs", "fmin", "fmax", "tan"}, undefined
    header = (tmp_path / "fc.h").read_text()
    record = json.loads((tmp_path / "export.json").read_text())
    for group in ("meas", "ref", "cmd", "states"):
        for i, e in enumerate(record[group]):  # every element documented with its index, name and unit
            assert f"[{i:2d}] {e['name']}" in header and e["unit"]
    assert "FC_N_MEAS 8" in header and result.sizes["N_STATE"] == 20


def test_main_example_prints_the_commands_of_its_inputs(tmp_path: Path) -> None:
    """main.c (built by the Makefile) on two rows gives what the ctypes step gives on them."""
    export(_study("paper").spec, tmp_path, rate=RATE, cost=False)
    subprocess.run(["make", "-s", "-C", str(tmp_path), "main"], check=True, capture_output=True)
    controller = ExportedController(tmp_path)
    rows = np.array([[0.0, 0.0, 0.13, 0.28, 0.28, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.05, 0.05, 0.03]] * 2)
    (tmp_path / "in.csv").write_text("header\n" + "\n".join(",".join(f"{v:.17g}" for v in r) for r in rows) + "\n")
    out = subprocess.run([str(tmp_path / "main"), str(tmp_path / "in.csv")], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == ",".join(controller.cmd_names)
    printed = np.array([[float(v) for v in ln.split(",")] for ln in out[1:]])
    expected = np.array([controller.step(r[:8], r[8:]) for r in rows])
    np.testing.assert_array_equal(printed, expected)
    assert not np.array_equal(printed[0], printed[1])  # the states advanced between the two samples


def test_cost_is_measured(tmp_path: Path) -> None:
    result = export(_study("paper").spec, tmp_path, rate=RATE)
    c = result.cost
    assert c is not None and c.median_us > 0 and c.stack_bytes > 0 and c.data_bss_bytes == 0
    assert c.operations["pow"] > 0 and c.operations["div"] > 0
    readme = (tmp_path / "README.md").read_text()
    assert "estimate" in readme and "Cortex-M7" in readme and f"{c.median_us:.2f} µs" in readme


def test_export_refuses_a_study_without_a_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["export", "studies/paper.toml", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sampling" in err and "--rate" in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(("flags", "needle"), [(["--prefix", "1bad"], "--prefix"), (["--rate", "300"], "whole number")])
def test_export_refuses_bad_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], needle: str) -> None:
    assert main(["export", "studies/paper.toml", "--out", str(tmp_path), "--rate", "500", *flags]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


@pytest.mark.slow
def test_study_export_and_with_duration(tmp_path: Path) -> None:
    study = wb.load_study("studies/flight.toml")
    result = study.export(tmp_path, gains={"lambda1": 0.5}, precision="double")
    assert result.to_json()["controller"] == "ntsm-dsc"
    assert ExportedController(tmp_path).params.lambda1 == 0.5
    assert with_duration(study.spec, SHORT).simulation.duration == SHORT
    assert os.path.exists(tmp_path / "CMakeLists.txt")
