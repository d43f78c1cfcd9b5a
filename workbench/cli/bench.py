"""``workbench bench``: the compiled simulation, its gradient and baselines, side by side."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from workbench.bench.runner import format_table, run_bench
from workbench.cli.options import count
from workbench.io import atomic_write_json

PAPER_STUDY = Path("paper")  # the shipped study of that name (workbench.resources)


class Bench:
    name = "bench"
    help = ("time the compiled simulation against numpy RK4 and scipy RK45, the exact gradient against "
            "finite differences, Monte Carlo threads, CLI cold/warm start, memory against the horizon")

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, nargs="?", default=PAPER_STUDY,
                            help="study file or shipped name (default: paper)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write every number")
        parser.add_argument("--quick", action="store_true",
                            help="one run per median, shorter baselines, horizons 10 and 30 s only")
        parser.add_argument("--repeats", type=count, metavar="N", help="runs per median (default 3, 1 with --quick)")

    def run(self, args: argparse.Namespace) -> int:
        res = run_bench(args.study, repeats=args.repeats, quick=args.quick,
                        say=lambda s: print(f"bench: {s} ...", file=sys.stderr, flush=True))
        print(format_table(res))
        if args.json is not None:
            atomic_write_json(args.json, res)
            print(f"json: {args.json}")
        return 0
