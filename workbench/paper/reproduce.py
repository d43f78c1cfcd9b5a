"""``workbench reproduce``: section 4 of the paper, end to end, run (the report renders it afterwards).

Runs the comparison for the printed gains and for the second gain set, the Monte Carlo study, the
filter-gain sweep that explains the difference, the gain sets under flight conditions and the
derivation checks; returns one :class:`~workbench.paper.reproduction.Reproduction`.  Writes
nothing but the checks' own report (``<out>/checks``); the figures, ``index.md`` and ``index.html``
are :func:`workbench.paper.report.write_report`, the JSON records :mod:`workbench.paper.records`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from workbench.analysis.comparison import compare
from workbench.analysis.discretisation import estimate_comparison, estimate_montecarlo
from workbench.analysis.memory import SHORTER, check_horizon, check_parts, discretisation_memory, simulate_memory
from workbench.analysis.metrics import residual_errors, tracking_errors
from workbench.analysis.montecarlo import memory_needed, run_montecarlo
from workbench.io import safe_folder
from workbench.paper.checks import run_report
from workbench.paper.filter_sweep import sweep_filter_gains
from workbench.paper.flight_conditions import RUNS as FLIGHT_RUNS
from workbench.paper.flight_conditions import run_under_conditions
from workbench.paper.reproduction import GainSet, Reproduction
from workbench.reports.progress import ProgressBar
from workbench.study.build import Experiment, build_experiment
from workbench.study.overrides import apply_gains_file, with_duration
from workbench.study.schema import Study, load_study

# Grid of the filter sweep: two decades either side of the printed (0.2, 0.3).
SWEEP_LAMBDA1 = np.geomspace(0.05, 5.0, 7)
SWEEP_LAMBDA2 = np.geomspace(0.05, 5.0, 7)
SWEPT_GAINS = ("lambda1", "lambda2", "l1")  # the altitude filter (32) and the outer-loop gain
CHECKS_DIR = "checks"  # the derivation checks' report, inside the reproduction's folder


def tuned_gains_path(study: Study) -> Path:
    """Where ``workbench tune`` (default ``--out``) writes the study's tuned gains.

    >>> tuned_gains_path(load_study("paper")).as_posix()
    'reports/tune/paper-4.1/tuned-gains.toml'
    """
    return safe_folder(Path("reports") / "tune", study.name, f"{study.path}: name") / "tuned-gains.toml"


def gain_set(label: str, study: Study) -> GainSet:
    """Both controllers of ``study``, their residuals after the transient and their discretisation errors."""
    runs = compare(study)
    residuals = {}
    for kind, r in runs.items():
        E = np.asarray(tracking_errors(r.experiment.model.signal_names, r.trajectory.signals))
        residuals[kind] = residual_errors(r.trajectory.t, E)
    return GainSet(label=label, study=study, runs=runs, residuals=residuals, discretisation=estimate_comparison(study, runs))


def check_reproduction_memory(experiments: list[Experiment], runs: int, threads: int | None) -> int:
    """Refuse a reproduction that cannot fit, before any run: per gain set its Monte Carlo experiment and
    runs and its two compared runs (at the Monte Carlo model's rows) are kept to the end; the
    discretisation runs at dt/4 and the flight-conditions Monte Carlo (twice the rows) come and go."""
    kept = [memory_needed(e, runs, threads) + 2 * simulate_memory(e) for e in experiments]
    passing = [max(discretisation_memory(e), 2 * memory_needed(e, max(FLIGHT_RUNS, runs), threads)) for e in experiments]
    points = experiments[0].simulation.horizon.steps + 1
    change = "use fewer --runs, " + SHORTER.removeprefix("use ")
    return check_parts("reproduce", kept, passing, f"{len(experiments)} gain sets, {runs} runs of {points} points", change)


def flight_draws(runs: int | None) -> int:
    """The draws of the flight-conditions section: its own default, or at most ``--runs`` when given.

    >>> flight_draws(None), flight_draws(3)
    (500, 3)
    """
    return FLIGHT_RUNS if runs is None else min(FLIGHT_RUNS, runs)


def reproduce(
    study_path: Path,
    gains_path: Path | None,
    out: Path,
    duration: float | None = None,
    runs: int | None = None,
    seed: int | None = None,
    threads: int | None = None,
    with_checks: bool = True,
    tuned_path: Path | str | None = "default",
) -> Reproduction:
    """Section 4 end to end; ``tuned_path``: the tuned gains for the flight-conditions section
    (``"default"``: :func:`tuned_gains_path`, skipped with a note when absent; None: skipped).
    """
    timings: dict[str, float] = {}
    base = with_duration(load_study(study_path), duration)
    studies = [("printed", base)]
    if gains_path is not None:
        studies.append((safe_folder(out, gains_path.stem, "--gains").name, apply_gains_file(base, gains_path)))

    n_runs = base.montecarlo.runs if runs is None else runs
    mc_seed = base.montecarlo.seed if seed is None else seed
    check_horizon(base, "reproduce", experiments=len(studies))
    mc_experiments = {label: build_experiment(study, montecarlo=True) for label, study in studies}
    check_reproduction_memory(list(mc_experiments.values()), n_runs, threads)

    sets = []
    for label, study in studies:
        t0 = time.perf_counter()
        sets.append(gain_set(label, study))
        timings[f"compare[{label}]"] = time.perf_counter() - t0

    mc, mc_disc = {}, {}
    for label, study in studies:
        t0 = time.perf_counter()
        mc[label] = run_montecarlo(mc_experiments[label], n_runs, mc_seed, threads=threads, progress=ProgressBar(f"montecarlo[{label}]"))
        timings[f"montecarlo[{label}]"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        finished = [r["run_seed"] for r in mc[label].per_run if r["metrics"] is not None]
        if finished:
            mc_disc[label] = estimate_montecarlo(study, "controller", mc_seed, finished, threads=threads)
        timings[f"discretisation[montecarlo {label}]"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    exp = build_experiment(base)
    sweep = None
    if set(SWEPT_GAINS) <= set(exp.model.layout.names):  # the paper's filter; other controllers have none
        sweep = sweep_filter_gains(exp, SWEEP_LAMBDA1, SWEEP_LAMBDA2, threads=threads, progress=ProgressBar("sweep"))
        timings["filter sweep"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    flying = dict(studies)
    tuned = tuned_gains_path(base) if tuned_path == "default" else tuned_path
    notes = []
    if tuned is None:
        notes.append("tuned gains: not asked for (--tuned none)")
    elif not Path(tuned).is_file():
        notes.append(f"tuned gains: skipped, {tuned} does not exist (run workbench tune {study_path} first)")
    else:
        flying["tuned"] = apply_gains_file(base, Path(tuned))
    flight = run_under_conditions(flying, runs=flight_draws(runs), seed=mc_seed, threads=threads)
    timings["flight conditions"] = time.perf_counter() - t0

    checks = None
    if with_checks:
        t0 = time.perf_counter()
        checks = run_report(out / CHECKS_DIR)
        timings["checks"] = time.perf_counter() - t0
    return Reproduction(
        out=out,
        gain_sets=tuple(sets),
        montecarlo=mc,
        sweep=sweep,
        checks=checks,
        timings=timings,
        seed=mc_seed,
        montecarlo_discretisation=mc_disc,
        flight=tuple(flight),
        flight_notes=tuple(notes),
        gains_file=None if gains_path is None else str(gains_path),
    )
