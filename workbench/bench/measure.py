"""The measurements of ``workbench bench``; each returns a plain dict of numbers.

Times are wall-clock medians of ``repeats`` runs (after one untimed warm-up
where the first call differs: allocations, thread pools).  Nothing here asserts
on a time; the tests only check structure and finiteness.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.analysis.gradients import MetricGradients, cost_weights
from workbench.analysis.metrics import TrackingMetrics, metrics_from_errors, tracking_errors
from workbench.analysis.montecarlo import MonteCarloResult, run_montecarlo
from workbench.bench import numpy_reference as ref
from workbench.model.plant import PLANT_SPECS
from workbench.simulation import compile as jit
from workbench.simulation import rk4
from workbench.study.build import Experiment, build_experiment
from workbench.study.overrides import with_duration
from workbench.study.schema import Study, load_study


def machine() -> dict:
    return {"platform": platform.platform(), "processor": platform.machine(), "cpu_count": os.cpu_count(),
            "python": sys.version.split()[0]}


# The calibration workload: libm's pow over this many values, this many times (~0.1 s on one
# core: long enough that starting threads does not count; pow/exp/log dominate our step).
CALIBRATION_VALUES = 1_000_000
CALIBRATION_ROUNDS = 25


def calibration(repeats: int) -> dict:
    """How fast this machine is right now, and what a second core adds.

    A fixed CPU-bound workload (numpy ``power`` over CALIBRATION_VALUES values, no
    allocation) timed alone, then on every core at once (threads: numpy releases the
    GIL in its loops), the fastest of several samples each.  ``scaling`` is the ceiling
    of every threaded speed-up below; on machines whose cores share a physical core (or
    a busy host) it is well under the core count.  Rerunning the bench when ``single_s`` differs tells noise from change."""
    import threading

    cores = os.cpu_count() or 1
    x = np.linspace(0.01, 10.0, CALIBRATION_VALUES)
    outs = [np.empty_like(x) for _ in range(cores)]

    def work(k: int = 0) -> None:
        for _ in range(CALIBRATION_ROUNDS):
            np.power(x, 0.6, out=outs[k])

    def parallel() -> None:
        threads = [threading.Thread(target=work, args=(k,)) for k in range(cores)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    # minima of at least 5 samples: the machine's capability, not its momentary load
    single = min(timed(work, max(5, repeats))[1])
    together = min(timed(parallel, max(5, repeats))[1])
    return {"workload": f"numpy.power over {CALIBRATION_VALUES} values x {CALIBRATION_ROUNDS}", "single_s": single,
            "all_cores_s": together, "cores": cores, "scaling": cores * single / together}


def timed(fn: Callable[[], object], repeats: int, warmup: bool = True) -> tuple[float, list[float]]:
    """Median wall time of ``repeats`` calls of ``fn`` (and every sample)."""
    if warmup:
        fn()
    samples = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples), samples


def shortened(study: Study, duration: float) -> Study:
    return with_duration(study, duration)


@contextmanager
def environment(**values: str | None) -> Iterator[None]:
    """Temporarily set (or, with None, remove) environment variables."""
    old = {k: os.environ.get(k) for k in values}
    try:
        for k, v in values.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def jit_description() -> dict:
    cfg = jit.JitConfig.from_env()
    return {"enabled": cfg.enabled, "active": jit.jit_active(cfg), "compiler": cfg.compiler,
            "compiler_version": jit.compiler_identity(cfg.compiler).splitlines()[-1] if cfg.compiler else None,
            "flags": list(cfg.flags), "cache_dir": str(cfg.cache_dir),
            "backend": "native" if jit.jit_active(cfg) else "vm", "vm_block_steps": rk4.BLOCK_STEPS}


# ---------------------------------------------------------------------------
# Our simulation, compiled and on the VM
# ---------------------------------------------------------------------------


def simulation(study: Study, repeats: int, jit_enabled: bool) -> tuple[dict, Experiment]:
    with environment(WORKBENCH_JIT="1" if jit_enabled else "0"):
        first = len(jit.EVENTS)
        t0 = time.perf_counter()
        exp = build_experiment(study)
        build_s = time.perf_counter() - t0
    events = jit.EVENTS[first:]
    warm, samples = timed(lambda: exp.simulation.run(exp.x0, exp.p, exp.w), repeats)
    return {"build_s": build_s, "warm_s": warm, "samples_s": samples,
            "blocks": [{"name": e.name, "outcome": e.outcome, "seconds": e.seconds, "instructions": e.instructions}
                       for e in events]}, exp


# The conditions of the flight-conditions row: those of this study file (all four on).
FLIGHT_STUDY = Path(__file__).resolve().parents[2] / "studies" / "flight.toml"


def flight_conditions(study: Study, repeats: int) -> dict:
    """The study's simulation with every flight condition on against the idealised loop, timed alternately
    in this run (same horizon, same machine state); the conditions are the study's own, else those of
    ``studies/flight.toml`` (rotor limits and lag, 500 Hz control with a delay, filtered noise, plant draws)."""
    conditions = study.conditions or load_study(FLIGHT_STUDY).conditions
    ideal = build_experiment(dataclasses.replace(study, conditions=None))
    first = len(jit.EVENTS)
    t0 = time.perf_counter()
    flight = build_experiment(dataclasses.replace(study, conditions=conditions))
    build_s = time.perf_counter() - t0
    events = jit.EVENTS[first:]
    v = cost_weights(study.tuning)  # the tuning cost over METRIC_KEYS
    grads = {name: MetricGradients(TrackingMetrics(e.simulation)).function for name, e in (("ideal", ideal), ("flight", flight))}
    runs = {"ideal": lambda: ideal.simulation.run(ideal.x0, ideal.p, ideal.w),
            "flight": lambda: flight.simulation.run(flight.x0, flight.p, flight.w),
            "ideal_gradient": lambda: grads["ideal"](ideal.x0, ideal.p, ideal.w, v),
            "flight_gradient": lambda: grads["flight"](flight.x0, flight.p, flight.w, v)}
    samples: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():
        fn()  # warm-up
    for _ in range(max(3, repeats)):
        for name, fn in runs.items():
            samples[name].append(timed(fn, 1, warmup=False)[0])
    med = {k: statistics.median(v) for k, v in samples.items()}
    return {"ideal_s": med["ideal"], "flight_s": med["flight"], "ratio": med["flight"] / med["ideal"],
            "ideal_gradient_s": med["ideal_gradient"], "flight_gradient_s": med["flight_gradient"],
            "gradient_ratio": med["flight_gradient"] / med["ideal_gradient"], "build_s": build_s,
            "samples_s": samples, "states": flight.model.nx, "inputs": list(flight.model.input_names),
            "instructions": [e.instructions for e in events], "conditions": conditions_summary(conditions)}


def conditions_summary(conditions) -> str:
    """One line: which conditions are on, with their main numbers."""
    parts = []
    if conditions.actuators is not None:
        a = conditions.actuators
        parts.append(f"rotors [{a.T_min:g}, {a.T_max:g}] N" + (f", lag {a.tau * 1e3:g} ms" if a.tau else ""))
    if conditions.sampling is not None:
        parts.append(f"{conditions.sampling.rate:g} Hz, delay {conditions.sampling.delay}")
    if conditions.sensors is not None:
        parts.append(f"noise on {len(conditions.sensors.std)} channels")
    if conditions.uncertainty is not None:
        parts.append(f"{len(conditions.uncertainty.spread)} uncertain parameters")
    return "; ".join(parts)


# ---------------------------------------------------------------------------
# Baselines: the numpy closed loop, fixed-step RK4 and scipy's RK45
# ---------------------------------------------------------------------------


def numpy_inputs(exp: Experiment) -> tuple[dict, dict]:
    """``gains`` and ``plant`` dicts of the numpy reference from ``exp.p``."""
    values = exp.model.layout.values(exp.p)
    plant = {s.name: values.pop(s.name) for s in PLANT_SPECS}
    gains = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return gains, plant


def signal_function(exp: Experiment) -> ca.Function:
    """``t -> (reference, reference', disturbance)`` of the study, from its parsed expressions."""
    sc = exp.model.scenario
    return ca.Function("signals", [sc.t, sc.w], [sc.reference, sc.reference_dot, sc.disturbance])


def tabulated_signals(exp: Experiment, duration: float):
    """References and disturbances tabulated on the RK4 half-step grid ``t = j dt/2``, as callables of ``t``.

    The numpy RK4 then times the closed loop and the integrator only, not the
    evaluation of the study's expressions."""
    dt = exp.simulation.horizon.dt
    n = round(duration / dt) * 2 + 1
    t = np.arange(n) * (dt / 2)
    R, dR, D = (np.asarray(v) for v in signal_function(exp).map(n)(t[None, :], exp.w))

    def index(s: float) -> int:
        return round(s * 2 / dt)

    def reference(s: float):
        j = index(s)
        return R[:, j], dR[:, j]

    def disturbance(s: float):
        return D[:, index(s)]

    return reference, disturbance


def numpy_rk4(exp: Experiment, duration: float, repeats: int) -> dict:
    gains, plant = numpy_inputs(exp)
    reference, disturbance = tabulated_signals(exp, duration)
    dt = exp.simulation.horizon.dt
    out = {}

    def run():
        out["X"] = ref.simulate_reference(exp.x0, gains, plant, reference, disturbance, duration, dt)

    seconds, samples = timed(run, repeats, warmup=False)
    ours = exp.simulation.run(exp.x0, exp.p, exp.w).states.T[: out["X"].shape[0]]
    k2 = min(out["X"].shape[0], round(2.0 / dt) + 1)  # the agreement window of the tests (see README)
    diff = np.abs(ours[:k2] - out["X"][:k2]) / np.maximum(1.0, np.abs(out["X"][:k2]))
    full = exp.simulation.horizon.duration
    return {"duration_s": duration, "seconds": seconds, "samples_s": samples, "scaled_s": seconds * full / duration,
            "scale": full / duration, "max_scaled_state_diff_first_2s": float(diff.max())}


class _Budget(Exception):
    pass


def scipy_rk45(exp: Experiment, duration: float, budget_s: float) -> dict:
    """``solve_ivp(RK45)`` with default tolerances on the numpy right-hand side; signals by a CasADi
    function of ``t`` (RK45 asks for arbitrary times).  Stops after ``budget_s`` of wall time."""
    from scipy.integrate import solve_ivp

    gains, plant = numpy_inputs(exp)
    sig = signal_function(exp)
    w = exp.w
    state = {"nfev": 0, "t": 0.0}
    t_start = time.perf_counter()

    def signals(t: float):
        r, dr, d = sig(t, w)
        return np.asarray(r).ravel(), np.asarray(dr).ravel(), np.asarray(d).ravel()

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        state["nfev"] += 1
        state["t"] = max(state["t"], t)
        if time.perf_counter() - t_start > budget_s:
            raise _Budget
        r, dr, d = signals(t)
        return ref.closed_loop_rhs(t, x, gains, plant, lambda _t: (r, dr), lambda _t: d)

    status = "completed"
    try:
        sol = solve_ivp(rhs, (0.0, duration), exp.x0, method="RK45")
        reached = duration
        if not sol.success:
            status = f"failed: {sol.message}"
    except _Budget:
        reached = state["t"]
        status = f"stopped by the {budget_s:g} s budget"
    seconds = time.perf_counter() - t_start
    full = exp.simulation.horizon.duration
    return {"duration_s": duration, "reached_s": reached, "seconds": seconds, "nfev": state["nfev"],
            "status": status, "scaled_s": seconds * full / reached if reached > 0 else float("inf"),
            "scale": full / reached if reached > 0 else float("inf")}


# ---------------------------------------------------------------------------
# Exact gradient against finite differences
# ---------------------------------------------------------------------------


def gain_slots(exp: Experiment) -> int:
    return sum(spec.size for spec in exp.model.controller.gain_specs)


def gradient(exp: Experiment, repeats: int) -> dict:
    metrics = TrackingMetrics(exp.simulation).function
    forward_s, _ = timed(lambda: metrics(exp.x0, exp.p, exp.w), repeats)
    t0 = time.perf_counter()
    grad = MetricGradients(TrackingMetrics(exp.simulation)).function
    build_s = time.perf_counter() - t0
    v = cost_weights(exp.study.tuning)  # the tuning cost over METRIC_KEYS
    holder = {}

    def run():
        holder["g"] = np.asarray(grad(exp.x0, exp.p, exp.w, v)).ravel()

    seconds, samples = timed(run, repeats)
    n = gain_slots(exp)
    return {"forward_s": forward_s, "gradient_build_s": build_s, "gradient_s": seconds, "samples_s": samples,
            "ratio": seconds / forward_s, "n_gains": n, "n_parameters": int(exp.p.size),
            "fd_forward_s": (n + 1) * forward_s, "fd_central_s": 2 * n * forward_s,
            "gradient_norm": float(np.linalg.norm(holder["g"]))}


# ---------------------------------------------------------------------------
# Monte Carlo batch and tuning throughput
# ---------------------------------------------------------------------------


def montecarlo(study: Study, runs: int, repeats: int) -> dict:
    exp = build_experiment(study, montecarlo=True)
    cores = os.cpu_count() or 1
    out: dict[str, float] = {"runs": runs, "threads": cores}
    for label, threads in (("threads1_s", 1), ("threadsN_s", cores)):
        holder: dict[str, MonteCarloResult] = {}

        def run(threads: int = threads, holder: dict[str, MonteCarloResult] = holder) -> None:
            holder["r"] = run_montecarlo(exp, runs, seed=0, threads=threads)

        out[label], _ = timed(run, repeats, warmup=False)
        out[label.replace("_s", "_failed")] = len(holder["r"].failed)
    out["speedup"] = out["threads1_s"] / out["threadsN_s"]
    return out


def lanes(study: Study, runs: int, repeats: int) -> dict:
    """The SIMD lane kernel against the scalar kernel in the same process, on the same draws:
    Monte Carlo rows of ``runs`` runs, runs per second on 1 thread and on every core, with a
    calibration (the machine's speed right before) so that runs on a busy host can be compared."""
    from workbench.analysis.montecarlo import ROWS, draws, run_seeds
    from workbench.simulation.batch import Batch
    from workbench.simulation.lanes import LaneConfig

    exp = build_experiment(study, montecarlo=True)
    n = exp.model.scenario.w.numel()
    W = np.column_stack([draws(s, n) for s in run_seeds(0, runs)])
    cfg = LaneConfig.from_env()
    cores = os.cpu_count() or 1
    out: dict = {"runs": runs, "lanes": cfg.lanes, "vector_math": cfg.vector_math, "isa_flags": list(cfg.isa_flags),
                 "threads": cores, "calibration_single_s": calibration(1)["single_s"]}
    for label, use in (("lanes", True), ("scalar", False)):
        batch = Batch(exp.simulation, ROWS, lanes=use)
        if use and batch.lane is None:
            return {"skipped": "no lane kernel (no compiler, WORKBENCH_LANES < 2 or a failed build)", **out}
        for threads in sorted({1, cores}):
            seconds, _ = timed(partial(batch.evaluate, exp.x0, exp.p, W, threads=threads), repeats)
            out[f"{label}_threads{threads}_runs_per_s"] = runs / seconds
    out["speedup_threads1"] = out["lanes_threads1_runs_per_s"] / out["scalar_threads1_runs_per_s"]
    out[f"speedup_threads{cores}"] = out[f"lanes_threads{cores}_runs_per_s"] / out[f"scalar_threads{cores}_runs_per_s"]
    return out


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
        cmd = ["valgrind", "--tool=callgrind", "--collect-atstart=no", "--toggle-collect=sim",
               f"--callgrind-out-file={out}", sys.executable, str(script), str(study_path), str(duration)]
        done = subprocess.run(cmd, check=False, capture_output=True, text=True, env=_package_env())
        if done.returncode != 0:
            return {"skipped": f"callgrind failed: {done.stderr.strip()[-200:]}"}
        ann = subprocess.run(["callgrind_annotate", str(out)], check=False, capture_output=True, text=True).stdout
    counts = _callgrind_split(ann)
    steps = round(duration / load_study(study_path).simulation.dt) + 1  # points of the grid: calls of the step
    return {"steps": steps, "sim_per_step": counts["total"] / steps,
            "sim_libm_share": counts["libm"] / counts["total"] if counts["total"] else 0.0}


def _package_env() -> dict:
    """The environment with this checkout of ``workbench`` importable from any directory."""
    root = str(Path(__file__).resolve().parents[2])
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


TUNED = ("lambda1", "lambda2", "l1", "eps", "lambda3", "lambda4", "l2", "eps2")


def tuning_experiment(exp: Experiment) -> Experiment:
    """The experiment ``workbench tune`` evaluates: ``exp``'s study with its ``[tuning.<section>]``
    flight conditions (``exp`` itself when there are none)."""
    study = exp.study.for_tuning()
    return exp if study is exp.study else build_experiment(study)


def tuning_throughput(exp: Experiment, trials: int | None, repeats: int, seed: int = 0) -> dict:
    """Trials per second of ``CostModel.evaluate`` on random gain columns (+-10 % on the tuned gains),
    in batches of ``trials`` (default: the study's ``[tuning] batch``, as ``workbench tune`` asks them)."""
    from workbench.tuning.objective import CostModel

    if exp.study.tuning is None:
        return {"skipped": "the study has no [tuning] section"}
    exp = tuning_experiment(exp)
    spec = exp.study.tuning
    assert spec is not None  # Study.for_tuning keeps [tuning]
    trials = spec.batch if trials is None else trials
    cost = CostModel(exp, spec, exp.w[:, None])
    rng = np.random.default_rng(seed)
    P = np.repeat(exp.p[:, None], trials, axis=1)
    for name in TUNED:
        sl = exp.model.layout.slice(name)
        P[sl, :] *= np.exp(rng.uniform(-0.1, 0.1, size=(sl.stop - sl.start, trials)))
    out: dict = {"trials": trials, "constraints": len(spec.constraints)}
    for workers in (1, 2):
        cpu0 = time.process_time()
        seconds, samples = timed(partial(cost.evaluate, P, threads=workers), repeats, warmup=workers == 1)
        cpu = (time.process_time() - cpu0) / (len(samples) + (workers == 1))  # per batch, warm-up included
        out[f"workers{workers}_trials_per_s"] = trials / seconds
        # CPU time (all threads) per trial: what a busy host changes least; 2 / this = trials/s on 2 free cores
        out[f"workers{workers}_cpu_ms_per_trial"] = cpu / trials * 1e3
    out["kernel"] = cost.kernel
    return out


def tuning_search(exp: Experiment, trials: int) -> dict:
    """The real search loop of ``workbench tune`` (optuna's sampler, ask/tell, a SQLite file, the
    batched cost) for ``trials`` trials on 1 and on all workers; once each (the sampler's cost per
    trial grows with the trials already told, so the count matters more than a median).  Also the
    CPU time of the loop's own thread per trial: the sampler and the storage, without the cost,
    which runs in another thread (a number a busy host changes less than the wall time)."""
    import optuna

    from workbench.tuning.objective import CostModel
    from workbench.tuning.optimize import global_search, make_sampler
    from workbench.tuning.space import SearchSpace
    from workbench.tuning.storage import open_storage

    spec = exp.study.tuning
    if spec is None:
        return {"skipped": "the study has no [tuning] section"}
    spec = dataclasses.replace(spec, trials=trials)
    exp = tuning_experiment(exp)
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p,
                              tuple(g.name for g in exp.model.controller.gain_specs))
    cost = CostModel(exp, spec, exp.w[:, None])
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    out: dict = {"trials": trials, "storage": "sqlite", "sampler": spec.sampler,
                 "workers": sorted({1, os.cpu_count() or 1})}
    for workers in out["workers"]:
        with tempfile.TemporaryDirectory(prefix="workbench-bench-tune-") as folder:
            handle = open_storage(f"sqlite:///{folder}/optuna.db")
            try:
                study = optuna.create_study(storage=handle.storage, study_name="bench", sampler=make_sampler(spec))
                t0, cpu0 = time.perf_counter(), time.thread_time()
                global_search(study, cost, space, spec, workers, shared=False)  # SQLite: this process alone
                seconds, cpu = time.perf_counter() - t0, time.thread_time() - cpu0
            finally:
                handle.close()
        out[f"workers{workers}_s"] = seconds
        out[f"workers{workers}_trials_per_s"] = trials / seconds
        out[f"workers{workers}_loop_cpu_ms"] = cpu / trials * 1e3  # this thread: sampler + storage, not the cost
    return out


def tuning_overhead(exp: Experiment, trials: int) -> dict:
    """Milliseconds per trial the search loop costs besides the simulation, on 1 and on all workers:
    ``workbench tune``'s loop with a cost that does not simulate
    (:class:`workbench.bench.optuna_reference.SurrogateCost`) on an in-memory study (the sampler
    and the loop: what bounds it) and on a SQLite file (+ the storage), and the storage-backed
    optuna ask/tell loop (:func:`workbench.bench.optuna_reference.storage_ask_tell`, the loop up
    to issue 15) on a SQLite file.  Same sampler and seed; once each, like ``tuning_search``."""
    import optuna

    from workbench.bench.optuna_reference import SurrogateCost, storage_ask_tell
    from workbench.tuning.optimize import global_search, make_sampler
    from workbench.tuning.space import SearchSpace
    from workbench.tuning.storage import open_storage

    spec = exp.study.tuning
    if spec is None:
        return {"skipped": "the study has no [tuning] section"}
    spec = dataclasses.replace(spec, trials=trials)
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p,
                              tuple(g.name for g in exp.model.controller.gain_specs))
    cost = SurrogateCost(exp.p, spec)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    loops = {"memory": lambda study, w: global_search(study, cost, space, spec, w, shared=False),
             "sqlite": lambda study, w: global_search(study, cost, space, spec, w, shared=False),
             "storage_ask_tell": lambda study, w: storage_ask_tell(study, cost, space, spec, w)}
    out: dict = {"trials": trials, "sampler": spec.sampler, "workers": sorted({1, os.cpu_count() or 1})}
    for workers in out["workers"]:
        for label, loop in loops.items():
            with tempfile.TemporaryDirectory(prefix="workbench-bench-loop-") as folder:
                handle = open_storage(f"sqlite:///{folder}/optuna.db") if label != "memory" else None
                try:
                    study = optuna.create_study(storage=handle.storage if handle else None, study_name="bench",
                                                sampler=make_sampler(spec))
                    t0 = time.perf_counter()
                    loop(study, workers)
                    out[f"workers{workers}_{label}_ms"] = (time.perf_counter() - t0) / trials * 1e3
                finally:
                    if handle is not None:
                        handle.close()
    return out


# ---------------------------------------------------------------------------
# Subprocesses: the CLI cold and warm, memory and time against the horizon
# ---------------------------------------------------------------------------


def _cli_env(cache: str, jit_on: bool) -> dict:
    env = dict(os.environ, WORKBENCH_CACHE=cache, WORKBENCH_JIT="1" if jit_on else "0")
    return env


def _run_cli(study_path: Path, env: dict) -> float:
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "workbench", "simulate", str(study_path)],
                          check=False, capture_output=True, text=True, env=env)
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
    return {"cold_s": statistics.median(cold), "warm_s": statistics.median(warm), "vm_s": statistics.median(vm),
            "command": f"python -m workbench simulate {study_path}"}


def montecarlo_memory(study_path: Path, duration: float, runs: int) -> dict:
    """Peak RSS of a Monte Carlo of ``runs`` runs in a fresh process (a subprocess of a subprocess)."""
    cmd = [sys.executable, "-m", "workbench.bench.worker", str(study_path), "--duration", str(duration),
           "--montecarlo", str(runs)]
    done = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"bench worker (Monte Carlo, {runs} runs) failed: {done.stderr.strip()[-300:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def horizon(study_path: Path, duration: float, repeats: int) -> dict:
    """Time and peak RSS of build, forward and gradient on one horizon (a subprocess of a subprocess)."""
    cmd = [sys.executable, "-m", "workbench.bench.worker", str(study_path), "--duration", str(duration),
           "--repeats", str(repeats)]
    done = subprocess.run(cmd, check=False, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"bench worker (T = {duration:g} s) failed: {done.stderr.strip()[-300:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def discretisation(study: Study) -> dict:
    """Where RK4's order is lost, and two remedies: observed order, largest error and cost of the estimate
    with Table 1's grid-mean metrics (before) and trapezoid-rule metrics (after); the sign terms held over
    each step (trapezoid metrics, so that the trajectory's error shows); RK4 on a smooth loop; the fraction
    of steps in which each sign argument switches (why event location is not cheap)."""
    from workbench.analysis import discretisation as disc

    out: dict = {"smooth_state_order": disc.smooth_loop_order("state").observed_order,
                 "smooth_grid_metric_order": disc.smooth_loop_order("grid").fits["rmse.y"].order,
                 "smooth_trapezoid_metric_order": disc.smooth_loop_order("trapezoid").fits["rmse.y"].order}
    exp = build_experiment(study)
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    E = np.asarray(tracking_errors(exp.model.signal_names, tr.signals))
    metric_s = {"grid": timed(lambda: metrics_from_errors(E), 5)[0],
                "trapezoid": timed(lambda: disc.trapezoid_metrics(tr.t, E), 5)[0]}
    for quadrature in ("grid", "trapezoid"):
        disc.estimate_study(study, quadrature=quadrature)  # compiles the dt/2 and dt/4 steps (cached)
        t0 = time.perf_counter()
        e = disc.estimate_study(study, quadrature=quadrature)
        wall = time.perf_counter() - t0
        worst = max(e.error, key=e.error.__getitem__)
        out[quadrature] = {"observed_order": e.observed_order, "error": e.error, "largest": worst,
                           "largest_error": e.error[worst], "order": {k: f.order for k, f in e.fits.items()},
                           "estimate_s": wall, "metric_s": metric_s[quadrature],
                           "monotone": sum(f.monotone for f in e.fits.values())}
    out["switching_fraction"] = disc.switching_fraction(exp)
    # remedy 2, the sign terms held over each step: its trajectory error, seen through trapezoid metrics
    e = disc.estimate_frozen(study, quadrature="trapezoid")
    worst = max(e.error, key=e.error.__getitem__)
    plain_s = timed(lambda: disc.run_metrics(exp, "trapezoid"), 3)[0]
    frozen_s = timed(lambda: disc.frozen_sign_metrics(study, quadrature="trapezoid"), 1)[0]
    out["frozen_trapezoid"] = {"observed_order": e.observed_order, "error": e.error, "largest": worst,
                               "largest_error": e.error[worst], "order": {k: f.order for k, f in e.fits.items()},
                               "signs": disc.frozen_sign_loop(study, study.simulation.dt).signs,
                               "run_s": frozen_s, "plain_run_s": plain_s,
                               "monotone": sum(f.monotone for f in e.fits.values())}
    return out
