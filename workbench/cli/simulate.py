"""``workbench simulate STUDY``: run one study, print Table 1's metrics."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.analysis.paper import is_paper_study
from workbench.analysis.run import run_study
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.errors import InputError
from workbench.io import atomic_write_json
from workbench.provenance import provenance
from workbench.reports.tables import table1


class Simulate:
    name = "simulate"
    help = "simulate a study and print MAE/RMSE per tracked channel (Table 1 layout)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write metrics, timing and provenance")
        parser.add_argument("--trajectory", type=Path, metavar="FILE",
                            help="write every named signal (.csv or .npz; SI units, angles in rad)")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write tracking and error figures (PNG)")
        parser.add_argument("--baseline", action="store_true", help="simulate the study's [baseline] controller")
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        if args.trajectory is not None and args.trajectory.suffix not in (".csv", ".npz"):
            raise InputError(f"--trajectory {args.trajectory}: format must be .csv or .npz")
        study = load_with_gains(args)
        res = run_study(study, "baseline" if args.baseline else "controller")
        print(f"study {study.name} ({study.source}), controller {res.experiment.kind}, "
              f"T = {study.simulation.duration:g} s, dt = {study.simulation.dt:g} s")
        print(table1({res.experiment.kind: res.metrics}, diverged={res.experiment.kind: res.diverged_at}))
        print(f"build {res.build_s:.2f} s, simulate {res.simulate_s:.3f} s (warm)")
        if args.trajectory is not None:
            res.trajectory.write(args.trajectory)
            print(f"trajectory: {args.trajectory}")
        if args.plots is not None:
            from workbench.reports.plots import ERRORS, TRACKING, plot  # matplotlib: 0.5 s of import, only here

            runs, diverged = {res.experiment.kind: res.trajectory}, {res.experiment.kind: res.diverged_at}
            for spec in (TRACKING, ERRORS):
                print(f"figure: {plot(spec, runs, args.plots, diverged=diverged, paper=is_paper_study(study))}")
        if args.json is not None:
            atomic_write_json(args.json, {"study": study.name, **res.summary(), "provenance": provenance(study.sha256)})
            print(f"json: {args.json}")
        if res.diverged is not None:
            raise res.diverged
        return 0
