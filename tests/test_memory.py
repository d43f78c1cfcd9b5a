"""Memory: every command that allocates per step or per draw refuses, before any work, what cannot fit;
its estimate never undershoots the peak RSS measured in a subprocess."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import PAPER_STUDY, ROOT

from workbench.analysis import memory
from workbench.analysis.montecarlo import memory_needed
from workbench.analysis.requirement_graphs import is_graph
from workbench.analysis.requirements import signals_needed
from workbench.cli.main import main
from workbench.study.build import build_experiment
from workbench.study.overrides import with_duration
from workbench.study.schema import load_study
from workbench.study.tuning_spec import RobustSpec

FLIGHT_STUDY = ROOT / "studies" / "flight.toml"
# Runs the CLI in this interpreter and prints its own peak RSS (KiB) as the last line of stderr: VmHWM, the
# peak of this process's memory map (getrusage's ru_maxrss would also count the parent's, carried over exec).
PEAK = (
    "import sys\n"
    "from workbench.cli.main import main\n"
    "code = main(sys.argv[1:])\n"
    "hwm = [line.split()[1] for line in open('/proc/self/status') if line.startswith('VmHWM:')]\n"
    "print(hwm[0], file=sys.stderr)\n"
    "sys.exit(code)\n"
)


def peak_rss(args: list[str], cwd: Path) -> int:
    """Peak resident bytes of ``workbench ARGS`` in a fresh process."""
    res = subprocess.run([sys.executable, "-c", PEAK, *args], check=False, capture_output=True, text=True, cwd=cwd, timeout=600)
    assert res.returncode == 0, res.stderr
    return int(res.stderr.strip().splitlines()[-1]) * 1024


def tune_study(tmp_path: Path, draws: int, constraints: bool = False, refine: bool = False) -> Path:
    """studies/flight.toml (or paper.toml with its constraints) as a two-trial search over ``draws`` robust
    draws, or with ``refine`` one refinement iteration from the study's gains (run it with --refine-only)."""
    text = (PAPER_STUDY if constraints else FLIGHT_STUDY).read_text()
    text = text.replace("trials = 200", "trials = 2").replace("holdout = 20", "holdout = 0")
    text = re.sub(r"refine_iterations = \d+", "refine_iterations = 1", text) if refine else text.replace("refine = true", "refine = false")
    text = text.replace("[tuning.gains]", f"[tuning.robust]\ndraws = {draws}\n\n[tuning.gains]", 1)
    path = tmp_path / f"tune-{draws}.toml"
    path.write_text(text)
    return path


def estimate(command: str, path: Path, duration: float, count: int = 0) -> int:
    """The command's estimated peak RSS (bytes, the process itself included), as its check computes it."""
    study = with_duration(load_study(path), duration)
    if command == "simulate":
        need = memory.simulate_memory(build_experiment(study))
    elif command == "sensitivity":
        need = memory.sensitivity_memory(build_experiment(study))
    elif command == "montecarlo":
        need = memory_needed(build_experiment(study, montecarlo=True), count)
    elif command == "export":
        need = memory.export_memory(build_experiment(study), verify=count == 1)
    else:  # tune, refine
        tuning = study.for_tuning()
        assert tuning.tuning is not None
        spec = tuning.tuning
        mc = build_experiment(tuning, montecarlo=True)
        read = tuple(c.name for c in spec.constraints if not is_graph(c.name, duration, spec.requirements))
        need = memory.tune_memory(mc, spec, 1, len(signals_needed(read)))
    return need + memory.BASELINE_BYTES


# (command, duration, count): count is the runs of montecarlo, the draws of tune and refine (tune --refine-only),
# 1 for export --verify
SIZES = [
    ("export", 30.0, 0),
    ("simulate", 3.0, 0),
    ("simulate", 30.0, 0),
    ("sensitivity", 3.0, 0),
    ("montecarlo", 30.0, 8),
    ("tune", 3.0, 8),
]
FAST_SIZES = [pytest.param(*c, marks=pytest.mark.slow) if c[0] == "tune" else c for c in SIZES]  # tune: ~6 s
SLOW_SIZES = [
    ("simulate", 300.0, 0),
    ("sensitivity", 30.0, 0),
    ("montecarlo", 30.0, 64),
    ("montecarlo", 300.0, 8),
    ("tune", 30.0, 8),
    ("tune", 3.0, 64),
    ("export", 3.0, 1),
    ("export", 30.0, 1),
    ("export", 100.0, 0),
    ("refine", 10.0, 16),
]


def _measure(command: str, duration: float, count: int, tmp_path: Path) -> tuple[int, int]:
    tuned = command in ("tune", "refine")
    path = tune_study(tmp_path, count, refine=command == "refine") if tuned else FLIGHT_STUDY if command == "export" else PAPER_STUDY
    args = ["tune" if tuned else command, str(path), "--duration", f"{duration:g}"]
    if command == "refine":
        args += ["--refine-only", "--certify-draws", "0"]
    if command == "export":
        args += ["--out", str(tmp_path / "export"), *(["--verify"] if count == 1 else [])]
    if command == "montecarlo":
        args += ["--runs", str(count)]
    if tuned:
        args += ["--out", str(tmp_path / "tune")]
    return estimate(command, path, duration, count), peak_rss(args, tmp_path)


LINUX = pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="the peak is read from /proc (VmHWM)")


@LINUX
@pytest.mark.parametrize(("command", "duration", "count"), FAST_SIZES)
def test_the_estimate_does_not_undershoot_the_measured_peak(command, duration, count, tmp_path):
    need, peak = _measure(command, duration, count, tmp_path)
    assert need >= peak, f"{command} {duration:g} s ({count}): estimate {need / 2**20:.0f} MiB < peak {peak / 2**20:.0f} MiB"


@pytest.mark.slow
@LINUX
@pytest.mark.parametrize(("command", "duration", "count"), SLOW_SIZES)
def test_the_estimate_does_not_undershoot_the_measured_peak_on_longer_runs(command, duration, count, tmp_path):
    need, peak = _measure(command, duration, count, tmp_path)
    assert need >= peak, f"{command} {duration:g} s ({count}): estimate {need / 2**20:.0f} MiB < peak {peak / 2**20:.0f} MiB"
    assert need <= 3 * peak  # an estimate, not a bound that refuses everything


def _no_simulation(monkeypatch):
    from workbench.simulation.batch import Batch
    from workbench.simulation.rk4 import Simulation

    def started(*args, **kwargs):
        raise AssertionError("a simulation was started")

    monkeypatch.setattr(Simulation, "run", started)
    monkeypatch.setattr(Batch, "evaluate", started)


# 180 MiB: above the check before building (174 MiB for two builds of the paper study's 30 001 points),
# below every command's estimate once built (simulate: 245 MiB)
BUILT_BUT_REFUSED = "180"
COMMANDS = {
    "simulate": ["simulate", str(PAPER_STUDY), "--json", "out.json"],
    "compare": ["compare", str(PAPER_STUDY), "--json", "out.json"],
    "sensitivity": ["sensitivity", str(PAPER_STUDY), "--json", "out.json"],
    "montecarlo": ["montecarlo", str(PAPER_STUDY), "--runs", "8", "--json", "out.json"],
    "tune": ["tune", str(PAPER_STUDY), "--out", "out"],
    "reproduce": ["reproduce", "--study", str(PAPER_STUDY), "--out", "out", "--no-checks", "--runs", "8"],
    "export": ["export", str(FLIGHT_STUDY), "--verify", "--out", "out"],
}


@pytest.mark.parametrize("limit", ["1", BUILT_BUT_REFUSED])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_refuses_what_cannot_fit_before_any_run(command, limit, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(memory.MEMORY_ENV, limit)
    _no_simulation(monkeypatch)
    code = main(COMMANDS[command])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"workbench: {command}: ") or f" {command}: " in err[0], err
    bound = "at least" if limit == "1" else "about"  # before building: a lower bound
    assert f"need {bound} " in err[0] and f"{int(limit)} MiB available" in err[0] and "; use " in err[0], err
    assert not (tmp_path / "out.json").exists() and not (tmp_path / "out").exists()


def test_a_nanosecond_step_is_refused_at_once(tmp_path):
    text = PAPER_STUDY.read_text().replace("dt = 0.001", "dt = 1e-9", 1)
    path = tmp_path / "nano.toml"
    path.write_text(text)
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-m", "workbench", "simulate", str(path)], check=False, capture_output=True, text=True, cwd=tmp_path, timeout=60
    )
    took = time.perf_counter() - t0
    err = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(err) == 1, res.stderr
    assert "simulate: 30000000001 points need at least" in err[0] and "a larger dt" in err[0]
    assert took < 10.0


def test_ten_thousand_robust_draws_are_refused_before_any_trial(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv(memory.MEMORY_ENV, "16384")
    _no_simulation(monkeypatch)
    code = main(["tune", str(tune_study(tmp_path, 10_000)), "--out", "out"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "tune: 10000 draws x batch 16 of 30001 points need about" in err[0] and "fewer [tuning.robust] draws" in err[0]


def test_the_robust_draws_dominate_the_tune_estimate_as_their_arrays_do():
    study = load_study(FLIGHT_STUDY).for_tuning()
    assert study.tuning is not None
    mc = build_experiment(with_duration(study, 1.0), montecarlo=True)
    spec = dataclasses.replace(study.tuning, robust=RobustSpec(draws=1000, statistic="mean"))
    points = 1001
    column = mc.model.scenario.w.numel() + len(mc.model.layout.names) + mc.model.nv * points
    draws = 1000 * column * memory.FLOAT_BYTES  # the stacked draw columns, numpy's size of them
    assert memory.tune_memory(mc, spec, 1) >= (1 + spec.batch) * draws  # the draws and one batch's tiled copy


def test_the_environment_overrides_the_available_memory_and_is_checked(monkeypatch):
    monkeypatch.setenv(memory.MEMORY_ENV, "512")
    assert memory.available_memory() == 512 * 2**20
    monkeypatch.setenv(memory.MEMORY_ENV, "lots")
    with pytest.raises(ValueError, match="WORKBENCH_MEMORY_MB='lots': must be a whole number of MiB"):
        memory.available_memory()
