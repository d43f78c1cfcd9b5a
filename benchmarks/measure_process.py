"""The rows of ``workbench bench`` measured in other processes: instruction counts under
callgrind, the CLI cold and warm, memory and time against the horizon."""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from workbench.study.schema import load_study

# callgrind on this many steps (instruction counts per step do not depend on the horizon)
CALLGRIND_DURATION_S = 0.05
_CALLGRIND_SCRIPT = """
import dataclasses, sys
from workbench.study.schema import load_study, SimulationSpec
from workbench.study.build import build_experiment
st = load_study(sys.argv[1])
st = dataclasses.replace(st, simulation=SimulationSpec(float(sys.argv[2]), st.simulation.dt))
exp = build_experiment(st)
exp.simulation.run(exp.x0, exp.p, exp.w)
"""


def instruction_counts(study_path: Path, duration: float = CALLGRIND_DURATION_S) -> dict:
    """Instructions per step of the scalar loop (callgrind on the native ``sim``: exact, and
    independent of the host's load) and the share of them in libm.  The lane kernel is not
    counted: valgrind 3.19 does not decode AVX-512."""
    if shutil.which("valgrind") is None:
        return {"skipped": "valgrind is not installed"}
    with tempfile.TemporaryDirectory(prefix="workbench-callgrind-") as folder:
        script, out = Path(folder) / "run.py", Path(folder) / "callgrind.out"
        script.write_text(_CALLGRIND_SCRIPT)
        cmd = [
            "valgrind",
            "--tool=callgrind",
            "--collect-atstart=no",
            "--toggle-collect=sim",
            f"--callgrind-out-file={out}",
            sys.executable,
            str(script),
            str(study_path),
            str(duration),
        ]
        done = subprocess.run(cmd, check=False, capture_output=True, text=True, env=_package_env())
        if done.returncode != 0:
            return {"skipped": f"callgrind failed: {done.stderr.strip()[-200:]}"}
        ann = subprocess.run(["callgrind_annotate", str(out)], check=False, capture_output=True, text=True).stdout
    counts = _callgrind_split(ann)
    steps = round(duration / load_study(study_path).simulation.dt) + 1  # points of the grid: calls of the step
    return {
        "steps": steps,
        "sim_per_step": counts["total"] / steps,
        "sim_libm_share": counts["libm"] / counts["total"] if counts["total"] else 0.0,
    }


def _package_env() -> dict:
    """The environment with this checkout (``workbench`` and ``benchmarks``) importable from any directory."""
    root = str(Path(__file__).resolve().parents[1])
    return dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, (root, os.environ.get("PYTHONPATH")))))


def _callgrind_split(annotation: str) -> dict[str, float]:
    """Total instructions and those in libm/libmvec, from ``callgrind_annotate``'s per-function table."""
    total = libm = 0.0
    for line in annotation.splitlines():
        parts = line.split()
        if not parts or not parts[0].replace(",", "").isdigit():
            continue
        value = float(parts[0].replace(",", ""))
        if "PROGRAM TOTALS" in line:
            total = value
        elif "libm.so" in line or "libmvec.so" in line or "libm-" in line:
            libm += value
    return {"total": total, "libm": libm}


# ---------------------------------------------------------------------------
# Subprocesses: the CLI cold and warm, memory and time against the horizon
# ---------------------------------------------------------------------------


def _cli_env(cache: str, jit_on: bool) -> dict:
    env = dict(os.environ, WORKBENCH_CACHE=cache, WORKBENCH_JIT="1" if jit_on else "0")
    return env


def _run_cli(study_path: Path, env: dict) -> float:
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-m", "workbench", "simulate", str(study_path)], check=False, capture_output=True, text=True, env=env
    )
    seconds = time.perf_counter() - t0
    if done.returncode not in (0, 3):  # 3: diverged, the results are still written
        raise RuntimeError(f"workbench simulate exited with {done.returncode}: {done.stderr.strip()[-300:]}")
    return seconds


def cli_cold_warm(study_path: Path, repeats: int) -> dict:
    cold, warm, vm = [], [], []
    for _ in range(max(1, repeats)):
        with tempfile.TemporaryDirectory(prefix="workbench-bench-cache-") as cache:
            cold.append(_run_cli(study_path, _cli_env(cache, True)))  # empty cache: compiles
            warm.append(_run_cli(study_path, _cli_env(cache, True)))  # filled cache: loads
            vm.append(_run_cli(study_path, _cli_env(cache, False)))
    return {
        "cold_s": statistics.median(cold),
        "warm_s": statistics.median(warm),
        "vm_s": statistics.median(vm),
        "command": f"python -m workbench simulate {study_path}",
    }


def _worker(study_path: Path, duration: float, extra: list[str], label: str) -> dict:
    """The JSON line of ``benchmarks.worker`` on the study (a fresh process: its own peak RSS)."""
    cmd = [sys.executable, "-m", "benchmarks.worker", str(study_path), "--duration", str(duration), *extra]
    done = subprocess.run(cmd, check=False, capture_output=True, text=True, env=_package_env())
    if done.returncode != 0:
        raise RuntimeError(f"bench worker ({label}) failed: {done.stderr.strip()[-300:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def montecarlo_memory(study_path: Path, duration: float, runs: int) -> dict:
    """Peak RSS of a Monte Carlo of ``runs`` runs in a fresh process (a subprocess of a subprocess)."""
    return _worker(study_path, duration, ["--montecarlo", str(runs)], f"Monte Carlo, {runs} runs")


def horizon(study_path: Path, duration: float, repeats: int) -> dict:
    """Time and peak RSS of build, forward and gradient on one horizon (a subprocess of a subprocess)."""
    return _worker(study_path, duration, ["--repeats", str(repeats)], f"T = {duration:g} s")
