"""``workbench montecarlo STUDY``: the random disturbances of (68)-(69), batched, seeded."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from workbench.analysis.discretisation import DISCRETISATION_HELP, estimate_montecarlo
from workbench.analysis.montecarlo import run_montecarlo
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_runs, add_seed, count
from workbench.cli.options import seed as seed_type
from workbench.io import atomic_write_json
from workbench.provenance import provenance
from workbench.reports.plots import montecarlo_figures
from workbench.reports.progress import ProgressBar
from workbench.reports.tables import montecarlo_table, requirements_summary_table
from workbench.simulation.batch import default_threads
from workbench.study.build import build_experiment
from workbench.study.discretisation_spec import wanted
from workbench.study.paper import is_paper_study
from workbench.study.schema import Study


class MonteCarlo:
    name = "montecarlo"
    help = "Monte Carlo study of (68)-(69): seeded draws, one batched run, mean/std/worst metrics"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        add_runs(parser, "number of runs (default: [montecarlo] runs, 50)")
        add_seed(parser, "seed (default: [montecarlo] seed)")
        parser.add_argument("--run-seed", type=seed_type, action="append", default=None, metavar="S",
                            help="reproduce only the run(s) with this run seed (as reported)")
        parser.add_argument("--threads", type=count, default=None, help=f"threads (default: {default_threads()})")
        parser.add_argument("--baseline", action="store_true", help="run the study's [baseline] controller")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write summary, per-run metrics, failures")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write Figures 7-8 (PNG)")
        parser.add_argument("--discretisation", action="store_true",
                            help=DISCRETISATION_HELP + "; made on 3 representative runs")
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        return self.execute(load_with_gains(args), args)

    def execute(self, study: Study, args: argparse.Namespace) -> int:
        """The command on a loaded study (the Python API calls this: ``Study.montecarlo``)."""
        runs = study.montecarlo.runs if args.runs is None else args.runs
        seed = study.montecarlo.seed if args.seed is None else args.seed
        exp = build_experiment(study, "baseline" if args.baseline else "controller", montecarlo=True)
        t0 = time.perf_counter()
        res = run_montecarlo(exp, runs, seed, threads=args.threads, progress=ProgressBar("montecarlo"),
                             only_seeds=args.run_seed)
        wall = time.perf_counter() - t0
        n = len(res.per_run)
        finished = [r["run_seed"] for r in res.per_run if r["metrics"] is not None]
        estimate = wanted(args.discretisation, study.discretisation) and bool(finished)
        disc = (estimate_montecarlo(study, "baseline" if args.baseline else "controller", seed, finished,
                                    threads=args.threads) if estimate else None)
        print(f"study {study.name}, controller {exp.kind}, {n} runs, seed {seed}, "
              f"random inputs {', '.join(exp.model.scenario.w_names)}; {wall:.2f} s")
        print(montecarlo_table(res.summary(), None if disc is None else disc.error))
        if disc is not None:
            print(disc.line())
        print(requirements_summary_table(res.requirements_summary()))
        print(f"failed runs: {len(res.failed)} of {n}")
        for f in res.failed:
            print(f"  run {f['run']} (run seed {f['run_seed']}): {f['failure']['reason']} at t = "
                  f"{f['failure']['time']:.3f} s; reproduce with --run-seed {f['run_seed']}")
        if args.plots is not None:
            for path in montecarlo_figures(res, args.plots, paper=is_paper_study(study)):
                print(f"figure: {path}")
        if args.json is not None:
            atomic_write_json(args.json, {
                "study": study.name, "controller": exp.kind, "runs": n, "seed": seed,
                "random_inputs": list(exp.model.scenario.w_names),
                "metrics": res.summary(), "requirements": res.requirements_summary(), "failed": res.failed, "per_run": res.per_run,
                "timing": {"wall_s": wall, "threads": args.threads or default_threads()},
                "provenance": provenance(study.sha256, gains_file=study.gains_file),
                **({} if disc is None else {"discretisation": disc.record()}),
            })
            print(f"json: {args.json}")
        return 0
