"""``workbench simulate STUDY``: run one study, print Table 1's metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.analysis.discretisation import DISCRETISATION_HELP
from workbench.analysis.requirements import values
from workbench.application.simulate import simulate
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration
from workbench.errors import InputError
from workbench.io import atomic_write_json
from workbench.paper.numbers import is_paper_study
from workbench.reports.tables import requirements_table, table1


class Simulate:
    name = "simulate"
    help = "simulate a study and print MAE/RMSE per tracked channel (Table 1 layout)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write metrics, timing and provenance")
        parser.add_argument(
            "--trajectory", type=Path, metavar="FILE", help="write every named signal (.csv or .npz; SI units, angles in rad)"
        )
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write tracking and error figures (PNG)")
        parser.add_argument("--baseline", action="store_true", help="simulate the study's [baseline] controller")
        parser.add_argument("--discretisation", action="store_true", help=DISCRETISATION_HELP)
        add_duration(parser)
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        if args.trajectory is not None and args.trajectory.suffix not in (".csv", ".npz"):
            raise InputError(f"--trajectory {args.trajectory}: format must be .csv or .npz")
        result = simulate(load_with_gains(args), baseline=args.baseline, discretisation=args.discretisation, duration=args.duration)
        study, res, disc, kind = result.study, result.run, result.discretisation, result.kind
        print(
            f"study {study.name} ({study.source}), controller {kind}, T = {study.simulation.duration:g} s, dt = {study.simulation.dt:g} s"
        )
        print(table1({kind: res.metrics}, None if disc is None else {kind: disc.error}, diverged={kind: res.diverged_at}))
        if disc is not None:
            print(disc.line())
        print(requirements_table({kind: values(result.requirements)}))
        print(f"build {res.build_s:.2f} s, simulate {res.simulate_s:.3f} s (warm)")
        if args.trajectory is not None:
            res.trajectory.write(args.trajectory)
            print(f"trajectory: {args.trajectory}")
        if args.plots is not None:
            from workbench.control.registry import label
            from workbench.reports.plots import ERRORS, TRACKING, plot  # matplotlib: 0.5 s of import, only here

            name = label(kind)  # legends: the controller class's label, not its kind
            runs, diverged = {name: res.trajectory}, {name: res.diverged_at}
            for spec in (TRACKING, ERRORS):
                print(f"figure: {plot(spec, runs, args.plots, diverged=diverged, paper=is_paper_study(study))}")
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
            print(f"json: {args.json}")
        if res.diverged is not None:
            raise res.diverged
        return 0
