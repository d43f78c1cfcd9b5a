"""``workbench montecarlo STUDY``: the random disturbances of (68)-(69), batched, seeded."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.analysis.discretisation import DISCRETISATION_HELP
from workbench.application.montecarlo import montecarlo
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, add_runs, add_seed, count
from workbench.cli.options import seed as seed_type
from workbench.io import atomic_write_json
from workbench.paper.numbers import is_paper_study
from workbench.reports.plots import montecarlo_figures
from workbench.reports.progress import ProgressBar
from workbench.reports.tables import montecarlo_table, requirements_summary_table
from workbench.simulation.batch import default_threads


class MonteCarlo:
    name = "montecarlo"
    help = "Monte Carlo study of (68)-(69): seeded draws, one batched run, mean/std/worst metrics"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        add_runs(parser, "number of runs (default: [montecarlo] runs, 50)")
        add_seed(parser, "seed (default: [montecarlo] seed)")
        parser.add_argument(
            "--run-seed",
            type=seed_type,
            action="append",
            default=None,
            metavar="S",
            help="reproduce only the run(s) with this run seed (as reported)",
        )
        parser.add_argument("--threads", type=count, default=None, help=f"threads (default: {default_threads()})")
        parser.add_argument("--baseline", action="store_true", help="run the study's [baseline] controller")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write summary, per-run metrics, failures")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write Figures 7-8 (PNG)")
        parser.add_argument("--discretisation", action="store_true", help=DISCRETISATION_HELP + "; made on 3 representative runs")
        add_duration(parser)
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        result = montecarlo(
            load_with_gains(args),
            runs=args.runs,
            seed=args.seed,
            baseline=args.baseline,
            threads=args.threads,
            only_seeds=args.run_seed,
            discretisation=args.discretisation,
            duration=args.duration,
            progress=ProgressBar("montecarlo"),
        )
        res, disc, n = result.runs, result.discretisation, len(result.runs.per_run)
        print(
            f"study {result.study.name}, controller {result.controller}, {n} runs, seed {result.seed}, "
            f"random inputs {', '.join(result.random_inputs)}; {result.wall_s:.2f} s"
        )
        print(montecarlo_table(result.metrics, None if disc is None else disc.error))
        if disc is not None:
            print(disc.line())
        print(requirements_summary_table(res.requirements_summary()))
        for r in result.constraint_rates:
            print(f"[tuning.constraints] {r.constraint.name} {r.constraint.describe()}: {r.passes} of {r.draws} runs pass ({r.rate:.1%})")
        print(f"failed runs: {len(res.failed)} of {n}")
        for f in res.failed:
            print(
                f"  run {f['run']} (run seed {f['run_seed']}): {f['failure']['reason']} at t = "
                f"{f['failure']['time']:.3f} s; reproduce with --run-seed {f['run_seed']}"
            )
        if args.plots is not None:
            for path in montecarlo_figures(res, args.plots, paper=is_paper_study(result.study)):
                print(f"figure: {path}")
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
            print(f"json: {args.json}")
        return 0
