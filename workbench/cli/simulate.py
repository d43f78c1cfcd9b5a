"""``workbench simulate STUDY``: run one study, print Table 1's metrics."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from workbench.analysis.metrics import metrics_from_errors, tracking_errors
from workbench.errors import DivergenceError, InputError
from workbench.io import atomic_write_json
from workbench.provenance import provenance
from workbench.reports.plots import plot_errors, plot_tracking
from workbench.reports.tables import table1
from workbench.simulation.domain import check_domain
from workbench.study.build import build_experiment
from workbench.study.schema import load_study


class Simulate:
    name = "simulate"
    help = "simulate a study and print MAE/RMSE per tracked channel (Table 1 layout)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write metrics, timing and provenance")
        parser.add_argument("--trajectory", type=Path, metavar="FILE", help="write every named signal (.csv or .npz)")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write tracking and error figures (PNG)")

    def run(self, args: argparse.Namespace) -> int:
        if args.trajectory is not None and args.trajectory.suffix not in (".csv", ".npz"):
            raise InputError(f"--trajectory {args.trajectory}: format must be .csv or .npz")
        study = load_study(args.study)
        t0 = time.perf_counter()
        exp = build_experiment(study)
        build_s = time.perf_counter() - t0
        exp.simulation.run(exp.x0, exp.p, exp.w)  # first evaluation (allocations, caches)
        t0 = time.perf_counter()
        tr = exp.simulation.run(exp.x0, exp.p, exp.w)
        simulate_s = time.perf_counter() - t0

        E = np.asarray(tracking_errors(exp.model.signal_names, tr.signals))
        metrics = metrics_from_errors(E)
        diverged: DivergenceError | None = None
        try:
            check_domain(tr)
        except DivergenceError as exc:
            diverged = exc
        print(f"study {study.name} ({study.path}), controller {study.controller.kind}, "
              f"T = {study.simulation.duration:g} s, dt = {study.simulation.dt:g} s")
        print(table1({study.controller.kind: metrics}))
        print(f"build {build_s:.2f} s, simulate {simulate_s:.3f} s (warm)")

        if args.trajectory is not None:
            tr.write(args.trajectory)
            print(f"trajectory: {args.trajectory}")
        if args.plots is not None:
            label = {study.controller.kind: tr}
            for path in (plot_tracking(label, args.plots / "tracking.png"), plot_errors(label, args.plots / "errors.png")):
                print(f"figure: {path}")
        if args.json is not None:
            atomic_write_json(args.json, {
                "study": study.name,
                "controller": study.controller.kind,
                "metrics": metrics,
                "timing": {"build_s": build_s, "simulate_s": simulate_s},
                "diverged": None if diverged is None else {"time": diverged.time, "message": str(diverged)},
                "provenance": provenance(study.sha256),
            })
            print(f"json: {args.json}")
        if diverged is not None:
            raise diverged
        return 0
