"""``workbench tune STUDY``: optuna search under the paper's constraints, then gradient refinement."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import optuna

from workbench.analysis.montecarlo import draws, run_seeds
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.errors import InputError
from workbench.io import atomic_write_bytes, atomic_write_json
from workbench.provenance import provenance
from workbench.reports.document import to_html, to_markdown
from workbench.reports.progress import ProgressBar
from workbench.study.build import Experiment, build_experiment
from workbench.study.schema import SimulationSpec, Study, StudyError
from workbench.tuning.objective import CostModel
from workbench.tuning.optimize import TuneOutcome, make_sampler, tune
from workbench.tuning.report import (
    build_tune_document,
    gains_fragment,
    history_figure,
    holdout_draws,
    importances,
    mean_metrics,
    metrics_of,
    pareto_figure,
)
from workbench.tuning.space import SearchSpace
from workbench.tuning.spec import MAX_REFINE_STARTS, TuningSpec, TuningSpecError
from workbench.tuning.storage import fail_stale, open_storage

DEFAULT_REPORTS = Path("reports/tune")


def default_storage(out: Path) -> str:
    return f"sqlite:///{(out / 'optuna.db').as_posix()}"


class Tune:
    name = "tune"
    help = "tune the gains of [tuning.gains] with optuna (TPE/CMA-ES/NSGA-II) and exact-gradient refinement"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file with a [tuning] section")
        parser.add_argument("--trials", type=int, default=None, help="total search trials (default: [tuning] trials)")
        parser.add_argument("--storage", default=None, help="optuna storage URL (default: SQLite in the report folder)")
        parser.add_argument("--study-name", default=None, help="optuna study name (default: the study's name)")
        parser.add_argument("--workers", type=int, default=1, help="trials evaluated together, one thread each")
        parser.add_argument("--seed", type=int, default=None, help="sampler seed (default: [tuning] seed)")
        parser.add_argument("--out", type=Path, default=None, help="report folder (default reports/tune/NAME)")
        parser.add_argument("--duration", type=float, default=None, help="override the horizon (s)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="best value, best gains, trials by state, wall time")
        parser.add_argument("--refine-only", action="store_true",
                            help="no search: refine from the study's own gains (same as --trials 0)")
        parser.add_argument("--multistart", type=int, default=None, metavar="K",
                            help="refinement starts (default: [tuning] refine_starts)")
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        study = load_with_gains(args)
        if study.tuning is None:
            raise StudyError(study.path, "tuning", "missing section [tuning] (see README: Tuning)")
        if args.workers < 1 or (args.trials is not None and args.trials < 0):
            raise InputError("--workers must be >= 1 and --trials >= 0")
        if args.multistart is not None and not 1 <= args.multistart <= MAX_REFINE_STARTS:
            raise InputError(f"--multistart must be in [1, {MAX_REFINE_STARTS}], got {args.multistart}")
        trials = 0 if args.refine_only else args.trials
        spec = dataclasses.replace(study.tuning, **{k: v for k, v in (("trials", trials), ("seed", args.seed),
                                                                      ("refine_starts", args.multistart))
                                                    if v is not None})
        if spec.trials == 0 and (not spec.refine or spec.refine_iterations == 0):
            raise InputError("--refine-only / trials = 0 needs refine = true and refine_iterations >= 1")
        if args.duration is not None:
            study = dataclasses.replace(study, simulation=SimulationSpec(args.duration, study.simulation.dt))
        name = args.study_name or study.name
        out = args.out or DEFAULT_REPORTS / name
        out.mkdir(parents=True, exist_ok=True)
        storage = args.storage or default_storage(out)

        nominal = build_experiment(study)
        try:
            space = SearchSpace.build(spec.gains, nominal.model.layout, nominal.p,
                                      tuple(s.name for s in nominal.model.controller.gain_specs))
        except TuningSpecError as exc:
            raise StudyError(study.path, exc.field, exc.rule) from None
        mc = build_experiment(study, montecarlo=True)
        if spec.robust is not None:
            k = mc.model.scenario.w.numel()
            W = np.column_stack([draws(s, k) for s in run_seeds(spec.seed, spec.robust.draws)])
            cost = CostModel(mc, spec, W)
        else:
            cost = CostModel(nominal, spec, nominal.w[:, None])

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        directions = ["minimize", "minimize"] if spec.multi_objective else ["minimize"]
        handle = open_storage(storage)
        try:
            ostudy = optuna.create_study(storage=handle.storage, study_name=name, load_if_exists=True,
                                         directions=directions, sampler=make_sampler(spec))
            stale = fail_stale(ostudy, handle)
            if stale:
                print(f"failed {stale} stale trial(s) of a worker that died (reason recorded)")
            ostudy.set_user_attr("study_sha256", study.sha256)
            outcome = tune(ostudy, cost, space, spec, args.workers, progress=ProgressBar("tune"),
                           heartbeat=handle.heartbeat)
            self._write(args, study, spec, name, out, storage, nominal, mc, space, ostudy, outcome)
        finally:
            handle.close()
        if outcome.interrupted:
            print("interrupted: every finished trial is saved; run the same command again to continue")
            return 130
        return 0 if outcome.best_params is not None else 4

    def _write(self, args: argparse.Namespace, study: Study, spec: TuningSpec, name: str, out: Path, storage: str,
               nominal: Experiment, mc: Experiment, space: SearchSpace, ostudy: optuna.Study,
               outcome: TuneOutcome) -> None:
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
                W_hold = holdout_draws(mc, spec.seed, spec.holdout)
                before_after[f"held-out draws ({spec.holdout})"] = {
                    label: mean_metrics(metrics_of(mc, both[:, i], W_hold)) for i, label in enumerate(("start", "tuned"))}
        doc = build_tune_document(name, outcome, space, p_best, before_after, figures, importances(ostudy))
        atomic_write_bytes(out / "index.md", to_markdown(doc).encode())
        atomic_write_bytes(out / "index.html", to_html(doc).encode())

        best_gains = None if p_best is None else {
            n: float(v) for n, v in zip(space.layout.slot_names(), p_best) if n.partition("[")[0] in
            {d.param.split("/")[0].partition("[")[0] for d in space.dims}}
        record = {"study": study.name, "optuna_study": name, "storage": storage,
                  "best_value": outcome.best_value, "start_value": outcome.start_value, "best_gains": best_gains,
                  "trials": outcome.counts(), "refine": outcome.refine, "wall_s": outcome.wall_s,
                  "interrupted": outcome.interrupted, "search_trials_this_worker": outcome.search_trials_run,
                  "before_after": before_after, "provenance": provenance(study.sha256, seed=spec.seed)}
        atomic_write_json(out / "result.json", record)
        if args.json is not None:
            atomic_write_json(args.json, record)
        print(f"optuna study {name!r} on {storage}: trials {outcome.counts()}")
        print(f"cost: start {outcome.start_value}, best {outcome.best_value} ({outcome.wall_s:.1f} s)")
        if outcome.refine:
            r = outcome.refine
            end = "none" if r["end_value"] is None else f"{r['end_value']:.6g}"
            print(f"refinement ({r.get('from', 'best trial')}, {len(r.get('starts', []))} start(s)): "
                  f"{r['start_value']:.6g} -> {end} unsmoothed, in {r['evaluations']} evaluations; {r['message']}")
        print(f"tuned gains: {out / 'tuned-gains.toml'} (use with --gains); report: {out / 'index.html'}")
