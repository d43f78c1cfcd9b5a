"""All measurements of ``workbench bench`` in one run, and their table."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

from benchmarks import measure as m
from benchmarks import measure_certify
from workbench.provenance import versions
from workbench.study.build import build_experiment
from workbench.study.schema import load_study

# Horizons of the numpy and scipy baselines (s): fixed-step RK4 cost is exactly linear
# in the steps, so a shorter run scaled to T is sound; RK45's step count is not, see its note.
NUMPY_DURATION = {False: 10.0, True: 1.0}
SCIPY_DURATION = {False: 2.0, True: 0.2}
SCIPY_BUDGET_S = {False: 60.0, True: 10.0}
HORIZONS = {False: (10.0, 30.0, 100.0), True: (10.0, 30.0)}
SEARCH_TRIALS = {False: 200, True: 40}
# Monte Carlo peak RSS against the number of runs: bounded (signals kept for the figures' runs only)
MC_MEMORY_RUNS = {False: (50, 250), True: (20, 100)}
MC_MEMORY_T = 10.0
# the sections a run may be limited to (``workbench bench --only``); the calibration and the simulation always run
SECTIONS = (
    "flight",
    "numpy",
    "scipy",
    "gradient",
    "montecarlo",
    "lanes",
    "instructions",
    "export",
    "tuning",
    "certify",
    "robust_tune",
    "discretisation",
    "cli",
    "horizon",
)
CERTIFY_DRAWS = 200  # the certification row: tune's default held-out draws  # the 200-trial target; --quick: a first look


def run_bench(
    study_path: Path,
    repeats: int | None = None,
    quick: bool = False,
    horizons: tuple[float, ...] | None = None,
    duration: float | None = None,
    say: Callable[[str], None] = lambda s: None,
    sections: tuple[str, ...] | None = None,
) -> dict:
    """Every measurement; ``duration`` shortens the study (for smoke tests), ``sections`` selects some."""
    repeats = repeats or (1 if quick else 3)
    study = load_study(study_path)
    if duration is not None:
        study = m.shortened(study, duration)
    T = study.simulation.duration
    want = (lambda s: True) if sections is None else (lambda s: s in sections)
    res: dict = {
        "study": study.name,
        "study_path": str(study_path),
        "duration_s": T,
        "dt_s": study.simulation.dt,
        "repeats": repeats,
        "quick": quick,
        "machine": m.machine(),
        "versions": versions(),
        "jit": m.jit_description(),
    }
    t_all = time.perf_counter()

    say("machine calibration")
    res["calibration"] = m.calibration(repeats)
    say("simulation (compiled, then CasADi VM)")
    res["simulation"], exp = m.simulation(study, repeats, jit_enabled=True)
    res["simulation_vm"], exp_vm = m.simulation(study, repeats, jit_enabled=False)
    if want("flight"):
        say("flight conditions on (compiled)")
        res["flight"] = m.flight_conditions(study, repeats)
    if want("numpy"):
        d = min(T, NUMPY_DURATION[quick] if duration is None else T)
        say(f"numpy RK4 ({d:g} s)")
        res["numpy_rk4"] = m.numpy_rk4(exp, d, repeats)
    if want("scipy"):
        d = min(T, SCIPY_DURATION[quick] if duration is None else T)
        say(f"scipy solve_ivp RK45 ({d:g} s)")
        res["scipy_rk45"] = m.scipy_rk45(exp, d, SCIPY_BUDGET_S[quick])
    if want("gradient"):
        say("gradient (compiled, then VM)")
        res["gradient"] = m.gradient(exp, repeats)
        res["gradient_vm"] = m.gradient(exp_vm, repeats)
        say("reported gradient of the cost (workbench sensitivity's default method)")
        res["reported_gradient"] = m.reported_gradient(exp, repeats)
        if want("flight"):
            say("reported gradient of the cost under flight conditions")
            res["reported_gradient_flight"] = m.reported_gradient(build_experiment(m.with_flight(study)), repeats)
    if want("montecarlo"):
        say("Monte Carlo, 50 runs")
        res["montecarlo"] = mc = m.montecarlo(study, 50, repeats)
        for which in ("1", "N"):  # against as many single forward runs of the row "simulation, warm (compiled)"
            mc[f"threads{which}_vs_single_runs"] = mc["runs"] * res["simulation"]["warm_s"] / mc[f"threads{which}_s"]
        runs = MC_MEMORY_RUNS[quick]
        say(f"Monte Carlo peak memory, {' and '.join(map(str, runs))} runs, T = {MC_MEMORY_T:g} s (subprocesses)")
        res["montecarlo_memory"] = [m.montecarlo_memory(study_path, MC_MEMORY_T if duration is None else T, r) for r in runs]
    if want("lanes"):
        say("SIMD lanes against the scalar kernel, 50 runs")
        res["lanes"] = m.lanes(study, 50, repeats)
    if want("instructions"):
        say("instruction counts per step (callgrind)")
        res["instructions"] = m.instruction_counts(study_path)
    if want("export"):
        say("exported controller step: C, its CasADi Function from Python, the numpy law")
        res["export"] = m.export_step(study, quick)
    if want("tuning"):
        say("tuning throughput")
        res["tuning"] = m.tuning_throughput(exp, trials=None, repeats=repeats)
        n = SEARCH_TRIALS[quick] if duration is None else 4
        say(f"tuning search loop, {n} trials on 1 and {os.cpu_count() or 1} workers")
        res["tuning_search"] = m.tuning_search(exp, trials=n)
        say(f"tuning loop overhead (no simulation), {n} trials on 1 and {os.cpu_count() or 1} workers")
        res["tuning_overhead"] = m.tuning_overhead(exp, trials=n)
    if want("certify") and study.tuning is not None and study.tuning.constraints:
        say(f"certify, {CERTIFY_DRAWS} held-out draws, against the draws one at a time")
        res["certification"] = measure_certify.certification(study, CERTIFY_DRAWS)
    if want("robust_tune") and duration is None and study.tuning is not None and not quick:
        say("robust tune of the shipped study as committed (subprocess): a few minutes")
        res["robust_tune"] = measure_certify.robust_tune(study_path)
    if want("discretisation"):
        say("discretisation: observed order, grid-mean vs trapezoid metrics")
        res["discretisation"] = m.discretisation(study)
    if want("cli") and duration is None:
        say("CLI cold / warm (subprocesses)")
        res["cli"] = m.cli_cold_warm(study_path, repeats)
    if want("horizon"):
        res["horizon"] = []
        for h in horizons if horizons is not None else HORIZONS[quick]:
            say(f"time and memory, T = {h:g} s (subprocess)")
            res["horizon"].append(m.horizon(study_path, h, repeats))
    say("machine calibration, again")
    res["calibration_end"] = m.calibration(repeats)  # drift of the machine during the run
    res["wall_s"] = time.perf_counter() - t_all
    return res


def _s(v: float) -> str:
    return f"{v:.3f} s" if v < 10 else f"{v:.1f} s"


def format_table(res: dict) -> str:
    """The results as an aligned text table: measurement, value, comparison, what bounds it."""
    rows: list[tuple[str, str, str]] = []
    if "calibration" in res:
        c = res["calibration"]
        end = res.get("calibration_end", c)
        rows.append(
            (
                "machine calibration (numpy pow, 1 thread)",
                f"{_s(c['single_s'])} / {_s(end['single_s'])}",
                f"at the start / end of the run; {c['cores']} threads at once: x{c['scaling']:.2f} / "
                f"x{end['scaling']:.2f} the work per second (ceiling of every threaded speed-up)",
            )
        )
    sim, vm = res["simulation"], res["simulation_vm"]
    ours = sim["warm_s"]
    rows.append(("simulation, warm (compiled)", _s(ours), f"build {_s(sim['build_s'])}"))
    rows.append(("simulation, warm (CasADi VM)", _s(vm["warm_s"]), f"x{vm['warm_s'] / ours:.1f} ours; build {_s(vm['build_s'])}"))
    if "flight" in res:
        f = res["flight"]
        rows.append(
            (
                f"flight conditions on: {res['duration_s']:g} s simulation",
                _s(f["flight_s"]),
                f"x{f['ratio']:.2f} the idealised loop ({_s(f['ideal_s'])}, timed alternately; target <= x1.5); {f['conditions']}",
            )
        )
        rows.append(
            (
                "flight conditions on: exact gradient of the cost",
                _s(f["flight_gradient_s"]),
                f"x{f['gradient_ratio']:.2f} the idealised loop's ({_s(f['ideal_gradient_s'])}), timed alternately",
            )
        )
    if "numpy_rk4" in res:
        n = res["numpy_rk4"]
        rows.append(
            (
                f"numpy RK4 loop ({n['duration_s']:g} s, x{n['scale']:g})",
                _s(n["scaled_s"]),
                f"x{n['scaled_s'] / ours:.0f} ours; state diff (2 s) {n['max_scaled_state_diff_first_2s']:.1e}",
            )
        )
    if "scipy_rk45" in res:
        s = res["scipy_rk45"]
        rows.append(
            (
                f"solve_ivp RK45 ({s['reached_s']:.3g} s, x{s['scale']:.3g})",
                _s(s["scaled_s"]),
                f"x{s['scaled_s'] / ours:.0f} ours; {s['nfev']} rhs evals; {s['status']}; scaled linearly",
            )
        )
    for key, label in (("gradient", "compiled"), ("gradient_vm", "VM")):
        if key in res:
            g = res[key]
            rows.append((f"forward cost (metrics, {label})", _s(g["forward_s"]), ""))
            rows.append(
                (
                    f"exact gradient, {g['n_parameters']} slots ({label})",
                    _s(g["gradient_s"]),
                    f"= {g['ratio']:.1f} forward runs; build {_s(g['gradient_build_s'])}",
                )
            )
            rows.append(
                (
                    f"finite differences, {g['n_gains']} gains ({label})",
                    f"{_s(g['fd_forward_s'])} / {_s(g['fd_central_s'])}",
                    f"n+1 / 2n forward runs: x{g['fd_forward_s'] / g['gradient_s']:.0f} / "
                    f"x{g['fd_central_s'] / g['gradient_s']:.0f} the gradient",
                )
            )
    for key, label in (("reported_gradient", ""), ("reported_gradient_flight", ", flight conditions")):
        if key not in res:
            continue
        r = res[key]
        widths = "/".join(f"{w:g}" for w in r["widths"])
        rows.append(
            (
                f"reported gradient of the cost{label} ({r['method']}, width {widths})",
                _s(r["reported_s"]),
                f"= {r['forward_runs']:.1f} forward runs ({r['forward_runs_cpu']:.1f} of CPU); {r['share_reported']:.0%}"
                f" of {r['n_gains']} gains reported; central secants of every gain: {2 * r['n_gains']} runs,"
                f" x{2 * r['n_gains'] / r['forward_runs']:.0f}",
            )
        )
    if "montecarlo" in res:
        mc = res["montecarlo"]
        rows.append(
            (
                f"Monte Carlo {mc['runs']} runs, 1 thread",
                _s(mc["threads1_s"]),
                f"x{mc['threads1_vs_single_runs']:.1f} the {mc['runs']} single runs of the warm simulation above "
                "(lanes; draws, requirements, envelope and kept signals included)",
            )
        )
        rows.append(
            (
                f"Monte Carlo {mc['runs']} runs, {mc['threads']} threads",
                _s(mc["threadsN_s"]),
                f"x{mc['threadsN_vs_single_runs']:.1f} the {mc['runs']} single runs; speed-up x{mc['speedup']:.2f} over 1 thread",
            )
        )
    for mm in res.get("montecarlo_memory", []):
        rows.append(
            (
                f"Monte Carlo {mm['runs']} runs, T = {mm['duration_s']:g} s: peak RSS",
                f"{mm['rss_peak_children_mb']:.0f} MB",
                f"estimate {mm['estimate_mb']:.0f} MB + the process ({mm['rss_after_build_mb']:.0f} MB after build)",
            )
        )
    if "lanes" in res:
        ln, n = res["lanes"], res["lanes"]["threads"]
        where = f"{ln['isa']}, {ln['cpu_model']}"
        # the vector library's name only if it had functions for this ISA (glibc before 2.38 has none for NEON)
        math = ln["vector_math"]
        if not ln["vector_functions"] and math != "scalar":
            math = f"scalar libm per lane (no {math} functions)"
        if "skipped" in ln:
            rows.append(("SIMD lanes", "none", f"{ln['skipped']} ({where})"))
        else:
            rows.append(
                (
                    f"SIMD lanes: {ln['isa']}, K = {ln['lanes']}, {math} ({' '.join(ln['isa_flags']) or 'default flags'})",
                    f"{ln['lanes_threads1_runs_per_s']:.1f} / {ln[f'lanes_threads{n}_runs_per_s']:.1f}",
                    f"runs/s on 1 / {n} threads; scalar kernel in the same run {ln['scalar_threads1_runs_per_s']:.1f} / "
                    f"{ln[f'scalar_threads{n}_runs_per_s']:.1f}: x{ln['speedup_threads1']:.2f} / "
                    f"x{ln[f'speedup_threads{n}']:.2f} ({ln['cpu_model']})",
                )
            )
            rows.append(("  calibration before the lane rows", _s(ln["calibration_single_s"]), "numpy pow, 1 thread"))
    if "instructions" in res and "skipped" not in res["instructions"]:
        ic = res["instructions"]
        rows.append(
            (
                "instructions per step, scalar loop",
                f"{ic['sim_per_step']:.0f}",
                f"{100 * ic['sim_libm_share']:.0f} % in libm (callgrind, {ic['steps']} steps)",
            )
        )
    if "export" in res and "skipped" not in res["export"]:
        e = res["export"]
        numpy_part = "" if e["numpy_median_us"] is None else f"; numpy law {e['numpy_median_us']:.0f} µs: x{e['ratio_numpy']:.0f}"
        rows.append(
            (
                f"exported {e['kind']} step at {e['rate_hz']:g} Hz (C, {e['c_calls']:g} calls)",
                f"{e['c_median_us']:.2f} µs",
                f"a call; its CasADi Function from Python {e['casadi_python_median_us']:.0f} µs: x{e['ratio_casadi']:.0f}"
                f"{numpy_part} (median per call; Cortex-M7 estimate {e['m7_estimate_us']:.0f} µs)",
            )
        )
    if "tuning" in res and "skipped" not in res["tuning"]:
        t = res["tuning"]
        rows.append(
            (
                f"tuning, CostModel.evaluate, batches of {t['trials']}",
                f"{t['workers1_trials_per_s']:.2f} / {t['workers2_trials_per_s']:.2f}",
                f"trials/s with 1 / 2 workers; CPU {t.get('workers2_cpu_ms_per_trial', float('nan')):.1f} ms "
                f"a trial on 2 ({t.get('kernel', 'scalar')} kernel"
                + (f", {t['constraints']} constrained requirements in the graph" if t.get("constraints") else "")
                + ")",
            )
        )
    rows += measure_certify.summary_rows(res)
    if "tuning_search" in res and "skipped" not in res["tuning_search"]:
        t = res["tuning_search"]
        workers = t["workers"]
        rows.append(
            (
                f"tuning search loop, {t['trials']} trials ({t['sampler']}, {t['storage']})",
                " / ".join(_s(t[f"workers{w}_s"]) for w in workers),
                " / ".join(f"{t[f'workers{w}_trials_per_s']:.1f}" for w in workers)
                + f" trials/s with {' / '.join(map(str, workers))} worker(s): optuna + storage + cost; the loop's "
                "own thread (sampler + storage) "
                + " / ".join(f"{t[f'workers{w}_loop_cpu_ms']:.1f}" for w in workers)
                + " ms CPU per trial",
            )
        )
    if "tuning_overhead" in res and "skipped" not in res["tuning_overhead"]:
        t = res["tuning_overhead"]
        workers = t["workers"]

        def per_worker(loop: str) -> str:
            return " / ".join(f"{t[f'workers{w}_{loop}_ms']:.1f}" for w in workers)

        rows.append(
            (
                f"tuning loop overhead, {t['trials']} trials ({t['sampler']}, no simulation)",
                f"{per_worker('sqlite')} ms",
                f"per trial with {' / '.join(map(str, workers))} worker(s), SQLite; in memory (sampler + loop) "
                f"{per_worker('memory')} ms; storage-backed ask/tell (the previous loop) "
                f"{per_worker('storage_ask_tell')} ms",
            )
        )
    if "discretisation" in res:
        d = res["discretisation"]
        g, t = d["grid"], d["trapezoid"]
        sw = d["switching_fraction"]
        rows.append(
            (
                "discretisation order, smooth loop (RK4)",
                f"{d['smooth_state_order']:.2f}",
                f"state at T; its grid-mean / trapezoid RMSE: order {d['smooth_grid_metric_order']:.2f} / "
                f"{d['smooth_trapezoid_metric_order']:.2f} (the metric's quadrature)",
            )
        )
        rows.append(
            (
                "discretisation, Table 1 metrics (grid mean)",
                f"{g['observed_order']:.2f}",
                f"largest error {g['largest']} {g['largest_error']:.1e}; estimate (dt/2, dt/4) {_s(g['estimate_s'])}",
            )
        )
        rows.append(
            (
                "discretisation, trapezoid metrics (remedy)",
                f"{t['observed_order']:.2f}" if t["observed_order"] is not None else "n/a",
                f"{t['monotone']}/8 metrics monotone; largest error {t['largest']} {t['largest_error']:.1e} "
                f"(x{g['largest_error'] / t['largest_error']:.0f}"
                f" smaller); metrics {t['metric_s'] * 1e3:.1f} vs {g['metric_s'] * 1e3:.1f} ms; sign switches in "
                f"{min(sw.values()):.0%}-{max(sw.values()):.0%} of steps",
            )
        )
    if "cli" in res:
        c = res["cli"]
        rows.append(("CLI simulate, cold (compile)", _s(c["cold_s"]), "empty cache dir"))
        rows.append(("CLI simulate, warm (cached)", _s(c["warm_s"]), "filled cache dir"))
        rows.append(("CLI simulate, VM (WORKBENCH_JIT=0)", _s(c["vm_s"]), ""))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    lines = [f"{'measurement':<{w[0]}}  {'value':>{w[1]}}  comparison", "-" * (sum(w) + 4)]
    lines += [f"{a:<{w[0]}}  {b:>{w[1]}}  {c}" for a, b, c in rows]
    if res.get("horizon"):
        lines += ["", "T (s)  steps    build    forward  gradient  grad/fwd  peak RSS  RSS after forward", "-" * 80]
        for h in res["horizon"]:
            lines.append(
                f"{h['duration_s']:5g}  {h['steps']:6d}  {_s(h['build_s']):>7}  {_s(h['forward_s']):>8}  "
                f"{_s(h['gradient_s']):>8}  {h['gradient_s'] / h['forward_s']:8.1f}  "
                f"{h['rss_peak_children_mb']:6.0f} MB  {h['rss_after_forward_mb']:6.0f} MB"
            )
    mach, ver, j = res["machine"], res["versions"], res["jit"]
    lines += [
        "",
        f"study {res['study']}: T = {res['duration_s']:g} s, dt = {res['dt_s']:g} s; medians of "
        f"{res['repeats']} run(s); {mach['platform']}, {mach.get('cpu_model', '?')}, {mach['cpu_count']} CPUs, "
        f"vector ISA {mach.get('isa', '?')} (K = {mach.get('lanes', '?')} lanes); "
        f"casadi {ver.get('casadi')}, numpy {ver.get('numpy')}, scipy {ver.get('scipy')}, python {ver.get('python')}",
        f"compiled path: {j['compiler_version'] or 'no compiler'} {' '.join(j['flags'])}, one native loop over "
        f"the generated RK4 step and its derivatives (VM: blocks of {j['vm_block_steps']} steps); "
        f"cache {j['cache_dir']}",
    ]
    return "\n".join(lines)
