"""``workbench reproduce``: the README's main job; writes reports/paper/index.html and index.md."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from workbench.cli.options import add_duration, add_runs, add_seed, count
from workbench.io import atomic_write_json, staged_folder
from workbench.paper.records import results_record, timings_record
from workbench.paper.report import console_text, report_entries, write_report
from workbench.paper.reproduce import reproduce
from workbench.paper.reproduction import RESULTS_FILE, TIMINGS_FILE
from workbench.provenance import command

DEFAULT_STUDY = Path("paper")  # shipped study names (workbench.resources), valid outside a checkout
DEFAULT_GAINS = Path("filter-fix")
DEFAULT_OUT = Path("reports/paper")


class Reproduce:
    name = "reproduce"
    help = "reproduce section 4: compare, Monte Carlo, filter sweep, checks; write reports/paper/index.html"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--study", type=Path, default=DEFAULT_STUDY, help=f"study file (default {DEFAULT_STUDY})")
        parser.add_argument("--gains", type=Path, default=DEFAULT_GAINS, help=f"second gain set (default {DEFAULT_GAINS}); 'none' to skip")
        parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"report folder (default {DEFAULT_OUT})")
        add_duration(parser, "override the horizon (s), e.g. for a quick look")
        add_runs(parser, "Monte Carlo runs (default: the study's, 50)")
        add_seed(parser, "Monte Carlo seed (default: the study's)")
        parser.add_argument("--threads", type=count, default=None, help="threads for batched runs")
        parser.add_argument("--no-checks", action="store_true", help="skip the derivation checks")
        parser.add_argument(
            "--tuned",
            type=Path,
            default=None,
            help="tuned gains for the flight-conditions section (default "
            "reports/tune/<study name>/tuned-gains.toml when present); 'none' to skip",
        )

    def run(self, args: argparse.Namespace) -> int:
        t0 = time.perf_counter()
        gains = None if str(args.gains).lower() == "none" else args.gains
        tuned = "default" if args.tuned is None else None if str(args.tuned).lower() == "none" else args.tuned
        # the whole set or none of it (docs/outputs.md#report-sets); a file in --out that is not the old set's is kept
        with staged_folder(args.out, made=report_entries) as stage:
            rep = reproduce(
                args.study,
                gains,
                stage,
                duration=args.duration,
                runs=args.runs,
                seed=args.seed,
                threads=args.threads,
                with_checks=not args.no_checks,
                tuned_path=tuned,
            )
            atomic_write_json(stage / RESULTS_FILE, results_record(rep))
            t_report = time.perf_counter()
            write_report(rep, command())
            atomic_write_json(stage / TIMINGS_FILE, timings_record(rep, report=time.perf_counter() - t_report))
        print(console_text(rep))
        print(f"report: {args.out / 'index.html'} ({time.perf_counter() - t0:.1f} s)")
        return 0
