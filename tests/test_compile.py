"""Native compilation of the horizon loop: the disk cache, its keys, the VM fallback, derivatives;
the numpy reference's independence; a smoke run of the bench (structure only, never timings)."""

from __future__ import annotations

import argparse
import ast
import math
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
    assert not [p for p in cache.iterdir() if p.suffix != ".so"]  # no temporary left behind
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

    res = run_bench(PAPER_STUDY, quick=True, duration=0.05, horizons=(0.05,), sections=("numpy", "scipy", "gradient", "tuning", "horizon"))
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
    assert _finite_numbers(res)
    json.dumps(res)
    table = format_table(res)
    assert "exact gradient" in table and "numpy RK4" in table and "tuning search loop" in table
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
