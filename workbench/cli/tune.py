"""``workbench tune STUDY``: optuna search under the paper's constraints, then gradient refinement."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Literal

import numpy as np
import optuna

from workbench.analysis.montecarlo import run_draws, run_seeds
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, add_seed, count, trials, with_duration
from workbench.errors import InputError
from workbench.io import atomic_write_bytes, atomic_write_json, safe_folder
from workbench.provenance import provenance
from workbench.reports.document import to_html, to_markdown
from workbench.reports.progress import ProgressBar
from workbench.study.build import Experiment, build_experiment
from workbench.study.flight import conditions_toml
from workbench.study.schema import Study, StudyError
from workbench.study.tuning_spec import MAX_REFINE_STARTS, Constraint, TuningSpec, TuningSpecError
from workbench.tuning.constraints import stored_violations
from workbench.tuning.objective import CostModel
from workbench.tuning.optimize import TuneOutcome, check_sampler, make_sampler, tune
from workbench.tuning.report import (
    bound_warnings,
    build_tune_document,
    gains_fragment,
    history_figure,
    holdout_metrics,
    importances,
    mean_metrics,
    metrics_of,
    pareto_figure,
    requirements_before_after,
)
from workbench.tuning.space import SearchSpace
from workbench.tuning.storage import fail_stale, open_storage

DEFAULT_REPORTS = Path("reports/tune")


def default_storage(out: Path) -> str:
    return f"sqlite:///{(out / 'optuna.db').as_posix()}"


class Tune:
    name = "tune"
    help = "tune the gains of [tuning.gains] with optuna (TPE/CMA-ES/NSGA-II) and exact-gradient refinement"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file with a [tuning] section")
        parser.add_argument("--trials", type=trials, default=None,
                            help="total search trials, 0: refinement only (default: [tuning] trials)")
        parser.add_argument("--storage", default=None, help="optuna storage URL (default: SQLite in the report folder)")
        parser.add_argument("--study-name", default=None, help="optuna study name (default: the study's name)")
        parser.add_argument("--workers", type=count, default=1, help="trials evaluated together, one thread each")
        add_seed(parser, "sampler seed (default: [tuning] seed)")
        parser.add_argument("--out", type=Path, default=None, help="report folder (default reports/tune/NAME)")
        add_duration(parser)
        parser.add_argument("--json", type=Path, metavar="FILE", help="best value, best gains, trials by state, wall time")
        parser.add_argument("--refine-only", action="store_true",
                            help="no search: refine from the study's own gains (same as --trials 0)")
        parser.add_argument("--multistart", type=count, default=None, metavar="K",
                            help="refinement starts (default: [tuning] refine_starts)")
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        return self.execute(load_with_gains(args), args)

    def execute(self, study: Study, args: argparse.Namespace) -> int:
        """The command on a loaded study (the Python API calls this: ``Study.tune``)."""
        if study.tuning is None:
            raise StudyError(study.path, "tuning", "missing section [tuning] (see README: Tuning)")
        if args.multistart is not None and not 1 <= args.multistart <= MAX_REFINE_STARTS:
            raise InputError(f"--multistart must be in [1, {MAX_REFINE_STARTS}], got {args.multistart}")
        n_trials = 0 if args.refine_only else args.trials
        spec = dataclasses.replace(
            study.tuning,
            trials=study.tuning.trials if n_trials is None else n_trials,
            seed=study.tuning.seed if args.seed is None else args.seed,
            refine_starts=study.tuning.refine_starts if args.multistart is None else args.multistart,
        )
        if spec.trials == 0 and (not spec.refine or spec.refine_iterations == 0):
            raise InputError("--refine-only / trials = 0 needs refine = true and refine_iterations >= 1")
        study = with_duration(study, args.duration)
        study = study.for_tuning()  # [tuning.actuators] ... over the study's conditions: tune only
        name = args.study_name or study.name
        out = args.out or safe_folder(DEFAULT_REPORTS, name, "--study-name" if args.study_name else f"{study.path}: name")
        out.mkdir(parents=True, exist_ok=True)
        storage = args.storage or default_storage(out)

        nominal = build_experiment(study)
        try:
            space = SearchSpace.build(spec.gains, nominal.model.layout, nominal.p,
                                      tuple(s.name for s in nominal.model.controller.gain_specs))
            check_sampler(spec, space.distributions())
        except TuningSpecError as exc:
            raise StudyError(study.path, exc.field, exc.rule) from None
        mc = build_experiment(study, montecarlo=True)
        try:
            if spec.robust is not None:  # K runs seeded from the tuning seed: disturbances, plants, noise
                cost = CostModel.from_runs(mc, spec, run_draws(mc, run_seeds(spec.seed, spec.robust.draws)))
            else:
                cost = CostModel(nominal, spec, nominal.w[:, None])
        except TuningSpecError as exc:
            raise StudyError(study.path, exc.field, exc.rule) from None
        check_defined(study, cost, space)

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        directions: list[Literal["minimize"]] = ["minimize", "minimize"] if spec.multi_objective else ["minimize"]
        handle = open_storage(storage)
        try:
            ostudy = optuna.create_study(storage=handle.storage, study_name=name, load_if_exists=True,
                                         directions=directions, sampler=make_sampler(spec))
            stale = fail_stale(ostudy, handle)
            if stale:
                print(f"failed {stale} stale trial(s) of a worker that died (reason recorded)")
            ostudy.set_user_attr("study_sha256", study.sha256)
            same_constraints(ostudy, spec, name)
            outcome = tune(ostudy, cost, space, spec, args.workers, progress=ProgressBar("tune"), shared=handle.shared)
            self._write(args, study, spec, name, out, storage, nominal, mc, space, ostudy, outcome, cost)
        finally:
            handle.close()
        if outcome.interrupted:
            print("interrupted: every finished trial is saved; run the same command again to continue")
            return 130
        if outcome.best_params is None:
            print(no_feasible_message(ostudy, spec))
            return 4
        return 0

    def _write(self, args: argparse.Namespace, study: Study, spec: TuningSpec, name: str, out: Path, storage: str,
               nominal: Experiment, mc: Experiment, space: SearchSpace, ostudy: optuna.Study,
               outcome: TuneOutcome, cost: CostModel) -> None:
        """Tuned-gains fragment, before/after metrics, report and JSON, from whatever the study holds."""

        p_best = None if outcome.best_params is None else space.to_p(outcome.best_params)
        figures = [history_figure(ostudy, out / "history.png").name]
        if spec.multi_objective:
            figures.append(pareto_figure(ostudy, out / "pareto.png").name)
        before_after: dict[str, dict] = {}
        if p_best is not None:
            fragment = gains_fragment(space, p_best, f"tuned by workbench tune on {study.path} (optuna study {name!r}, "
                                                     f"storage {storage}); best cost {outcome.best_value:.6g}")
            atomic_write_bytes(out / "tuned-gains.toml", fragment.encode())
            both = np.column_stack([space.p0, p_best])
            nominal_rows = [metrics_of(nominal, both[:, i], nominal.w[:, None])[0] for i in range(2)]
            before_after["nominal"] = dict(zip(("start", "tuned"), nominal_rows))
            if spec.holdout:
                before_after[f"held-out draws ({spec.holdout})"] = {
                    label: mean_metrics(holdout_metrics(mc, both[:, i], spec.seed, spec.holdout))
                    for i, label in enumerate(("start", "tuned"))}
        reqs = None if p_best is None else requirements_before_after(
            nominal, cost, spec, {"start": space.p0, "tuned": p_best})
        conditions = None if study.conditions is None else conditions_toml(study.conditions)
        doc = build_tune_document(name, outcome, space, p_best, before_after, figures, importances(ostudy), reqs,
                                  conditions)
        atomic_write_bytes(out / "index.md", to_markdown(doc).encode())
        atomic_write_bytes(out / "index.html", to_html(doc).encode())

        best_gains = None if p_best is None else {
            n: float(v) for n, v in zip(space.layout.slot_names(), p_best) if n.partition("[")[0] in
            {d.param.split("/")[0].partition("[")[0] for d in space.dims}}
        record = {"study": study.name, "optuna_study": name, "storage": storage,
                  "best_value": outcome.best_value, "start_value": outcome.start_value, "best_gains": best_gains,
                  "trials": outcome.counts(), "refine": outcome.refine, "wall_s": outcome.wall_s,
                  "interrupted": outcome.interrupted, "search_trials_this_worker": outcome.search_trials_run,
                  "before_after": before_after, "requirements": reqs, "conditions": conditions,
                  "constraints": [dataclasses.asdict(c) for c in spec.constraints], "provenance": provenance(study.sha256, seed=spec.seed)}
        atomic_write_json(out / "result.json", record)
        if args.json is not None:
            atomic_write_json(args.json, record)
        print(f"optuna study {name!r} on {storage}: trials {outcome.counts()}")
        print(f"cost: start {outcome.start_value}, best {outcome.best_value} ({outcome.wall_s:.1f} s)")
        if outcome.refine:
            r = outcome.refine
            print(f"refinement ({r.get('method', 'L-BFGS-B')}, {r.get('from', 'best trial')}, "
                  f"{len(r.get('starts', [])) or 1} start(s)): {_value(r['start_value'])} -> {_value(r['end_value'])} "
                  f"unsmoothed, in {r['evaluations']} evaluations; {r.get('message', '')}")
        if reqs and spec.constraints:
            for c in spec.constraints:
                r = reqs[c.name]
                print(f"requirement {c.name} {c.describe()}: start {_value(r['start'])} "
                      f"({'pass' if r['start_pass'] else 'FAIL'}), tuned {_value(r['tuned'])} "
                      f"({'pass' if r['tuned_pass'] else 'FAIL'})")
        for warning in bound_warnings(space, outcome.best_params):
            print(f"warning: {warning}")
        if p_best is not None:
            print(f"tuned gains: {out / 'tuned-gains.toml'} (use with --gains); report: {out / 'index.html'}")
        else:
            print(f"report: {out / 'index.html'}")


def _value(v: float | None) -> str:
    return "undefined" if v is None else f"{v:.4g}"


# Reasons for which a requirement is undefined whatever the gains (the study's reference or horizon).
STRUCTURAL = ("not a set-point", "no step", "after the end of the run")


def check_defined(study: Study, cost: CostModel, space: SearchSpace) -> None:
    """A constraint on a requirement the study cannot define (overshoot of a moving reference) is
    bad input: exit 2 naming the field, before any trial runs."""
    if not cost.spec.constraints:
        return
    ev = cost.evaluate(space.p0[:, None])[0]
    for name, why in ev.notes.items():
        if any(s in why for s in STRUCTURAL):
            raise StudyError(study.path, f'tuning.constraints."{name}"', f"undefined on this study: {why}")


def same_constraints(ostudy: optuna.Study, spec: TuningSpec, name: str) -> None:
    """Trials told under other constraints would carry a stale feasibility: refuse to continue them."""
    mine = [dataclasses.asdict(c) for c in spec.constraints]
    theirs = ostudy.user_attrs.get("constraints", [])
    if ostudy.trials and theirs != mine:
        text = ", ".join(f"{c['name']} {Constraint(**c).describe()}" for c in theirs) or "none"
        raise InputError(f"optuna study {name!r} was tuned under other [tuning.constraints] ({text}); "
                         "use another --study-name or --out")
    ostudy.set_user_attr("constraints", mine)


def no_feasible_message(ostudy: optuna.Study, spec: TuningSpec) -> str:
    """One line: why there is no result (no completed trial, or none meets the constraints)."""
    done = [t for t in ostudy.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    if not spec.constraints or not done:
        return f"no completed trial ({len(ostudy.trials)} trials, all failed): no tuned gains"
    broken = {c.name: sum(1 for t in done if stored_violations(t)[i] > 0) for i, c in enumerate(spec.constraints)}
    worst = ", ".join(f"{n} {c.describe()} broken by {broken[n]}" for c in spec.constraints
                      for n in (c.name,) if broken[n])
    return (f"no feasible trial: none of {len(done)} completed trials meets every constraint ({worst} of "
            f"{len(done)}); loosen [tuning.constraints] or widen [tuning.gains]")
