"""Broken plug-in laws fail like bad studies do: one line ``controller KIND: ...``, exit 2, through the CLI;
``check_controller`` runs a short closed loop and names the first non-finite signal and its time."""

from __future__ import annotations

import math
from pathlib import Path

import casadi as ca
import pytest
from conftest import ROOT

import workbench as wb
from studies import TINY_TUNE
from workbench.cli.main import EXIT_INPUT, main
from workbench.control.base import ESTIMATE, SLIDING, ControlContext, ControlLaw
from workbench.control.ntsm_dsc import NtsmDsc
from workbench.simulation.domain import first_exit
from workbench.study.build import build_experiment
from workbench.study.schema import load_study
from workbench.testing import check_controller

NAN_FROM = 0.5  # s, where NanLater's law turns NaN
NAN_LINE = "controller fault-nan-later: the law's signal uF is nan at t = 0.5 s"  # what every command says of it
DURATION = 0.2  # s, the CLI runs: every fault below is found while the loop is built


class NoEstimate(NtsmDsc):
    kind = "fault-no-est"

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        law = super().law(ctx, xc)
        return ControlLaw(law.u, law.state_dot, {k: v for k, v in law.signals.items() if k != ESTIMATE})


class NoSurface(NtsmDsc):
    kind = "fault-no-s"

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        law = super().law(ctx, xc)
        return ControlLaw(law.u, law.state_dot, {k: v for k, v in law.signals.items() if k != SLIDING})


class ThreeInputs(NtsmDsc):
    kind = "fault-3x1-u"

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        law = super().law(ctx, xc)
        return ControlLaw(law.u[:3], law.state_dot, law.signals)


class Raises(NtsmDsc):
    kind = "fault-raises"

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        raise ZeroDivisionError("gain schedule\nhas no entry")


class NanLater(NtsmDsc):
    kind = "fault-nan-later"

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        law = super().law(ctx, xc)
        return ControlLaw(law.u + ca.if_else(ctx.t >= NAN_FROM, math.nan, 0), law.state_dot, law.signals)


BUILD_FAULTS = {
    NoEstimate: "controller fault-no-est: the law returned no 'est' signal (expected keys: est (disturbance estimate), s (sliding surface)",
    NoSurface: "controller fault-no-s: the law returned no 's' signal (expected keys: est",
    ThreeInputs: "controller fault-3x1-u: the law's u is 3 x 1, expected 4 x 1 (uF, u1, u2, u3)",
    Raises: "controller fault-raises: law raised ZeroDivisionError: gain schedule has no entry",
}


@pytest.fixture
def study(tmp_path: Path) -> Path:
    text = (ROOT / "studies" / "paper.toml").read_text()
    path = tmp_path / "fault.toml"
    path.write_text(text.replace("duration = 30.0", f"duration = {DURATION}"))
    return path


def _simulate(cls: type, study: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    study.write_text(study.read_text().replace('kind = "ntsm-dsc"', f'kind = "{cls.kind}"', 1))
    wb.register_controller(cls)
    try:
        code = main(["simulate", str(study)])
    finally:
        wb.unregister_controller(cls.kind)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("cls", list(BUILD_FAULTS), ids=lambda c: c.kind)
def test_a_broken_law_is_one_line_exit_2(cls: type, study: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = _simulate(cls, study, capsys)
    assert code == EXIT_INPUT, err
    assert err.count("\n") == 1 and err.startswith("workbench: error: " + BUILD_FAULTS[cls]), err


def test_a_broken_law_is_an_input_error_in_the_library(study: Path) -> None:
    wb.register_controller(ThreeInputs)
    try:
        with pytest.raises(wb.InputError, match=r"^controller fault-3x1-u: the law's u is 3 x 1"):
            wb.load_study(study, overrides={"controller.kind": ThreeInputs.kind}).simulate()
    finally:
        wb.unregister_controller(ThreeInputs.kind)


def test_check_controller_names_the_time_a_law_turns_nan() -> None:
    report = check_controller(NanLater)
    failed = {f.check: f.detail for f in report.failures()}
    assert set(failed) == {"finite over 1 s"}, failed
    # the step from 0.499 s ends on the grid point 0.5 s, where the law is NaN: the first signal that is not
    # finite is uF there (RK4's last stage reads the law at 0.5 s, so the state after that step is NaN too)
    assert failed["finite over 1 s"].startswith("ValueError: uF = nan at t = 0.5 s"), failed


def test_check_controller_passes_a_law_that_stays_finite() -> None:
    finite = {f.check: f for f in check_controller(NtsmDsc).findings}["finite over 1 s"]
    assert finite.ok and finite.detail.startswith("1000 RK4 steps of 0.001 s on paper.toml"), finite.detail


def test_the_loop_names_the_law_that_turns_nan_from_finite_states(tmp_path: Path) -> None:
    text = (ROOT / "studies" / "paper.toml").read_text().replace("duration = 30.0", "duration = 1.0")
    path = tmp_path / "nan.toml"
    path.write_text(text.replace('kind = "ntsm-dsc"', f'kind = "{NanLater.kind}"', 1))
    wb.register_controller(NanLater)
    try:
        exp = build_experiment(load_study(path))
    finally:
        wb.unregister_controller(NanLater.kind)
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    k = first_exit(tr)
    assert k is not None and tr.t[k] == pytest.approx(NAN_FROM)
    dt = load_study(path).simulation.dt
    name, value, at = exp.model.law_fault(float(tr.t[k - 1]), dt, tr.states[:, k - 1], exp.p, exp.w) or ("", 0.0, 0.0)
    assert name == "uF" and math.isnan(value) and at == pytest.approx(NAN_FROM)
    # before the law turns NaN every stage is finite: nothing to blame
    assert exp.model.law_fault(float(tr.t[k - 2]), dt, tr.states[:, k - 2], exp.p, exp.w) is None


def test_a_law_that_turns_nan_is_one_line_exit_2(study: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Not a divergence of the plant: the law's own signal turns NaN on finite states, so exit 2 naming it."""
    study.write_text(study.read_text().replace(f"duration = {DURATION}", "duration = 1.0"))
    code, err = _simulate(NanLater, study, capsys)
    assert code == EXIT_INPUT and err.count("\n") == 1 and "uF is nan at t = 0.5 s" in err, err


def _run(cls: type, study: Path, capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str]:
    study.write_text(study.read_text().replace('kind = "ntsm-dsc"', f'kind = "{cls.kind}"', 1))
    wb.register_controller(cls)
    try:
        code = main([args[0], str(study), *args[1:]])
    finally:
        wb.unregister_controller(cls.kind)
    return code, capsys.readouterr().err.replace("\r", "\n").strip().splitlines()[-1]


def test_a_law_that_turns_nan_in_a_monte_carlo_is_its_fault_not_failed_runs(study: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, line = _run(NanLater, study, capsys, "montecarlo", "--runs", "3", "--duration", "0.6")
    assert code == EXIT_INPUT and line.startswith(
        "workbench: error: controller fault-nan-later: the law's signal uF is nan at t = 0.5 s"
    ), line


def test_a_law_that_turns_nan_under_flight_conditions_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Sampled control, noise and rotor limits: the grid point where the held law is NaN on finite states."""
    path = tmp_path / "flight.toml"
    path.write_text((ROOT / "studies" / "flight.toml").read_text())
    code, line = _run(NanLater, path, capsys, "simulate", "--duration", "0.6")
    # the commanded thrust (the held one is a state, still finite), not a signal computed from it
    assert code == EXIT_INPUT and line.startswith(
        "workbench: error: controller fault-nan-later: the law's signal uF_cmd is nan at t = 0.5 s"
    ), line


def test_a_law_that_turns_nan_in_a_tune_is_its_fault_not_failed_trials(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "tune.toml"
    path.write_text(TINY_TUNE.format(name="nan-tune").replace("duration = 0.2", "duration = 0.6"))
    code, line = _run(NanLater, path, capsys, "tune", "--out", str(tmp_path / "out"), "--certify-draws", "0")
    assert code == EXIT_INPUT and line.startswith(
        "workbench: error: controller fault-nan-later: the law's signal uF is nan at t = 0.5 s"
    ), line
