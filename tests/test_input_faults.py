"""Input and environment faults through the CLI: exit 2, one line naming the file, field or path and the rule."""

from __future__ import annotations

import errno
import os
import re

import pytest
from conftest import PAPER_STUDY

from workbench.cli.main import main
from workbench.control.ntsm_dsc import NtsmDsc
from workbench.control.registry import register_controller, unregister_controller

PAPER = PAPER_STUDY.read_text()
SHORT = PAPER.replace("duration = 30.0", "duration = 0.05")
# a tune that stops after one refinement step: its faults come before any work
TUNE0 = (
    SHORT.replace("trials = 200", "trials = 0")
    .replace("refine_iterations = 3", "refine_iterations = 1")
    .replace("holdout = 20", "holdout = 0")
)


def _fails(argv: list[str], capsys: pytest.CaptureFixture[str], *words: str) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err and "internal error" not in err, err
    for word in words:
        assert word in lines[0], (word, lines[0])
    return lines[0]


def _study(tmp_path, text: str, name: str = "s.toml") -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


# -- the text of a study file --------------------------------------------------------------


@pytest.mark.parametrize("digits", [400, 5000])
def test_huge_integer(digits, tmp_path, capsys):
    path = _study(tmp_path, SHORT.replace("z = 0.0", "z = 1" + "0" * digits, 1))
    line = _fails(["simulate", path], capsys, path, "64-bit")
    assert digits < 4300 or "too long" in line
    assert digits > 4300 or "initial.z" in line


@pytest.mark.parametrize("nesting", ["{a = " * 5000 + "1" + "}" * 5000, "[" * 100_000 + "1" + "]" * 100_000])
def test_deep_nesting(nesting, tmp_path, capsys):
    path = _study(tmp_path, SHORT + f"\n[montecarlo]\nx = {nesting}\n")
    _fails(["simulate", path], capsys, path, "nested too deep")


def test_huge_integer_in_a_gains_file(tmp_path, capsys):
    gains = _study(tmp_path, "[controller.gains]\neps = " + "9" * 400 + "\n", "g.toml")
    _fails(["simulate", _study(tmp_path, SHORT), "--gains", gains], capsys, gains, "controller.gains.eps", "64-bit")


def test_byte_order_mark_is_read(tmp_path, capsys):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + SHORT.replace("[controller]", "[controller]\nbad = 1").encode())
    _fails(["simulate", str(path)], capsys, str(path), "controller.bad", "unknown field")  # past line 1: the TOML was read


def test_long_study_name_with_tune(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = _study(tmp_path, TUNE0.replace('name = "paper-4.1"', 'name = "' + "n" * 300 + '"'))
    _fails(["tune", path], capsys, path, "name", "300 characters", "--out")
    assert not (tmp_path / "reports").exists()


# -- output destinations, checked before the run --------------------------------------------


def test_out_is_an_existing_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    _fails(["reproduce", "--out", str(tmp_path / "afile"), "--no-checks"], capsys, "--out", "afile", "is a file, not a folder")
    _fails(["tune", _study(tmp_path, TUNE0), "--out", str(tmp_path / "afile")], capsys, "--out", "is a file, not a folder")


def test_out_is_a_dangling_symlink(tmp_path, capsys):
    (tmp_path / "link").symlink_to(tmp_path / "nowhere" / "x")
    _fails(["reproduce", "--out", str(tmp_path / "link"), "--no-checks"], capsys, "--out", "dangling symbolic link", "nowhere")


def test_out_below_a_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    _fails(["simulate", _study(tmp_path, SHORT), "--plots", str(tmp_path / "afile" / "p")], capsys, "--plots", "is not a folder")


def test_json_is_a_directory(tmp_path, capsys):
    (tmp_path / "adir").mkdir()
    _fails(["simulate", _study(tmp_path, SHORT), "--json", str(tmp_path / "adir")], capsys, "--json", "adir", "is a folder, not a file")


def test_json_is_a_pipe_not_replaced(tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    _fails(["simulate", _study(tmp_path, SHORT), "--json", str(fifo)], capsys, "--json", str(fifo), "not a regular file")
    assert fifo.is_fifo()


def test_full_disk_names_the_path(tmp_path, capsys, monkeypatch):
    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("workbench.io.os.fsync", full)
    out = tmp_path / "r.json"
    (tmp_path / "r.json").write_text("committed")
    _fails(["simulate", _study(tmp_path, SHORT), "--json", str(out)], capsys, str(out), "No space left on device")
    assert out.read_text() == "committed" and sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "s.toml"]


# -- nonsense refused ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "extra, field, words",
    [
        ("[actuators]\nT_min = 0.0\nT_max = 1e-300\n", "actuators.T_max", ("cannot hover", "m g = 10.79 N")),
        ("[sampling]\nrate = 1000\ndelay = 100\n", "sampling.delay", ("0.1 s", "not shorter than the run (0.05 s)")),
        ("[sampling]\nrate = 10\n", "sampling.rate", ("needs rate > 1 / duration",)),
        ("[actuators]\nT_min = 0.0\nT_max = 5.4\ntau = 1e-9\n", "actuators.tau", ("RK4", "dt = 0.001")),
        ("[sensors]\ncutoff = 1e6\nstd = { z = 0.001 }\n", "sensors.cutoff", ("RK4", "dt = 0.001")),
    ],
)
def test_physically_impossible_conditions(extra, field, words, tmp_path, capsys):
    path = _study(tmp_path, SHORT + "\n" + extra)
    _fails(["simulate", path], capsys, path, field, *words)


def test_rate_checked_against_a_duration_override(tmp_path, capsys):
    path = _study(tmp_path, PAPER.replace("duration = 30.0", "duration = 4.0") + "\n[sampling]\nrate = 0.5\n")
    _fails(["simulate", path, "--duration", "1"], capsys, "--duration 1", "sampling.rate", "not within the run (1 s)")


def test_tuning_conditions_checked_too(tmp_path, capsys):
    path = _study(tmp_path, SHORT.replace("\nT_max = 5.4\n", "\nT_max = 2.0\n"))
    _fails(["simulate", path], capsys, path, "tuning.actuators.T_max", "cannot hover")


@pytest.mark.parametrize(
    "tuning, field, words",
    [
        ('robust = { draws = 2, statistic = "cvar0.0" }', "tuning.robust.statistic", ("0 < A < 1", "cvar0.0")),
        ("weights = { z = 0, phi = 0, theta = 0, psi = 0 }", "tuning.weights", ("all weights are 0",)),
    ],
)
def test_tuning_nonsense(tuning, field, words, tmp_path, capsys):
    own = re.sub(r"\[tuning\.robust\]\n(#.*\n)*draws = \d+\nstatistic = \"mean\"\n", "", SHORT)  # the study's own, replaced
    path = _study(tmp_path, own.replace("holdout = 20", "holdout = 20\n" + tuning))
    _fails(["simulate", path], capsys, path, field, *words)


def test_a_bound_without_a_lower_limit_says_no_inf(tmp_path, capsys):
    path = _study(tmp_path, SHORT.replace("eps = { low = 0.05, high = 10.0, log = true }", 'eps = { low = "a", high = 10.0 }'))
    line = _fails(["simulate", path], capsys, path, "tuning.gains.eps.low", "must be a finite number")
    assert "inf" not in line


class _Clash(NtsmDsc):
    kind = "clash-test"
    state_names = (*NtsmDsc.state_names, "z")


def test_controller_state_named_like_a_plant_state(tmp_path, capsys):
    register_controller(_Clash)
    try:
        path = _study(tmp_path, SHORT.replace('kind = "ntsm-dsc"', 'kind = "clash-test"', 1))
        _fails(["simulate", path], capsys, path, "controller.kind", "clash-test", "state(s) z")
    finally:
        unregister_controller("clash-test")


# -- signals that are not finite on the run name their field and time -------------------------


@pytest.mark.parametrize(
    "old, new, field, when",
    [
        ('z = "2"', 'z = "t**1e300"', "reference.z", "t = 1.0005 s"),
        ('phi = "0.1*sin(0.5*t)"', 'phi = "log(t)"', "reference.phi", "t = 0 s"),
        ('theta = "0.1*sin(0.5*t)"', 'theta = "sqrt(t-2)"', "reference.theta", "t = 0 s"),
        ('phi = "0.1*sin(0.5*t)"', 'phi = "sqrt(t)"', "reference.phi (its time derivative)", "t = 0 s"),
        ('d3 = "0.1*cos(0.2*t)"', 'd3 = "1/(t-1)"', "disturbance.d3", "t = 1 s"),
    ],
)
def test_non_finite_signals(old, new, field, when, tmp_path, capsys):
    path = _study(tmp_path, PAPER.replace("duration = 30.0", "duration = 2.0").replace(old, new, 1))
    _fails(["simulate", path], capsys, path, field, when, "finite")
