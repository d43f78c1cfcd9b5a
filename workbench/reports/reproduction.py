"""``workbench reproduce``: section 4 of the paper, end to end.

Runs the comparison for the printed gains and for the second gain set, the
Monte Carlo study, the filter-gain sweep that explains the difference and the
derivation checks; writes every figure, ``results.json``, ``index.md`` and
``index.html`` into one folder.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from workbench.analysis.comparison import LABELS, compare, compare_record
from workbench.analysis.discretisation import Estimate, estimate_comparison, estimate_montecarlo
from workbench.analysis.filter_sweep import FilterSweep, sweep_filter_gains
from workbench.analysis.flight_check import RUNS as FLIGHT_RUNS
from workbench.analysis.flight_check import GainSetUnderConditions, reproduce_conditions, run_under_conditions
from workbench.analysis.metrics import residual_errors, tracking_errors
from workbench.analysis.montecarlo import MonteCarloResult, check_memory, run_montecarlo
from workbench.analysis.requirements import of_run, values
from workbench.analysis.run import RunResult
from workbench.io import safe_folder
from workbench.model.parameters import scalar
from workbench.reports.plots import PAPER_FIGURES, montecarlo_figures, plot, plot_filter_sweep
from workbench.reports.progress import ProgressBar
from workbench.study.build import build_experiment
from workbench.study.flight import conditions_toml
from workbench.study.overrides import apply_gains_file, with_duration
from workbench.study.paper import is_paper_study
from workbench.study.schema import Study, load_study

# Grid of the filter sweep: two decades either side of the printed (0.2, 0.3).
SWEEP_LAMBDA1 = np.geomspace(0.05, 5.0, 7)
SWEEP_LAMBDA2 = np.geomspace(0.05, 5.0, 7)
SWEPT_GAINS = ("lambda1", "lambda2", "l1")  # the altitude filter (32) and the outer-loop gain
SWEEP_TOLERANCE = 0.05  # m: "converged" if max |e_z| after the transient is below this


@dataclass(frozen=True)
class GainSet:
    label: str
    study: Study
    runs: dict[str, RunResult]
    residuals: dict[str, dict[str, float]]  # kind -> channel -> max |e| after the transient
    discretisation: dict[str, Estimate] = field(default_factory=dict)  # kind -> error estimate of its metrics


@dataclass(frozen=True)
class Reproduction:
    out: Path
    gain_sets: tuple[GainSet, ...]
    montecarlo: dict[str, MonteCarloResult]  # gain-set label -> result
    sweep: FilterSweep | None  # None: the controller has no (lambda1, lambda2) filter
    checks: object | None
    timings: dict[str, float]
    seed: int
    figures: dict[str, list[str]] = field(default_factory=dict)  # section -> relative paths
    montecarlo_discretisation: dict[str, Estimate] = field(default_factory=dict)  # gain-set label -> estimate
    flight: tuple[GainSetUnderConditions, ...] = ()  # the gain sets under flight conditions
    flight_notes: tuple[str, ...] = ()  # why a gain set is missing from them


def tuned_gains_path(study: Study) -> Path:
    """Where ``workbench tune`` (default ``--out``) writes the study's tuned gains."""
    return safe_folder(Path("reports") / "tune", study.name, f"{study.path}: name") / "tuned-gains.toml"


def requirement_values(gs: GainSet) -> dict[str, dict[str, float | None]]:
    """Run key -> every requirement of that run (nominal scenario), the values ``simulate --json`` reports."""
    return {k: values(of_run(r.experiment, r.trajectory.t, r.trajectory)) for k, r in gs.runs.items()}


def _gain_set(label: str, study: Study, out: Path, figures: dict[str, list[str]]) -> GainSet:
    runs = compare(study)
    residuals = {}
    for kind, r in runs.items():
        E = np.asarray(tracking_errors(r.experiment.model.signal_names, r.trajectory.signals))
        residuals[kind] = residual_errors(r.trajectory.t, E)
    labelled = {LABELS.get(k, k): r.trajectory for k, r in runs.items()}
    diverged = {LABELS.get(k, k): r.diverged_at for k, r in runs.items()}
    figures[label] = [str(plot(spec, labelled, out / label, diverged=diverged, paper=is_paper_study(study))
                          .relative_to(out)) for spec in PAPER_FIGURES]
    return GainSet(label=label, study=study, runs=runs, residuals=residuals,
                   discretisation=estimate_comparison(study, runs))


def reproduce(study_path: Path, gains_path: Path | None, out: Path, duration: float | None = None,
              runs: int | None = None, seed: int | None = None, threads: int | None = None,
              with_checks: bool = True, tuned_path: Path | str | None = "default") -> Reproduction:
    """Section 4 end to end; ``tuned_path``: the tuned gains for the flight-conditions section
    (``"default"``: :func:`tuned_gains_path`, skipped with a note when absent; None: skipped)."""
    timings: dict[str, float] = {}
    figures: dict[str, list[str]] = {}
    base = with_duration(load_study(study_path), duration)
    studies = [("printed", base)]
    if gains_path is not None:
        studies.append((safe_folder(out, gains_path.stem, "--gains").name, apply_gains_file(base, gains_path)))

    n_runs = base.montecarlo.runs if runs is None else runs
    mc_seed = base.montecarlo.seed if seed is None else seed
    mc_experiments = {label: build_experiment(study, montecarlo=True) for label, study in studies}
    for exp in mc_experiments.values():  # a Monte Carlo that cannot fit is refused before any run
        check_memory(exp, n_runs, threads)

    sets = []
    for label, study in studies:
        t0 = time.perf_counter()
        sets.append(_gain_set(label, study, out, figures))
        timings[f"compare[{label}]"] = time.perf_counter() - t0

    mc, mc_disc = {}, {}
    for label, study in studies:
        exp = mc_experiments[label]
        t0 = time.perf_counter()
        mc[label] = run_montecarlo(exp, n_runs, mc_seed, threads=threads, progress=ProgressBar(f"montecarlo[{label}]"))
        mc_figures = montecarlo_figures(mc[label], out / label, paper=is_paper_study(base))
        figures[f"montecarlo[{label}]"] = [str(p.relative_to(out)) for p in mc_figures]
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
        values = exp.model.layout.values(exp.p)
        marks = {f"{studies[0][0]} ({scalar(values['lambda1']):g}, {scalar(values['lambda2']):g})":
                 (scalar(values["lambda1"]), scalar(values["lambda2"]))}
        if len(sets) > 1:
            fixed_exp = sets[1].runs[base.controller.kind].experiment
            fixed = fixed_exp.model.layout.values(fixed_exp.p)
            marks[f"{sets[1].label} ({scalar(fixed['lambda1']):g}, {scalar(fixed['lambda2']):g})"] = (
                scalar(fixed["lambda1"]), scalar(fixed["lambda2"]))
        figures["sweep"] = [str(plot_filter_sweep(sweep, marks, out / "filter_sweep.png").relative_to(out))]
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
    flight = run_under_conditions(flying, runs=min(FLIGHT_RUNS, n_runs), seed=mc_seed, threads=threads)
    timings["flight conditions"] = time.perf_counter() - t0

    checks = None
    if with_checks:
        t0 = time.perf_counter()
        checks = run_checks(out)
        timings["checks"] = time.perf_counter() - t0
    return Reproduction(out=out, gain_sets=tuple(sets), montecarlo=mc, sweep=sweep, checks=checks,
                        timings=timings, seed=mc_seed, figures=figures, montecarlo_discretisation=mc_disc,
                        flight=tuple(flight), flight_notes=tuple(notes))


CHECKS_DIR = "checks"  # the derivation checks' report, inside the reproduction's folder
CHECKS_PAGE = f"{CHECKS_DIR}/index.html"


def run_checks(out: Path, study: Path | None = None) -> object | None:
    """The derivation checks (workbench check) on ``study``, written under ``out/checks``; None if unavailable."""
    try:
        from workbench.checks import run_report
    except ImportError:
        return None
    return run_report(out / CHECKS_DIR, study)


def results_record(rep: Reproduction) -> dict:
    """Every number of the report, for results.json; wall times go to :func:`timings_record` instead, so
    that running the reproduction again on the same code rewrites results.json only if a result changed."""
    return {
        "gain_sets": {
            s.label: {**{k: v for k, v in compare_record(s.study, s.runs).items() if k != "timing"},
                      "residual_after_transient": s.residuals, "requirements": requirement_values(s),
                      "discretisation": {k: e.record() for k, e in s.discretisation.items()}}
            for s in rep.gain_sets
        },
        "montecarlo": {
            label: {"runs": len(r.per_run), "seed": rep.seed, "metrics": r.summary(), "failed": r.failed,
                    **({"discretisation": rep.montecarlo_discretisation[label].record()}
                       if label in rep.montecarlo_discretisation else {})}
            for label, r in rep.montecarlo.items()
        },
        "filter_sweep": None if rep.sweep is None else {
            "lambda1": rep.sweep.lambda1.tolist(), "lambda2": rep.sweep.lambda2.tolist(),
            "residual_m": np.where(np.isfinite(rep.sweep.residual), rep.sweep.residual, np.array(None)).tolist(),
            "routh_stable": rep.sweep.stable_linear().tolist(),
            "agreement": rep.sweep.agreement(SWEEP_TOLERANCE), "tolerance_m": SWEEP_TOLERANCE,
        },
        "flight_conditions": {
            "conditions": conditions_toml(reproduce_conditions(rep.gain_sets[0].study)),
            "seed": rep.seed, "notes": list(rep.flight_notes),
            "gain_sets": {g.label: g.record() for g in rep.flight},
        },
    }


TIMINGS_FILE = "timings.json"  # beside the report, not committed (.gitignore): it changes with every run


def timings_record(rep: Reproduction) -> dict:
    """Wall times of every stage and of each controller's build and warm run (``timings.json``)."""
    return {"stages_s": rep.timings,
            "runs": {s.label: {k: {"build_s": r.build_s, "simulate_s": r.simulate_s} for k, r in s.runs.items()}
                     for s in rep.gain_sets}}
