"""``workbench compare STUDY``: the proposed controller against the baseline, beside Table 1."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.analysis.comparison import LABELS
from workbench.analysis.discretisation import DISCRETISATION_HELP
from workbench.analysis.requirements import values
from workbench.application.compare import compare
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration
from workbench.io import atomic_write_json
from workbench.paper.numbers import TABLE1, is_paper_study
from workbench.reports.plots import PAPER_FIGURES, plot
from workbench.reports.tables import requirements_table, table1_beside_paper


class Compare:
    name = "compare"
    help = "run [controller] and [baseline] on the same scenario: Table 1 beside the paper, Figures 2-6"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML) with [controller] and [baseline]")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write metrics per controller, paper, ratios")
        parser.add_argument("--plots", type=Path, metavar="DIR", default=None, help="write Figures 2-6 (PNG)")
        parser.add_argument("--discretisation", action="store_true", help=DISCRETISATION_HELP)
        add_duration(parser)
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        result = compare(load_with_gains(args), discretisation=args.discretisation, duration=args.duration)
        study, runs = result.study, {k: r.run for k, r in result.items()}
        disc = {k: r.discretisation for k, r in result.items() if r.discretisation is not None}
        print(f"study {study.name} ({study.source}), T = {study.simulation.duration:g} s")
        print(
            table1_beside_paper(
                {k: r.metrics for k, r in runs.items()},
                TABLE1,
                LABELS,
                {k: e.error for k, e in disc.items()},
                diverged={k: r.diverged_at for k, r in runs.items()},
            )
        )
        for kind, e in disc.items():
            print(f"{LABELS.get(kind, kind)}: {e.line()}")
        print(requirements_table({LABELS.get(k, k): values(r.requirements) for k, r in result.items()}))
        for kind, r in runs.items():
            status = "ok" if r.diverged is None else f"DIVERGED: {r.diverged}"
            print(f"{LABELS.get(kind, kind)}: build {r.build_s:.2f} s, simulate {r.simulate_s:.3f} s, {status}")
        if args.plots is not None:
            labelled = {LABELS.get(k, k): r.trajectory for k, r in runs.items()}
            diverged = {LABELS.get(k, k): r.diverged_at for k, r in runs.items()}
            for spec in PAPER_FIGURES:
                print(f"figure: {plot(spec, labelled, args.plots, diverged=diverged, paper=is_paper_study(study))}")
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
            print(f"json: {args.json}")
        return 0
