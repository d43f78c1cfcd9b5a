"""``workbench sensitivity STUDY``: gradients and elasticities of the metrics and the tuning cost with
respect to every gain (reverse-mode AD of the unmodified and the smoothed loop, a verdict per entry),
and forward-mode trajectory sensitivities of the top trustworthy gains."""

from __future__ import annotations

import argparse
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.analysis.sensitivity import (
    COST,
    COST_KEYS,
    EXACT,
    FD_NOTE,
    KEYS,
    METHODS,
    TIME_SERIES_COST_GAINS,
    MetricSensitivities,
    SensitivityAnalysis,
    TrajectorySensitivities,
    reported_slots,
    time_series_slots,
)
from workbench.analysis.sensitivity_verdict import FLIGHT, NEGLIGIBLE, OVERFLOW, UNCONFIRMED, null_counts
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, count, with_duration
from workbench.io import atomic_write_json
from workbench.model.plant import TRACKED
from workbench.provenance import provenance
from workbench.reports.sensitivity_plots import sensitivity_figures
from workbench.reports.tables import text_table
from workbench.simulation.domain import check_domain
from workbench.study.build import build_experiment
from workbench.study.schema import Study
from workbench.study.sensitivity_spec import SensitivitySpec

DEFAULT_TOP = 10


def available_threads() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _number(x: float) -> float | None:
    """JSON number, ``null`` for NaN / inf (undefined elasticities)."""
    x = float(x)
    return x if math.isfinite(x) else None


def _by_slot(ms: MetricSensitivities, table: dict[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
    return {k: {s: _number(v) for s, v in zip(ms.slots, table[k])} for k in KEYS}


# forward runs, and cost gradients, timed for the "forward runs" of the cost gradient (the ratio of their medians):
# one timing varies by 2x on a loaded host
FORWARD_TIMINGS = 3


def median_time(call: Callable[[], object], n: int) -> float:
    """The median wall time of ``n`` calls of ``call`` (s).

    >>> median_time(lambda: None, 3) < 1.0
    True
    """
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        call()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def null_line(ms: MetricSensitivities) -> str:
    """``"; null: 27 of negligible effect (...), 3 unconfirmed"`` for the cost's verdicts ("" when none is null).

    >>> # null_line(ms)  ->  '; null: 27 of negligible effect (|elasticity| < 0.001 ...), 3 unconfirmed'
    """
    counts = null_counts(ms.verdicts[COST])
    if not counts:
        return ""
    size = ms.method.get("negligible_elasticity")
    words = {NEGLIGIBLE: "of negligible effect" + (f" (|elasticity| < {size:g}: a 1 % change of the gain moves J by less "
                                                   f"than {float(size) / 100:g} J)" if isinstance(size, float) else ""),
             UNCONFIRMED: "unconfirmed (the estimates disagree)", FLIGHT: "not confirmed under flight conditions",
             OVERFLOW: "overflowed"}
    return "; null: " + ", ".join(f"{n} {words[k]}" for k, n in counts.items())


def record(ms: MetricSensitivities, ts: TrajectorySensitivities | None, timing: dict[str, float],
           study: Study, kind: str) -> dict[str, Any]:
    """The ``--json`` document (without provenance)."""
    nulls = [{"metric": k, "gain": s, "reason": r} for k, s, r in ms.undefined()]
    verdicts = {k: {s: v.record() for s, v in zip(ms.slots, ms.verdicts[k])} for k in KEYS}
    peaks = {} if ts is None else {
        s: {c: float(np.max(np.abs(ts.scaled[j, i]))) for i, c in enumerate(TRACKED)} for j, s in enumerate(ts.slots)}
    return {
        "study": study.name,
        "controller": kind,
        "duration_s": study.simulation.duration,
        "method": dict(ms.method),
        "gradients": _by_slot(ms, dict(ms.gradients)),
        "verdicts": verdicts,
        "trustworthy": {k: float(np.mean(np.isfinite(ms.gradients[k]))) for k in KEYS},
        "elasticities": _by_slot(ms, dict(ms.elasticities)),
        "metrics": {k: _number(ms.metrics[k]) for k in KEYS},
        "values": {s: float(v) for s, v in zip(ms.slots, ms.values)},
        "ranking": [[s, e] for s, e in ms.ranking(COST)],
        "time_series": {"gains": [] if ts is None else list(ts.slots), "peak_abs_p_dy_dp": peaks,
                        "units": {c: DISPLAY_UNIT[c] for c in TRACKED}},
        "timing": timing,
        "notes": {"cost": "sum over channels of RMSE, z in m, angles in deg (weights 1 on rmse.z, rmse.phi, "
                          "rmse.theta, rmse.psi); effort = sum of effort.*",
                  "elasticity": "p/J dJ/dp; null where J = 0, p = 0 or the gradient is null (unreliable)",
                  "gradients": "null where the verdict is unreliable; verdicts[key][gain] = {status, source, reason}",
                  "null_elasticities": nulls,
                  "finite_differences": FD_NOTE},
    }


def seed_sources(ms: MetricSensitivities, seeds: tuple[str, ...]) -> tuple[str, ...]:
    """Per seed, the loop its curve comes from: the source of its first trustworthy verdict (cost, then rmse.*)."""
    out = []
    for s in seeds:
        j = ms.slots.index(s)
        sources = [src for k in (COST, *COST_KEYS) if ms.verdicts[k][j].ok and (src := ms.verdicts[k][j].source) is not None]
        out.append(sources[0] if sources else EXACT)
    return tuple(out)


def table(ms: MetricSensitivities, top: int) -> str:
    """Top ``top`` gains of the cost: rank, gain, value, gradient, elasticity."""
    head = ["rank", "gain", "value", "dJ/dp", "elasticity", "source"]
    body = []
    for rank, (slot, e) in enumerate(ms.ranking(COST)[:top], start=1):
        j = ms.slots.index(slot)
        g, verdict = ms.gradients[COST][j], ms.verdicts[COST][j]
        body.append([str(rank), slot, f"{ms.values[j]:.6g}", "null" if not math.isfinite(g) else f"{g:+.4e}",
                     "null" if e is None else f"{e:+.4e}", verdict.source or "unreliable"])
    return text_table(head, body, left=(1,))


class Sensitivity:
    name = "sensitivity"
    help = "gradients (with a verdict each) and elasticities of the metrics and the tuning cost w.r.t. every gain"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write gradients, elasticities, ranking, timing")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write tornado and time-series figures (PNG)")
        parser.add_argument("--plant", action="store_true", help="also the plant parameters (m g l c k1..k6 J1..J3)")
        parser.add_argument("--top", type=count, default=DEFAULT_TOP, metavar="N",
                            help=f"gains in the table and the tornado figures (default {DEFAULT_TOP})")
        add_gains_argument(parser)
        add_duration(parser)
        parser.add_argument("--method", choices=METHODS, default=None,
                            help="linearised (default; [sensitivity] method): the unmodified loop differentiated as the "
                                 "smoothed one, verdict per entry | smoothed: the smoothed surrogate, verdict per "
                                 "entry | exact: the raw derivative")

    def run(self, args: argparse.Namespace) -> int:
        return self.execute(load_with_gains(args), args)

    def execute(self, study: Study, args: argparse.Namespace) -> int:
        """The command on a loaded study (the Python API calls this: ``Study.sensitivity``)."""
        study = with_duration(study, args.duration)
        t0 = time.perf_counter()
        exp = build_experiment(study)
        spec = study.sensitivity or SensitivitySpec()
        method = args.method or spec.method
        # the study's widths are for its own method; another method from --method takes its default widths
        analysis = SensitivityAnalysis(exp, method=method, widths=spec.widths if method == spec.method else None)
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
        ts = analysis.trajectory_sensitivities(seeds, threads=threads, sources=seed_sources(ms, seeds)) if seeds else None
        forward_s = median_time(analysis.forward_run, FORWARD_TIMINGS)
        cost_s = float(np.median([ms.cost_gradient_s] + [
            analysis.metric_sensitivities(slots, threads=threads, cost_only=True).cost_gradient_s
            for _ in range(FORWARD_TIMINGS - 1)]))
        timing = {"build_s": build_s, "simulate_s": simulate_s, "gradient_s": ms.gradient_s,
                  "cost_gradient_s": cost_s, "metrics_forward_s": forward_s,
                  "cost_gradient_forward_runs": cost_s / forward_s,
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
        print(f"top {top} trustworthy sensitivities of the cost (elasticity = p/J dJ/dp; method {ms.method['method']}):")
        print(table(ms, top))
        unreliable = sum(int(np.sum(~np.isfinite(ms.gradients[k]))) for k in KEYS)
        reported = int(np.sum(np.isfinite(ms.gradients[COST])))
        print(f"cost gradient: {reported} of {len(ms.slots)} gains reported ({reported / max(len(ms.slots), 1):.0%})"
              f"{null_line(ms)}; {unreliable} gradient entries over all metrics are null (reasons in the JSON verdicts)")
        if "flight_conditions" in ms.method:
            print(f"under flight conditions: {ms.method['flight_conditions']}")
        undefined = [u for u in ms.undefined() if not u[2].startswith("gradient unreliable")]
        if undefined:
            print(f"{len(undefined)} further elasticities are null (J = 0 or p = 0), listed in the JSON notes")
        if ts is not None:
            print(f"trajectory sensitivities (forward AD, {len(ts.slots)} directions): {', '.join(ts.slots)}")
        print(f"timing: build {timing['build_s']:.2f} s, gradients {timing['gradient_s']:.2f} s "
              f"(cost: {timing['cost_gradient_s']:.2f} s = {timing['cost_gradient_forward_runs']:.1f} forward runs of "
              f"{1e3 * timing['metrics_forward_s']:.0f} ms), trajectory sensitivities {timing['forward_run_s']:.2f} s "
              f"(+ build {timing['forward_build_s']:.2f} s)")
        print(f"note: {FD_NOTE}")
