"""``workbench sensitivity STUDY``: exact gradients and elasticities of the metrics and the tuning cost
with respect to every gain (reverse-mode AD), and forward-mode trajectory sensitivities of the top gains."""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.analysis.sensitivity import (
    COST,
    FD_NOTE,
    KEYS,
    TIME_SERIES_COST_GAINS,
    MetricSensitivities,
    SensitivityAnalysis,
    TrajectorySensitivities,
    reported_slots,
    time_series_slots,
)
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, count, with_duration
from workbench.io import atomic_write_json
from workbench.model.plant import TRACKED
from workbench.provenance import provenance
from workbench.reports.sensitivity_plots import sensitivity_figures
from workbench.simulation.domain import check_domain
from workbench.study.build import build_experiment
from workbench.study.schema import Study

DEFAULT_TOP = 10


def available_threads() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _number(x: float) -> float | None:
    """JSON number, ``null`` for NaN / inf (undefined elasticities)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _by_slot(ms: MetricSensitivities, table: dict[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
    return {k: {s: _number(v) for s, v in zip(ms.slots, table[k])} for k in KEYS}


def record(ms: MetricSensitivities, ts: TrajectorySensitivities | None, timing: dict[str, float],
           study: Study, kind: str) -> dict[str, Any]:
    """The ``--json`` document (without provenance)."""
    nulls = [{"metric": k, "gain": s, "reason": r} for k, s, r in ms.undefined()]
    peaks = {} if ts is None else {
        s: {c: float(np.max(np.abs(ts.scaled[j, i]))) for i, c in enumerate(TRACKED)} for j, s in enumerate(ts.slots)}
    return {
        "study": study.name,
        "controller": kind,
        "duration_s": study.simulation.duration,
        "gradients": _by_slot(ms, dict(ms.gradients)),
        "elasticities": _by_slot(ms, dict(ms.elasticities)),
        "metrics": {k: _number(ms.metrics[k]) for k in KEYS},
        "values": {s: float(v) for s, v in zip(ms.slots, ms.values)},
        "ranking": [[s, e] for s, e in ms.ranking(COST)],
        "time_series": {"gains": [] if ts is None else list(ts.slots), "peak_abs_p_dy_dp": peaks,
                        "units": {c: DISPLAY_UNIT[c] for c in TRACKED}},
        "timing": timing,
        "notes": {"cost": "sum over channels of RMSE, z in m, angles in deg (weights 1 on rmse.z, rmse.phi, "
                          "rmse.theta, rmse.psi); effort = sum of effort.*",
                  "elasticity": "p/J dJ/dp; null where J = 0 or p = 0",
                  "null_elasticities": nulls,
                  "finite_differences": FD_NOTE},
    }


def table(ms: MetricSensitivities, top: int) -> str:
    """Top ``top`` gains of the cost: rank, gain, value, gradient, elasticity."""
    head = ["rank", "gain", "value", "dJ/dp", "elasticity"]
    body = []
    for rank, (slot, e) in enumerate(ms.ranking(COST)[:top], start=1):
        j = ms.slots.index(slot)
        body.append([str(rank), slot, f"{ms.values[j]:.6g}", f"{ms.gradients[COST][j]:+.4e}",
                     "null" if e is None else f"{e:+.4e}"])
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 1 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*r) for r in [head, *body])


class Sensitivity:
    name = "sensitivity"
    help = "exact gradients and elasticities of the metrics and the tuning cost w.r.t. every gain (AD)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write gradients, elasticities, ranking, timing")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write tornado and time-series figures (PNG)")
        parser.add_argument("--plant", action="store_true", help="also the plant parameters (m g l c k1..k6 J1..J3)")
        parser.add_argument("--top", type=count, default=DEFAULT_TOP, metavar="N",
                            help=f"gains in the table and the tornado figures (default {DEFAULT_TOP})")
        add_gains_argument(parser)
        add_duration(parser)

    def run(self, args: argparse.Namespace) -> int:
        return self.execute(load_with_gains(args), args)

    def execute(self, study: Study, args: argparse.Namespace) -> int:
        """The command on a loaded study (the Python API calls this: ``Study.sensitivity``)."""
        study = with_duration(study, args.duration)
        t0 = time.perf_counter()
        exp = build_experiment(study)
        analysis = SensitivityAnalysis(exp)
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        check_domain(exp.simulation.run(exp.x0, exp.p, exp.w))  # gradients of a diverged run mean nothing
        simulate_s = time.perf_counter() - t0
        slots = reported_slots(exp, plant=args.plant)
        print(f"study {study.name} ({study.source}), controller {exp.kind}, T = {study.simulation.duration:g} s, "
              f"dt = {study.simulation.dt:g} s; {len(slots)} slots{' (gains and plant)' if args.plant else ''}")
        threads = available_threads()
        ms = analysis.metric_sensitivities(slots, threads=threads)
        seeds = time_series_slots(ms, min(args.top, TIME_SERIES_COST_GAINS))
        ts = analysis.trajectory_sensitivities(seeds, threads=threads) if seeds else None
        timing = {"build_s": build_s, "simulate_s": simulate_s, "gradient_s": ms.gradient_s,
                  "cost_gradient_s": ms.cost_gradient_s,
                  "forward_build_s": 0.0 if ts is None else ts.forward_build_s,
                  "forward_run_s": 0.0 if ts is None else ts.forward_run_s}
        self._print(ms, ts, timing, args.top)
        if args.plots is not None:
            for path in sensitivity_figures(ms, ts, args.top, args.plots):
                print(f"figure: {path}")
        if args.json is not None:
            doc = record(ms, ts, timing, study, exp.kind)
            doc["provenance"] = provenance(study.sha256, gains_file=study.gains_file)
            atomic_write_json(args.json, doc)
            print(f"json: {args.json}")
        return 0

    @staticmethod
    def _print(ms: MetricSensitivities, ts: TrajectorySensitivities | None, timing: dict[str, float],
               top: int) -> None:
        m = ms.metrics
        print(f"cost J = sum of RMSE = {m[COST]:.4f}  (z {m['rmse.z']:.4f} m, phi {m['rmse.phi']:.4f}, "
              f"theta {m['rmse.theta']:.4f}, psi {m['rmse.psi']:.4f} deg); effort = {m['effort']:.4f}")
        print(f"top {top} sensitivities of the cost (elasticity = p/J dJ/dp, exact reverse-mode AD):")
        print(table(ms, top))
        undefined = ms.undefined()
        if undefined:
            print(f"{len(undefined)} elasticities are null (J = 0 or p = 0), listed in the JSON notes")
        if ts is not None:
            print(f"trajectory sensitivities (forward AD, {len(ts.slots)} directions): {', '.join(ts.slots)}")
        print(f"timing: build {timing['build_s']:.2f} s, gradients {timing['gradient_s']:.2f} s "
              f"(cost: one adjoint sweep {timing['cost_gradient_s']:.2f} s), "
              f"forward run {timing['forward_run_s']:.2f} s "
              f"(+ build {timing['forward_build_s']:.2f} s)")
        print(f"note: {FD_NOTE}")
