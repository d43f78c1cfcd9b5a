"""Native compilation of the horizon loop: the disk cache, its keys, the VM fallback, derivatives;
the numpy reference's independence; a smoke run of the bench (structure only, never timings)."""

from __future__ import annotations

import argparse
import ast
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import reference_numpy
from conftest import PAPER_STUDY, ROOT, shortened
from needs import needs_compiler

from workbench.analysis.metrics import TrackingMetrics
from workbench.resources import resolve_study
from workbench.sensitivity.gradients import METRIC_KEYS, MetricGradients
from workbench.simulation import compile as jit
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

DURATION = 0.1  # 100 steps: one library to compile
FLAGS = "-O0"  # the fastest compile; the cache logic does not depend on the level

pytestmark = needs_compiler()


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv(jit.ENV_CACHE, str(tmp_path / "cache"))
    monkeypatch.setenv(jit.ENV_JIT, "1")
    monkeypatch.setenv(jit.ENV_CFLAGS, FLAGS)
    monkeypatch.delenv(jit.ENV_CC, raising=False)
    monkeypatch.setattr(jit, "_warned", set())
    return tmp_path / "cache"


def _study(text_change: tuple[str, str] | None = None, write_study=None):
    study = shortened(load_study(PAPER_STUDY), DURATION)
    if text_change is None:
        return study
    text = PAPER_STUDY.read_text()
    assert text_change[0] in text
    return shortened(load_study(write_study(text.replace(*text_change))), DURATION)


def _run(study):
    first = len(jit.EVENTS)
    exp = build_experiment(study)
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    return exp, np.vstack([tr.states, tr.signals]), [e.outcome for e in jit.EVENTS[first:]]


def _libraries(directory, prefix=""):
    return sorted(p.name for p in directory.glob(f"{prefix}*.so")) if directory.exists() else []


def test_cached_and_fresh_compilations_are_bit_identical_and_match_the_vm(cache, tmp_path, monkeypatch):
    _, fresh, outcomes = _run(_study())
    assert outcomes == ["compiled"]
    assert len(_libraries(cache, "step-")) == 1 and len(_libraries(cache, "horizon-")) == 1
    assert {p.suffix for p in cache.iterdir()} == {".so", jit.CHECKSUM_SUFFIX, jit.LOCK_SUFFIX}  # no temporary left behind
    assert not list(cache.glob(".*"))
    _, cached, outcomes = _run(_study())
    assert outcomes == ["cached"]
    assert np.array_equal(fresh, cached)
    monkeypatch.setenv(jit.ENV_CACHE, str(tmp_path / "other"))  # a second, independent compilation
    _, again, outcomes = _run(_study())
    assert outcomes == ["compiled"]
    assert np.array_equal(fresh, again)
    monkeypatch.setenv(jit.ENV_JIT, "0")
    _, vm, outcomes = _run(_study())
    assert outcomes == ["vm"]
    assert np.max(np.abs(fresh - vm) / np.maximum(1.0, np.abs(vm))) <= 1e-12


@pytest.mark.slow
def test_a_changed_model_or_option_misses_the_cache(cache, monkeypatch, write_study):
    _run(_study())
    before = _libraries(cache)
    _, _, outcomes = _run(_study(('phi = "0.1*sin(0.5*t)"', 'phi = "0.1*sin(0.6*t)"'), write_study))
    assert outcomes == ["compiled"]
    after_model = _libraries(cache)
    assert len(after_model) == 4 and set(before) < set(after_model)
    monkeypatch.setenv(jit.ENV_CFLAGS, FLAGS + " -fno-inline")
    _, _, outcomes = _run(_study())
    assert outcomes == ["compiled"]
    assert len(_libraries(cache)) == 6
    monkeypatch.setenv(jit.ENV_CFLAGS, FLAGS)
    _, _, outcomes = _run(_study())
    assert outcomes == ["cached"] and len(_libraries(cache)) == 6


def test_a_new_horizon_reuses_the_step_library(cache, monkeypatch):
    """Only the small driver (horizon length compiled in) is built for a new T; same numbers on the
    common prefix of the grid; the cache directory can move (the driver finds the step by $ORIGIN)."""
    _, short, _ = _run(_study())
    steps = _libraries(cache, "step-")
    _exp, longer, outcomes = _run(shortened(_study(), 2 * DURATION))
    assert outcomes == ["linked"]
    assert _libraries(cache, "step-") == steps and len(_libraries(cache, "horizon-")) == 2
    assert np.array_equal(longer[:, : short.shape[1]], short)
    moved = cache.parent / "moved"
    cache.rename(moved)
    monkeypatch.setenv(jit.ENV_CACHE, str(moved))
    _, again, outcomes = _run(_study())
    assert outcomes == ["cached"] and np.array_equal(again, short)


def test_without_a_compiler_the_vm_is_used_with_one_warning(cache, monkeypatch, capsys):
    monkeypatch.setenv(jit.ENV_JIT, "0")
    _, vm, _ = _run(_study())
    monkeypatch.setenv(jit.ENV_JIT, "1")
    monkeypatch.setattr(jit.shutil, "which", lambda name: None)
    _, out, outcomes = _run(_study())
    assert outcomes == ["fallback"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no C compiler" in err[0]
    assert np.array_equal(out, vm)
    assert _libraries(cache) == []


def test_a_failing_compiler_falls_back_to_the_vm(cache, monkeypatch, capsys):
    monkeypatch.setenv(jit.ENV_CC, "false")  # exists, exits 1
    _, out, outcomes = _run(_study())
    assert outcomes == ["fallback"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "failed" in err[0] and "VM" in err[0]
    assert _libraries(cache) == [] and not list(cache.glob(".*"))  # nothing half-written
    monkeypatch.setenv(jit.ENV_JIT, "0")
    _, vm, _ = _run(_study())
    assert np.array_equal(out, vm)  # the fallback is the VM's simulation


def test_derivatives_of_the_compiled_simulation_are_the_vms(cache, monkeypatch):
    """The native loop's derivatives (CasADi's exact AD of the step, looped in C) equal the VM
    chain's AD of its SX blocks: reverse and forward mode."""
    v = np.array([1.0 if k.startswith("rmse.") else 0.0 for k in METRIC_KEYS])
    grads, jacs = [], []
    for flag in ("1", "0"):
        monkeypatch.setenv(jit.ENV_JIT, flag)
        exp = build_experiment(_study())
        grads.append(np.asarray(MetricGradients(TrackingMetrics(exp.simulation)).function(exp.x0, exp.p, exp.w, v)))
        f = exp.simulation.function
        fwd = f.forward(2)
        seeds = np.zeros((exp.p.size, 2))  # two gains that move the trajectory: the derivatives are not 0
        names = exp.model.layout.slot_names()
        seeds[names.index("eps"), 0], seeds[names.index("c2[theta]"), 1] = 1.0, 1.0
        X, Y = f(exp.x0, exp.p, exp.w)
        dX = fwd(exp.x0, exp.p, exp.w, X, Y, np.zeros((exp.x0.size, 2)), seeds, np.zeros((exp.w.size, 2)))[0]
        jacs.append(np.asarray(dX))
    scale = np.maximum(1.0, np.abs(grads[1]))
    assert np.max(np.abs(grads[0] - grads[1]) / scale) <= 1e-9
    assert np.max(np.abs(jacs[0] - jacs[1]) / np.maximum(1.0, np.abs(jacs[1]))) <= 1e-9
    assert np.max(np.abs(jacs[1][:, : jacs[1].shape[1] // 2])) > 1e-6 and np.max(np.abs(jacs[1][:, jacs[1].shape[1] // 2 :])) > 1e-6


def test_the_numpy_reference_is_independent_and_the_bench_times_that_module():
    """The oracle imports numpy and the standard library only (never ``workbench``), lists every public name,
    and the bench's numpy baseline is this very module (benchmarks/reference.py loads it, not a copy)."""
    from benchmarks.reference import numpy_reference

    tree = ast.parse(Path(reference_numpy.__file__).read_text())
    imported = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"numpy", "__future__", "collections", "dataclasses", "typing", "math"}, imported
    defined = {
        t.id
        for n in tree.body
        if isinstance(n, (ast.Assign, ast.AnnAssign))
        for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
        if isinstance(t, ast.Name)
    }
    defined |= {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
    assert {n for n in defined if not n.startswith("_")} == set(reference_numpy.__all__)
    assert numpy_reference() is reference_numpy


def _finite_numbers(obj):
    if isinstance(obj, dict):
        return all(_finite_numbers(v) for v in obj.values())
    if isinstance(obj, list):
        return all(_finite_numbers(v) for v in obj)
    if isinstance(obj, float):
        return math.isfinite(obj)
    return True


@pytest.mark.slow
def test_bench_smoke_on_a_tiny_horizon(cache):
    import json

    from benchmarks.runner import format_table, run_bench
    from workbench.cli.bench import Bench

    res = run_bench(
        PAPER_STUDY, quick=True, duration=0.05, horizons=(0.05,), sections=("numpy", "scipy", "gradient", "tuning", "horizon", "export")
    )
    for key in (
        "calibration",
        "calibration_end",
        "simulation",
        "simulation_vm",
        "numpy_rk4",
        "scipy_rk45",
        "gradient",
        "gradient_vm",
        "tuning",
        "tuning_search",
        "tuning_overhead",
        "horizon",
        "export",
        "machine",
        "versions",
        "jit",
    ):
        assert key in res, key
    assert res["machine"]["cpu_count"] >= 1 and res["repeats"] == 1
    assert res["numpy_rk4"]["max_scaled_state_diff_first_2s"] <= 1e-9
    assert res["gradient"]["n_gains"] < res["gradient"]["n_parameters"]
    assert res["horizon"][0]["steps"] == 50
    assert res["horizon"][0]["gradient_finite"]
    e = res["export"]
    assert e["kind"] == "ntsm-dsc" and e["c_calls"] == 100_000 and 0 < e["c_median_us"] < e["casadi_python_median_us"]
    assert e["ratio_casadi"] == pytest.approx(e["casadi_python_median_us"] / e["c_median_us"]) and e["numpy_median_us"] > 0
    assert _finite_numbers(res)
    json.dumps(res)
    table = format_table(res)
    assert "exact gradient" in table and "numpy RK4" in table and "tuning search loop" in table
    assert "exported ntsm-dsc step at 500 Hz" in table
    assert res["tuning_search"]["trials"] == 4
    assert "tuning loop overhead" in table and res["tuning_overhead"]["trials"] == 4
    parser = argparse.ArgumentParser()
    Bench().add_arguments(parser)
    args = parser.parse_args(["--quick", "--json", "out.json"])
    assert args.quick and resolve_study(args.study).resolve() == PAPER_STUDY.resolve()


def test_bench_command_runs_the_checkouts_benchmarks_or_says_where_they_are(tmp_path, monkeypatch, capsys):
    import workbench.cli.bench as bench
    from workbench.cli.main import main

    assert Path(bench.benchmarks_runner().__file__).resolve() == ROOT / "benchmarks" / "runner.py"
    monkeypatch.setattr(bench, "BENCHMARKS", tmp_path / "benchmarks")  # an installed package: no benchmarks/ beside it
    assert main(["bench", "--quick"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "benchmarks/ folder" in err and "python -m benchmarks" in err


# ---------------------------------------------------------------------------
# The cache checks what it loads: corrupt entries are rebuilt, never loaded
# ---------------------------------------------------------------------------

# A fresh process: the paper study on DURATION, the sha256 of its states and signals on stdout.
_SIMULATE = f"""
import hashlib, numpy as np
from conftest import PAPER_STUDY, shortened
from workbench.study.build import build_experiment
from workbench.study.schema import load_study
exp = build_experiment(shortened(load_study(PAPER_STUDY), {DURATION}))
tr = exp.simulation.run(exp.x0, exp.p, exp.w)
print(hashlib.sha256(np.ascontiguousarray(np.vstack([tr.states, tr.signals])).tobytes()).hexdigest())
"""


def _simulation(cache: Path) -> subprocess.Popen:
    """A fresh process running ``_SIMULATE`` on ``cache``."""
    environ = {**os.environ, jit.ENV_CACHE: str(cache), jit.ENV_JIT: "1", jit.ENV_CFLAGS: FLAGS}
    environ.pop(jit.ENV_CC, None)
    environ["PYTHONPATH"] = os.pathsep.join([str(ROOT / "tests"), environ.get("PYTHONPATH", "")])
    pipe = subprocess.PIPE
    return subprocess.Popen([sys.executable, "-c", _SIMULATE], env=environ, stdout=pipe, stderr=pipe, text=True, cwd=ROOT)


def _finished(proc: subprocess.Popen) -> tuple[int, str, list[str]]:
    """Exit code, the hash of the numbers and the stderr lines of a :func:`_simulation`."""
    out, err = proc.communicate(timeout=300)
    return proc.returncode, out.strip(), err.strip().splitlines()


def _simulate(cache: Path) -> tuple[int, str, list[str]]:
    return _finished(_simulation(cache))


def _entry(cache: Path, prefix: str) -> Path:
    (path,) = cache.glob(f"{prefix}-*.so")
    return path


def _matches_its_checksum(library: Path) -> bool:
    import hashlib

    recorded = jit.checksum_path(library).read_text().split()
    return recorded == [hashlib.sha256(library.read_bytes()).hexdigest(), library.name]


def _flip_a_bit(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 10] ^= 0x40  # in the code: before checksums, this one segfaulted every later run
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _no_checksum(path: Path) -> None:
    jit.checksum_path(path).unlink()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A cache with the paper study's two libraries, built by a fresh process, and the hash of its numbers."""
    cache = tmp_path_factory.mktemp("built") / "cache"
    rc, numbers, err = _simulate(cache)
    assert rc == 0 and err == [] and len(numbers) == 64
    assert all(_matches_its_checksum(_entry(cache, kind)) for kind in ("step", "horizon"))
    return cache, numbers


@pytest.mark.parametrize(
    ("damage", "why"),
    [(_flip_a_bit, "does not match its checksum"), (_truncate, "is truncated"), (_empty, "is empty"), (_no_checksum, "has no checksum")],
    ids=["bit-flip", "truncated", "empty", "no-checksum"],
)
@pytest.mark.slow
def test_a_damaged_step_library_is_rebuilt_with_one_warning(built, tmp_path, damage, why):
    import shutil

    base, numbers = built
    cache = tmp_path / "cache"
    shutil.copytree(base, cache)
    step = _entry(cache, "step")
    damage(step)
    assert not (step.exists() and jit.checksum_path(step).exists() and _matches_its_checksum(step))
    rc, again, err = _simulate(cache)
    assert rc == 0, err
    assert len(err) == 1 and str(step) in err[0] and why in err[0] and err[0].endswith("rebuilt"), err
    assert again == numbers
    assert _matches_its_checksum(step) and step.read_bytes() == _entry(base, "step").read_bytes()  # the same bytes as the first build
    assert _simulate(cache) == (0, numbers, [])  # repaired: no warning on the next run


def test_a_library_that_fails_to_load_is_rebuilt_once(built, tmp_path):
    """An entry that matches its checksum but does not load (here: not an ELF file at all)."""
    import hashlib
    import shutil

    base, numbers = built
    cache = tmp_path / "cache"
    shutil.copytree(base, cache)
    horizon = _entry(cache, "horizon")
    horizon.write_bytes(b"not a shared library\n")
    jit.checksum_path(horizon).write_text(f"{hashlib.sha256(horizon.read_bytes()).hexdigest()}  {horizon.name}\n")
    rc, again, err = _simulate(cache)
    assert rc == 0 and again == numbers
    assert len(err) == 1 and str(horizon) in err[0] and "failed to load" in err[0] and err[0].endswith("rebuilt"), err
    assert _matches_its_checksum(horizon) and _simulate(cache) == (0, numbers, [])


@pytest.mark.slow
def test_two_processes_repair_one_entry_once(built, tmp_path):
    """Two processes started together on one damaged entry: one rebuilds it (one warning line in all), both
    give the numbers of the first build; a reader never sees a half-written library or checksum."""
    import shutil

    base, numbers = built
    cache = tmp_path / "cache"
    shutil.copytree(base, cache)
    _truncate(_entry(cache, "step"))
    results = [_finished(proc) for proc in [_simulation(cache) for _ in range(2)]]
    assert [(rc, out) for rc, out, _ in results] == [(0, numbers)] * 2, results
    assert sum(len(err) for _, _, err in results) == 1, results
    assert _matches_its_checksum(_entry(cache, "step"))


def test_a_failed_rebuild_falls_back_to_the_vm_with_one_line(cache, monkeypatch, capsys):
    _, compiled, _ = _run(_study())
    _truncate(_entry(cache, "step"))

    def failing(*args, **kwargs):
        raise RuntimeError("cc exited with 1: no space left on device")

    monkeypatch.setattr(jit, "_build", failing)
    _, out, outcomes = _run(_study())
    assert outcomes == ["fallback"]
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is truncated" in err[0] and "rebuilding it failed: cc exited with 1" in err[0] and "VM" in err[0], err
    monkeypatch.setenv(jit.ENV_JIT, "0")
    _, vm, _ = _run(_study())
    assert np.array_equal(out, vm) and np.max(np.abs(compiled - vm) / np.maximum(1.0, np.abs(vm))) <= 1e-12
