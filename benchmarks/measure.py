"""The measurements of ``workbench bench``; each returns a plain dict of numbers.

Times are wall-clock medians of ``repeats`` runs (after one untimed warm-up
where the first call differs: allocations, thread pools).  Nothing here asserts
on a time; the tests only check structure and finiteness.

The shared helpers are in :mod:`benchmarks.measure_common`, the tuning rows in
:mod:`benchmarks.measure_tuning`, the subprocess rows in :mod:`benchmarks.measure_process` and the
exported controller's step in :mod:`benchmarks.measure_export`;
every measurement is importable from here.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
from collections.abc import Callable
from functools import partial

import casadi as ca
import numpy as np

from benchmarks.measure_common import (
    CALIBRATION_ROUNDS,
    CALIBRATION_VALUES,
    calibration,
    environment,
    jit_description,
    machine,
    shortened,
    timed,
)
from benchmarks.measure_export import export_step
from benchmarks.measure_process import (
    CALLGRIND_DURATION_S,
    cli_cold_warm,
    horizon,
    instruction_counts,
    montecarlo_memory,
)
from benchmarks.measure_tuning import TUNED, tuning_experiment, tuning_overhead, tuning_search, tuning_throughput
from benchmarks.reference import numpy_reference
from workbench.analysis.metrics import TrackingMetrics, metrics_from_errors, tracking_errors
from workbench.analysis.montecarlo import MonteCarloRuns, run_montecarlo
from workbench.model.conditions import FlightConditions
from workbench.model.plant import PLANT_SPECS
from workbench.sensitivity.analysis import SensitivityAnalysis
from workbench.sensitivity.gradients import MetricGradients, cost_weights
from workbench.sensitivity.results import COST, reported_slots
from workbench.simulation import compile as jit
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import Study, load_study

__all__ = [
    "CALIBRATION_ROUNDS",
    "CALIBRATION_VALUES",
    "CALLGRIND_DURATION_S",
    "FLIGHT_STUDY",
    "TUNED",
    "calibration",
    "cli_cold_warm",
    "conditions_summary",
    "discretisation",
    "environment",
    "export_step",
    "flight_conditions",
    "gain_slots",
    "gradient",
    "horizon",
    "instruction_counts",
    "jit_description",
    "lanes",
    "machine",
    "montecarlo",
    "montecarlo_memory",
    "numpy_inputs",
    "numpy_rk4",
    "scipy_rk45",
    "shortened",
    "signal_function",
    "simulation",
    "tabulated_signals",
    "timed",
    "tuning_experiment",
    "tuning_overhead",
    "tuning_search",
    "tuning_throughput",
]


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
    return {
        "build_s": build_s,
        "warm_s": warm,
        "samples_s": samples,
        "blocks": [{"name": e.name, "outcome": e.outcome, "seconds": e.seconds, "instructions": e.instructions} for e in events],
    }, exp


# The conditions of the flight-conditions row: those of this study file (all four on).
FLIGHT_STUDY = "flight"  # the shipped study of that name (workbench.resources)


def with_flight(study: Study) -> Study:
    """``study`` under its own flight conditions, else those of the shipped ``flight`` study (rotor limits and lag,
    500 Hz control with a delay, filtered noise, plant draws).

    >>> with_flight(load_study("paper")).conditions.sampling.rate
    500.0
    """
    return dataclasses.replace(study, conditions=study.conditions or load_study(FLIGHT_STUDY).conditions)


def flight_conditions(study: Study, repeats: int) -> dict:
    """The study's simulation with every flight condition on (:func:`with_flight`) against the idealised loop,
    timed alternately in this run (same horizon, same machine state)."""
    flown = with_flight(study)
    conditions = flown.conditions
    assert conditions is not None
    ideal = build_experiment(dataclasses.replace(study, conditions=None))
    first = len(jit.EVENTS)
    t0 = time.perf_counter()
    flight = build_experiment(flown)
    build_s = time.perf_counter() - t0
    events = jit.EVENTS[first:]
    v = cost_weights(study.tuning)  # the tuning cost over METRIC_KEYS
    grads = {name: MetricGradients(TrackingMetrics(e.simulation)).function for name, e in (("ideal", ideal), ("flight", flight))}
    runs = {
        "ideal": lambda: ideal.simulation.run(ideal.x0, ideal.p, ideal.w),
        "flight": lambda: flight.simulation.run(flight.x0, flight.p, flight.w),
        "ideal_gradient": lambda: grads["ideal"](ideal.x0, ideal.p, ideal.w, v),
        "flight_gradient": lambda: grads["flight"](flight.x0, flight.p, flight.w, v),
    }
    samples: dict[str, list[float]] = {k: [] for k in runs}
    for fn in runs.values():
        fn()  # warm-up
    for _ in range(max(3, repeats)):
        for name, fn in runs.items():
            samples[name].append(timed(fn, 1, warmup=False)[0])
    med = {k: statistics.median(v) for k, v in samples.items()}
    return {
        "ideal_s": med["ideal"],
        "flight_s": med["flight"],
        "ratio": med["flight"] / med["ideal"],
        "ideal_gradient_s": med["ideal_gradient"],
        "flight_gradient_s": med["flight_gradient"],
        "gradient_ratio": med["flight_gradient"] / med["ideal_gradient"],
        "build_s": build_s,
        "samples_s": samples,
        "states": flight.model.nx,
        "inputs": list(flight.model.input_names),
        "instructions": [e.instructions for e in events],
        "conditions": conditions_summary(conditions),
    }


def conditions_summary(conditions: FlightConditions) -> str:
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


def tabulated_signals(
    exp: Experiment, duration: float
) -> tuple[Callable[[float], tuple[np.ndarray, np.ndarray]], Callable[[float], np.ndarray]]:
    """References and disturbances tabulated on the RK4 half-step grid ``t = j dt/2``, as callables of ``t``.

    The numpy RK4 then times the closed loop and the integrator only, not the
    evaluation of the study's expressions."""
    dt = exp.simulation.horizon.dt
    n = round(duration / dt) * 2 + 1
    t = np.arange(n) * (dt / 2)
    R, dR, D = (np.asarray(v) for v in signal_function(exp).map(n)(t[None, :], exp.w))

    def index(s: float) -> int:
        return round(s * 2 / dt)

    def reference(s: float) -> tuple[np.ndarray, np.ndarray]:
        j = index(s)
        return R[:, j], dR[:, j]

    def disturbance(s: float) -> np.ndarray:
        return D[:, index(s)]

    return reference, disturbance


def numpy_rk4(exp: Experiment, duration: float, repeats: int) -> dict:
    gains, plant = numpy_inputs(exp)
    reference, disturbance = tabulated_signals(exp, duration)
    dt = exp.simulation.horizon.dt
    out = {}

    def run() -> None:
        out["X"] = numpy_reference().simulate_reference(exp.x0, gains, plant, reference, disturbance, duration, dt)

    seconds, samples = timed(run, repeats, warmup=False)
    ours = exp.simulation.run(exp.x0, exp.p, exp.w).states.T[: out["X"].shape[0]]
    k2 = min(out["X"].shape[0], round(2.0 / dt) + 1)  # the agreement window of the tests (tests/test_agreement_numpy.py)
    diff = np.abs(ours[:k2] - out["X"][:k2]) / np.maximum(1.0, np.abs(out["X"][:k2]))
    full = exp.simulation.horizon.duration
    return {
        "duration_s": duration,
        "seconds": seconds,
        "samples_s": samples,
        "scaled_s": seconds * full / duration,
        "scale": full / duration,
        "max_scaled_state_diff_first_2s": float(diff.max()),
    }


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

    def signals(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        r, dr, d = sig(t, w)
        return np.asarray(r).ravel(), np.asarray(dr).ravel(), np.asarray(d).ravel()

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        state["nfev"] += 1
        state["t"] = max(state["t"], t)
        if time.perf_counter() - t_start > budget_s:
            raise _Budget
        r, dr, d = signals(t)
        return numpy_reference().closed_loop_rhs(t, x, gains, plant, lambda _t: (r, dr), lambda _t: d)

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
    return {
        "duration_s": duration,
        "reached_s": reached,
        "seconds": seconds,
        "nfev": state["nfev"],
        "status": status,
        "scaled_s": seconds * full / reached if reached > 0 else float("inf"),
        "scale": full / reached if reached > 0 else float("inf"),
    }


# ---------------------------------------------------------------------------
# Exact gradient against finite differences
# ---------------------------------------------------------------------------


def gain_slots(exp: Experiment) -> int:
    return sum(spec.size for spec in exp.model.controller.gain_specs)


def reported_gradient(exp: Experiment, repeats: int) -> dict:
    """The cost gradient as ``workbench sensitivity`` reports it (its default method: the exact and the
    linearised estimate from one sweep), its wall and CPU time, against one forward run timed
    alternately with it (the host's speed drifts)."""
    analysis = SensitivityAnalysis(exp)
    slots = reported_slots(exp)
    ms = analysis.metric_sensitivities(slots, cost_only=True)  # warm: loads the code
    wall, cpu, fwd, fwd_cpu = [], [], [], []
    for _ in range(max(repeats, 3)):
        t0, c0 = time.perf_counter(), time.process_time()
        analysis.forward_run()
        fwd.append(time.perf_counter() - t0)
        fwd_cpu.append(time.process_time() - c0)
        ms = analysis.metric_sensitivities(slots, cost_only=True)
        wall.append(ms.cost_gradient_s)
        cpu.append(ms.cost_gradient_cpu_s)
    reported = float(np.mean(np.isfinite(ms.gradients[COST])))
    return {
        "method": analysis.method,
        "widths": list(analysis.reported_widths),
        "reported_s": float(np.median(wall)),
        "reported_cpu_s": float(np.median(cpu)),
        "forward_s": float(np.median(fwd)),
        "forward_runs": float(np.median(np.array(wall) / np.array(fwd))),
        "forward_runs_cpu": float(np.median(np.array(cpu) / np.maximum(np.array(fwd_cpu), 1e-9))),
        "n_gains": len(slots),
        "share_reported": reported,
    }


def gradient(exp: Experiment, repeats: int) -> dict:
    metrics = TrackingMetrics(exp.simulation).function
    forward_s, _ = timed(lambda: metrics(exp.x0, exp.p, exp.w), repeats)
    t0 = time.perf_counter()
    grad = MetricGradients(TrackingMetrics(exp.simulation)).function
    build_s = time.perf_counter() - t0
    v = cost_weights(exp.study.tuning)  # the tuning cost over METRIC_KEYS
    holder = {}

    def run() -> None:
        holder["g"] = np.asarray(grad(exp.x0, exp.p, exp.w, v)).ravel()

    seconds, samples = timed(run, repeats)
    n = gain_slots(exp)
    return {
        "forward_s": forward_s,
        "gradient_build_s": build_s,
        "gradient_s": seconds,
        "samples_s": samples,
        "ratio": seconds / forward_s,
        "n_gains": n,
        "n_parameters": int(exp.p.size),
        "fd_forward_s": (n + 1) * forward_s,
        "fd_central_s": 2 * n * forward_s,
        "gradient_norm": float(np.linalg.norm(holder["g"])),
    }


# ---------------------------------------------------------------------------
# Monte Carlo batch and SIMD lanes
# ---------------------------------------------------------------------------


def montecarlo(study: Study, runs: int, repeats: int) -> dict:
    exp = build_experiment(study, montecarlo=True)
    cores = os.cpu_count() or 1
    out: dict[str, float] = {"runs": runs, "threads": cores}
    for label, threads in (("threads1_s", 1), ("threadsN_s", cores)):
        holder: dict[str, MonteCarloRuns] = {}

        def run(threads: int = threads, holder: dict[str, MonteCarloRuns] = holder) -> None:
            holder["r"] = run_montecarlo(exp, runs, seed=0, threads=threads)

        out[label], _ = timed(run, repeats, warmup=False)
        out[label.replace("_s", "_failed")] = len(holder["r"].failed)
    out["speedup"] = out["threads1_s"] / out["threadsN_s"]
    return out


def lanes(study: Study, runs: int, repeats: int) -> dict:
    """The SIMD lane kernel against the scalar kernel in the same process, on the same draws:
    Monte Carlo rows of ``runs`` runs, runs per second on 1 thread and on every core (the two
    kernels timed alternately), with the CPU model, the ISA and the lane count they ran on, and a
    calibration (the machine's speed right before) so that runs on a busy host can be compared.
    Without a vector ISA (or a lane kernel) the row says so: batches then use the scalar kernel."""
    from workbench.analysis.montecarlo import ROWS, draws, run_seeds
    from workbench.simulation.batch import Batch
    from workbench.simulation.lanes import LaneConfig, cpu_model

    exp = build_experiment(study, montecarlo=True)
    n = exp.model.scenario.w.numel()
    W = np.column_stack([draws(s, n) for s in run_seeds(0, runs)])
    cfg = LaneConfig.from_env()
    cores = os.cpu_count() or 1
    out: dict = {
        "runs": runs,
        "cpu_model": cpu_model(),
        "isa": cfg.isa.name,
        "lanes": cfg.lanes,
        "vector_math": cfg.vector_math,
        "vector_functions": list(cfg.functions),
        "isa_flags": list(cfg.isa.flags),
        "threads": cores,
        "calibration_single_s": calibration(1)["single_s"],
    }
    batches = {"lanes": Batch(exp.simulation, ROWS, lanes=True), "scalar": Batch(exp.simulation, ROWS, lanes=False)}
    if batches["lanes"].lane is None:
        why = "no vector ISA" if cfg.lanes < 2 else "no lane kernel (no compiler, WORKBENCH_LANES < 2 or a failed build)"
        return {"skipped": f"{why}: batches use the scalar kernel", **out}
    for threads in sorted({1, cores}):
        calls = {k: partial(b.evaluate, exp.x0, exp.p, W, threads=threads, use_lanes=k == "lanes") for k, b in batches.items()}
        samples: dict[str, list[float]] = {k: [] for k in calls}
        for call in calls.values():
            call()  # warm-up
        for _ in range(max(1, repeats)):  # alternately: the host's speed drifts
            for k, call in calls.items():
                samples[k].append(timed(call, 1, warmup=False)[0])
        for k, ts in samples.items():
            out[f"{k}_threads{threads}_runs_per_s"] = runs / statistics.median(ts)
        out[f"speedup_threads{threads}"] = out[f"lanes_threads{threads}_runs_per_s"] / out[f"scalar_threads{threads}_runs_per_s"]
    return out


def discretisation(study: Study) -> dict:
    """Where RK4's order is lost, and the remedy: observed order, largest error and cost of the estimate
    with Table 1's grid-mean metrics (before) and trapezoid-rule metrics (after); RK4 on a smooth loop; the
    fraction of steps in which each sign argument switches (why event location is not cheap)."""
    from workbench.analysis import discretisation as disc

    out: dict = {
        "smooth_state_order": disc.smooth_loop_order("state").observed_order,
        "smooth_grid_metric_order": disc.smooth_loop_order("grid").fits["rmse.y"].order,
        "smooth_trapezoid_metric_order": disc.smooth_loop_order("trapezoid").fits["rmse.y"].order,
    }
    exp = build_experiment(study)
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    E = np.asarray(tracking_errors(exp.model.signal_names, tr.signals))
    metric_s = {"grid": timed(lambda: metrics_from_errors(E), 5)[0], "trapezoid": timed(lambda: disc.trapezoid_metrics(tr.t, E), 5)[0]}
    for quadrature in ("grid", "trapezoid"):
        disc.estimate_study(study, quadrature=quadrature)  # compiles the dt/2 and dt/4 steps (cached)
        t0 = time.perf_counter()
        e = disc.estimate_study(study, quadrature=quadrature)
        wall = time.perf_counter() - t0
        worst = max(e.error, key=e.error.__getitem__)
        out[quadrature] = {
            "observed_order": e.observed_order,
            "error": e.error,
            "largest": worst,
            "largest_error": e.error[worst],
            "order": {k: f.order for k, f in e.fits.items()},
            "estimate_s": wall,
            "metric_s": metric_s[quadrature],
            "monotone": sum(f.monotone for f in e.fits.values()),
        }
    out["switching_fraction"] = disc.switching_fraction(exp)
    return out
