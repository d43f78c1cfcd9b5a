"""``workbench sensitivity STUDY``: reported gradients (a verdict each) and elasticities of the metrics and the
tuning cost with respect to every gain, and forward-mode trajectory sensitivities of the top gains
(:func:`workbench.sensitivity.analyse`)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, count
from workbench.document import text_table
from workbench.io import atomic_write_json
from workbench.reports.sensitivity_plots import sensitivity_figures
from workbench.sensitivity import SensitivityResult, analyse
from workbench.sensitivity.results import COST, KEYS, MetricSensitivities
from workbench.sensitivity.use_case import DEFAULT_TOP
from workbench.sensitivity.verdict import FLIGHT, NEGLIGIBLE, OVERFLOW, UNCONFIRMED, null_counts
from workbench.study.overrides import with_duration
from workbench.study.sensitivity_spec import METHODS


def null_line(ms: MetricSensitivities) -> str:
    """``"; null: 27 of negligible effect (...), 3 unconfirmed"`` for the cost's verdicts ("" when none is null)."""
    counts = null_counts(ms.verdicts[COST])
    if not counts:
        return ""
    size = ms.method.get("negligible_elasticity")
    words = {
        NEGLIGIBLE: "of negligible effect"
        + (
            f" (|elasticity| < {size:g}: a 1 % change of the gain moves J by less than {float(size) / 100:g} J)"
            if isinstance(size, float)
            else ""
        ),
        UNCONFIRMED: "unconfirmed (the estimates disagree)",
        FLIGHT: "not confirmed under flight conditions",
        OVERFLOW: "overflowed",
    }
    return "; null: " + ", ".join(f"{n} {words[k]}" for k, n in counts.items())


def table(ms: MetricSensitivities, top: int) -> str:
    """Top ``top`` gains of the cost: rank, gain, value, gradient, elasticity."""
    head = ["rank", "gain", "value", "dJ/dp", "elasticity", "source"]
    body = []
    for rank, (slot, e) in enumerate(ms.ranking(COST)[:top], start=1):
        j = ms.slots.index(slot)
        g, verdict = ms.gradients[COST][j], ms.verdicts[COST][j]
        body.append(
            [
                str(rank),
                slot,
                f"{ms.values[j]:.6g}",
                "null" if not math.isfinite(g) else f"{g:+.4e}",
                "null" if e is None else f"{e:+.4e}",
                verdict.source or "unreliable",
            ]
        )
    return text_table(head, body, left=(1,))


def show(result: SensitivityResult, top: int) -> None:
    """Print the result: the study, the cost, the top ``top`` gains, the nulls, the timing and the notes."""
    study, ms, ts, timing = result.study, result.sensitivities, result.time_series, result.timing
    print(
        f"study {study.name} ({study.source}), controller {result.controller}, T = {study.simulation.duration:g} s, "
        f"dt = {study.simulation.dt:g} s; {len(ms.slots)} slots{' (gains and plant)' if result.plant else ''}"
    )
    m = ms.metrics
    print(
        f"cost J = sum of RMSE = {m[COST]:.4f}  (z {m['rmse.z']:.4f} m, phi {m['rmse.phi']:.4f}, "
        f"theta {m['rmse.theta']:.4f}, psi {m['rmse.psi']:.4f} deg); effort = {m['effort']:.4f}"
    )
    print(f"top {top} trustworthy sensitivities of the cost (elasticity = p/J dJ/dp; method {ms.method['method']}):")
    print(table(ms, top))
    unreliable = sum(int(np.sum(~np.isfinite(ms.gradients[k]))) for k in KEYS)
    reported = int(np.sum(np.isfinite(ms.gradients[COST])))
    print(
        f"cost gradient: {reported} of {len(ms.slots)} gains reported ({reported / max(len(ms.slots), 1):.0%})"
        f"{null_line(ms)}; {unreliable} gradient entries over all metrics are null (reasons in the JSON verdicts)"
    )
    if "flight_conditions" in ms.method:
        print(f"under flight conditions: {ms.method['flight_conditions']}")
    undefined = [u for u in ms.undefined() if not u[2].startswith("gradient unreliable")]
    if undefined:
        print(f"{len(undefined)} further elasticities are null (J = 0 or p = 0), listed in the JSON notes")
    if ts is not None:
        print(f"trajectory sensitivities (forward AD, {len(ts.slots)} directions): {', '.join(ts.slots)}")
    print(
        f"timing: build {timing.build_s:.2f} s, gradients {timing.gradient_s:.2f} s "
        f"(cost: {timing.cost_gradient_s:.2f} s = {timing.cost_gradient_forward_runs:.1f} forward runs of "
        f"{1e3 * timing.metrics_forward_s:.0f} ms), trajectory sensitivities {timing.forward_run_s:.2f} s "
        f"(+ build {timing.forward_build_s:.2f} s)"
    )
    if result.finite_difference_note is not None:
        print(f"note: {result.finite_difference_note}")


class Sensitivity:
    name = "sensitivity"
    help = "gradients (with a verdict each) and elasticities of the metrics and the tuning cost w.r.t. every gain"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write gradients, elasticities, ranking, timing")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write tornado and time-series figures (PNG)")
        parser.add_argument("--plant", action="store_true", help="also the plant parameters (m g l c k1..k6 J1..J3)")
        parser.add_argument(
            "--top",
            type=count,
            default=DEFAULT_TOP,
            metavar="N",
            help=f"gains in the table and the tornado figures (default {DEFAULT_TOP})",
        )
        add_gains_argument(parser)
        add_duration(parser)
        parser.add_argument(
            "--method",
            choices=METHODS,
            default=None,
            help="linearised (default; [sensitivity] method): the unmodified loop differentiated as the "
            "smoothed one, verdict per entry | smoothed: the smoothed surrogate, verdict per "
            "entry | exact: the raw derivative",
        )

    def run(self, args: argparse.Namespace) -> int:
        study = with_duration(load_with_gains(args), args.duration)
        result = analyse(study, plant=args.plant, top=args.top, method=args.method)
        show(result, args.top)
        if args.plots is not None:
            for path in sensitivity_figures(result.sensitivities, result.time_series, args.top, args.plots):
                print(f"figure: {path}")
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
            print(f"json: {args.json}")
        return 0
