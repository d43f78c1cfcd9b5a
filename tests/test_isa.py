"""The lane kernel's vector ISA: chosen per CPU, vectorised on every ISA a compiler here can build for,
recorded in the library and its cache key (a library built for one ISA is never loaded on another),
and the scalar kernel when there is none."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT
from needs import needs_compiler

from workbench.analysis.montecarlo import ROWS, run_draws, run_seeds
from workbench.simulation import lanes as L
from workbench.simulation.batch import Batch
from workbench.simulation.compile import JitConfig, cached_library, checksum_path
from workbench.simulation.lanes import kernel as lane_kernel_module
from workbench.simulation.rk4 import step_function
from workbench.study.build import build_experiment
from workbench.study.schema import parse_study

pytestmark = needs_compiler(jit=True)

HOST = L.LaneConfig.from_env()
needs_lanes = pytest.mark.skipif(HOST.lanes < 2, reason=f"no vector ISA on this CPU ({L.cpu_model()})")
STUDIES = {
    "idealised": PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 0.3"),
    "flight": (PAPER_STUDY.parent / "flight.toml").read_text().replace("duration = 30.0", "duration = 0.3"),
}
# The machine family each ISA belongs to, and the cross compiler that builds for it from another
X86, ARM = ("x86_64", "x86_64-linux-gnu-gcc"), ("aarch64", "aarch64-linux-gnu-gcc")
FAMILY = {"avx512": X86, "avx2": X86, "neon": ARM}


def _experiment(kind: str):
    return build_experiment(parse_study(tomllib.loads(STUDIES[kind])), montecarlo=True)


def _compiler_for(isa: str) -> str | None:
    """A compiler that builds for ``isa`` here: the host's for its own machine family, else a cross compiler on PATH."""
    family, cross = FAMILY[isa]
    host = os.uname().machine.replace("arm64", "aarch64")
    return JitConfig.from_env().compiler if host == family else shutil.which(cross)


def _unvectorised_loops(source: str, compiler: str, flags: tuple[str, ...], tmp_path: Path) -> list[int]:
    """Lines of the ``omp simd`` lane loops of ``source`` that gcc leaves scalar (``-fopt-info-vec``)."""
    c = tmp_path / "lanes.c"
    c.write_text(source)
    cmd = [compiler, "-fPIC", "-c", *flags, "-fopt-info-vec-optimized", str(c), "-o", os.devnull]
    out = subprocess.run(cmd, check=False, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-500:]
    pragmas = [n + 1 for n, line in enumerate(source.splitlines()) if line.strip() == "#pragma omp simd"]
    done = [int(m) for m in re.findall(r"lanes\.c:(\d+):\d+: optimized: loop vectorized", out.stderr)]
    assert pragmas
    return [p for p in pragmas if not any(p < n <= p + 3 for n in done)]  # gcc names the loop or its first statement


@pytest.mark.parametrize("kind", [pytest.param("idealised", marks=pytest.mark.slow), "flight"])  # idealised: 15-40 s a compile
@pytest.mark.parametrize("isa", ["avx512", "avx2", "neon"])
def test_the_step_loop_is_vectorised_on_every_isa(isa, kind, tmp_path):
    """The cause of lanes no faster than the scalar kernel on AVX2: gcc left the step loop scalar (the arithmetic in
    a select's arms may trap under -ftrapping-math, and only AVX-512 has the masked instructions to if-convert it)."""
    compiler = _compiler_for(isa)
    if compiler is None:
        pytest.skip(f"no compiler for {isa} here ({FAMILY[isa][1]})")
    exp = _experiment(kind)
    sim = exp.simulation
    rows = L.selection(exp.model.state_names, exp.model.signal_names, ROWS)
    config = L.LaneConfig(L.ISAS[isa].lanes, "libmvec", L.ISAS[isa])
    step = step_function(exp.model, sim.horizon.dt)
    sources = [L.driver_source(step, sim.horizon.steps, rows, config)]
    if exp.model.nv == 0:
        sources.append(L.adjoint_source(step, sim.horizon.steps, config))
    for source in sources:
        assert _unvectorised_loops(source, compiler, config.flags, tmp_path) == []


@needs_lanes
def test_the_host_library_calls_the_vector_math_of_its_isa():
    """The built library calls the vector variants of its ISA (``_ZGVdN4v_exp`` on AVX2), not libm per lane."""
    exp = _experiment("idealised")
    sim = exp.simulation
    rows = L.selection(exp.model.state_names, exp.model.signal_names, ROWS)
    kernel = L.lane_kernel(step_function(exp.model, sim.horizon.dt), sim.horizon.steps, rows, lanes=HOST)
    assert kernel is not None and kernel.lanes == HOST.isa.lanes
    data = kernel.path.read_bytes()
    assert L.recorded_isa(data) == HOST.isa.name
    if "exp" not in HOST.functions:
        pytest.skip(f"the vector library has no {HOST.isa.name} exp here")
    assert f"_ZGV{HOST.isa.abi}N{HOST.isa.width}v_exp".encode() in data


@needs_lanes
@pytest.mark.parametrize("kind", ["idealised", "flight"])
def test_a_lane_count_that_is_no_multiple_of_the_vector_width(kind):
    """K = width + 1 (a vector and a remainder lane) over a batch that K does not divide, against the scalar kernel."""
    exp = _experiment(kind)
    sim = exp.simulation
    rows = L.selection(exp.model.state_names, exp.model.signal_names, ROWS)
    config = dataclasses.replace(HOST, lanes=HOST.isa.width + 1)
    kernel = L.lane_kernel(step_function(exp.model, sim.horizon.dt), sim.horizon.steps, rows, lanes=config)
    assert kernel is not None
    runs = 2 * config.lanes + 1
    d = run_draws(exp, run_seeds(7, runs))
    V = d.V if exp.model.nv else None
    lane = L.LaneBatch(kernel, sim.horizon.grid)(exp.x0, d.P, d.W, threads=2, V=V)
    scalar = Batch(sim, ROWS, lanes=False).evaluate(exp.x0, d.P, d.W, threads=2, V=V)
    assert np.all(np.isfinite(scalar))
    assert np.all(np.abs(lane - scalar) <= L.AGREEMENT_RTOL * np.maximum(1.0, np.abs(scalar)))


def _small_step() -> ca.Function:
    x, t, w = ca.SX.sym("x", 2), ca.SX.sym("t"), ca.SX.sym("w")
    x_next = ca.vertcat(x[0] + ca.exp(-x[1]) * t, x[1] + w * ca.sin(x[0]))
    return ca.Function("s", [x, t, w], [x_next, x[0] * 2], ["x", "t", "w"], ["x_next", "y"])


SMALL = L.Selection((("x", 0), ("y", 0)))


def _run_small(kernel: L.LaneKernel) -> None:
    """The kernel's chunk against the step evaluated run by run."""
    step, n, K = _small_step(), 4, kernel.lanes
    rng = np.random.default_rng(1)
    x0, ws, T = rng.uniform(size=(K, 2)), rng.uniform(size=(K, 1)), np.linspace(0, 1, n + 1)
    out = np.empty((K, 2, n + 1))
    kernel.chunk([x0, T, ws], out)
    for lane in range(K):
        xk = x0[lane]
        for k in range(n + 1):
            x_next, y = (np.asarray(o).ravel() for o in step(xk, T[k], ws[lane]))
            assert out[lane, :, k] == pytest.approx([xk[0], y[0]], rel=L.AGREEMENT_RTOL)
            xk = x_next


def _retag(library: Path, isa: str) -> None:
    """Change the ISA recorded in ``library`` to ``isa`` (no longer than the recorded name), its checksum to match."""
    data = library.read_bytes()
    old = L.recorded_isa(data)
    assert old is not None and len(isa) <= len(old)
    data = data.replace(f"{L.ISA_RECORD}{old};".encode(), f"{L.ISA_RECORD}{isa};".ljust(len(L.ISA_RECORD) + len(old) + 1, ";").encode())
    tagged = library.with_suffix(".tagged")
    tagged.write_bytes(data)
    os.replace(tagged, library)  # a new file: this process may have the old one mapped
    checksum_path(library).write_text(f"{hashlib.sha256(data).hexdigest()}  {library.name}\n")


@needs_lanes
def test_a_library_recorded_for_another_isa_is_rebuilt_not_loaded(tmp_path, capsys):
    config = JitConfig(True, tmp_path, JitConfig.from_env().compiler)
    kernel = L.lane_kernel(_small_step(), 4, SMALL, config, HOST)
    assert kernel is not None and L.recorded_isa(kernel.path.read_bytes()) == HOST.isa.name
    other = next(n for n in ("neon", "avx2", "none") if n != HOST.isa.name and len(n) <= len(HOST.isa.name))
    _retag(kernel.path, other)
    assert L.recorded_isa(kernel.path.read_bytes()) == other
    again = L.lane_kernel(_small_step(), 4, SMALL, config, HOST)
    assert again is not None and again.path == kernel.path
    assert f"built for ISA {other}" in capsys.readouterr().err  # one warning line: rebuilt
    assert L.recorded_isa(again.path.read_bytes()) == HOST.isa.name
    _run_small(again)


@needs_lanes
def test_a_library_for_an_isa_this_cpu_lacks_is_never_loaded(tmp_path, monkeypatch, capsys):
    """As if this CPU lacked the ISA the library records: it is not loaded (not in this process's maps), and the
    caller gets no lane kernel (one warning line) instead of an illegal instruction."""
    compiler = JitConfig.from_env().compiler
    library = tmp_path / "lanes-built-elsewhere.so"
    source = L.driver_source(_small_step(), 4, SMALL, HOST)
    cached_library(library, lambda: source, JitConfig(True, tmp_path, compiler, HOST.flags), HOST.link)
    monkeypatch.setattr(lane_kernel_module, "host_isas", lambda: ("none",))
    with pytest.raises(L.IsaMismatch, match=f"built for ISA {HOST.isa.name}, this process runs {HOST.isa.name} on none"):
        L.load_lanes(library, HOST)
    maps = Path("/proc/self/maps")
    if maps.exists():
        assert str(library) not in maps.read_text()
    assert L.lane_kernel(_small_step(), 4, SMALL, JitConfig(True, tmp_path, compiler), HOST) is None
    assert f"cannot run lanes built for {HOST.isa.name}; batches use the scalar kernel" in capsys.readouterr().err


def test_no_vector_isa_gives_the_scalar_kernel(monkeypatch):
    monkeypatch.setenv(L.ENV_ISA, "none")
    config = L.LaneConfig.from_env()
    assert (config.isa.name, config.lanes) == ("none", 0)
    monkeypatch.setenv(L.ENV_LANES, "8")  # a lane count does not make a vector ISA
    assert L.LaneConfig.from_env().lanes == 0
    exp = _experiment("idealised")
    batch = Batch(exp.simulation, ROWS)
    assert batch.lane is None and batch.lane_width == 1
    d = run_draws(exp, run_seeds(2, 3))
    got = batch.evaluate(exp.x0, d.P, d.W, threads=2)
    assert np.array_equal(got, Batch(exp.simulation, ROWS, lanes=False).evaluate(exp.x0, d.P, d.W, threads=2))


def test_the_isa_override(monkeypatch, capsys):
    monkeypatch.setenv(L.ENV_ISA, "sse9")
    with pytest.raises(ValueError, match="WORKBENCH_ISA='sse9': expected one of avx512, avx2, neon, none"):
        L.LaneConfig.from_env()
    lacking = next((n for n in ("avx512", "avx2", "neon") if n not in L.host_isas()), None)
    if lacking is not None:  # one this CPU cannot run: the scalar kernel, one warning line
        monkeypatch.setenv(L.ENV_ISA, lacking)
        assert L.LaneConfig.from_env().isa.name == "none"
        assert f"{L.ENV_ISA}={lacking}: this CPU" in capsys.readouterr().err
    if "avx2" in L.host_isas():  # an AVX-512 host builds the AVX2 variant on request (x86-64-v3)
        monkeypatch.setenv(L.ENV_ISA, "AVX2")
        config = L.LaneConfig.from_env()
        assert config.isa.name == "avx2" and "-march=x86-64-v3" in config.flags and config.lanes == L.ISAS["avx2"].lanes


def test_isas_of_the_x86_levels_and_arm():
    """The x86-64 psABI levels (gcc's x86-64-v3 and v4 need these CPU flags) and AArch64's AdvSIMD."""
    v3 = {"avx", "avx2", "fma", "bmi1", "bmi2", "f16c", "abm", "movbe", "sse4_2"}
    v4 = v3 | {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}
    assert L.isas_of("x86_64", frozenset(v4)) == ("avx512", "avx2", "none")
    assert L.isas_of("x86_64", frozenset(v3)) == ("avx2", "none")
    assert L.isas_of("x86_64", frozenset(v3 - {"fma"})) == ("none",)  # AVX2 without FMA is not x86-64-v3
    assert L.isas_of("x86_64", frozenset({"avx512f"} | v3)) == ("avx2", "none")  # AVX-512F alone is not v4
    assert L.isas_of("aarch64", frozenset()) == L.isas_of("arm64", frozenset()) == ("neon", "none")
    assert L.isas_of("riscv64", frozenset({"v"})) == ("none",)


def test_the_documented_benchmark_command_starts_from_the_checkout():
    out = subprocess.run([sys.executable, "-m", "benchmarks", "--help"], check=False, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-500:]
    assert "--quick" in out.stdout


@pytest.mark.slow
def test_the_documented_benchmark_command_in_quick_mode(tmp_path):
    """``python -m benchmarks --quick --json FILE`` from the checkout (docs/performance.md), limited to the
    lane rows (``--only``: the whole quick run takes minutes; its other sections run in-process on a tiny
    horizon in tests/test_compile.py): the table and the JSON say where each number was taken (CPU model,
    ISA, lanes) and the lane kernel's speed-up in the same run."""
    record = tmp_path / "bench.json"
    cmd = [sys.executable, "-m", "benchmarks", "--quick", "--only", "lanes", "--json", str(record)]
    out = subprocess.run(cmd, check=False, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(record.read_text())
    assert res["machine"]["cpu_model"] == L.cpu_model() and res["machine"]["isa"] == HOST.isa.name
    ln = res["lanes"]
    assert (ln["isa"], ln["lanes"], ln["cpu_model"]) == (HOST.isa.name, HOST.lanes, L.cpu_model())
    assert ln["vector_math"] == L.DEFAULT_VECTOR_MATH
    if HOST.lanes >= 2:
        assert ln["speedup_threads1"] > 0 and f"SIMD lanes: {HOST.isa.name}, K = {HOST.lanes}" in out.stdout
        # the row names the vector library only if it has functions for this ISA (none for NEON before glibc 2.38)
        assert ("scalar libm per lane" in out.stdout) == (not ln["vector_functions"])
    else:
        assert "skipped" in ln and "batches use the scalar kernel" in out.stdout
    assert f"vector ISA {HOST.isa.name}" in out.stdout
