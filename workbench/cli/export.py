"""``workbench export STUDY --out DIR``: the sampled controller as a C99 library (and its check with --verify)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration
from workbench.export.codegen import PRECISIONS
from workbench.export.use_case import export
from workbench.io import atomic_write_json
from workbench.study.overrides import with_duration


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of Hz") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of Hz > 0, got {text!r}")
    return value


class Export:
    name = "export"
    help = "generate the study's sampled controller as a C99 library (NAME.h, NAME.c, build files, README)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file (TOML)")
        parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="the export folder (created)")
        parser.add_argument("--precision", choices=tuple(PRECISIONS), default="double", help="casadi_real of the C code")
        parser.add_argument("--prefix", metavar="NAME", help="C prefix of the files and symbols (default: the controller kind)")
        parser.add_argument("--rate", type=_rate, metavar="HZ", help="sample rate (default: the study's [sampling] rate)")
        parser.add_argument("--verify", action="store_true", help="software-in-the-loop check against simulate, and a sanitizer run")
        parser.add_argument("--baseline", action="store_true", help="export the study's [baseline] controller")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write the files, sizes, cost and verification figures")
        add_duration(parser)
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        study = with_duration(load_with_gains(args), args.duration)
        result = export(
            study,
            args.out,
            prefix=args.prefix,
            precision=args.precision,
            rate=args.rate,
            verify=args.verify,
            role="baseline" if args.baseline else "controller",
        )
        print(f"study {result.study}, controller {result.kind}, {result.rate:g} Hz, {result.precision}: {result.folder}")
        print("files: " + ", ".join(p.name for p in result.files))
        s = result.sizes
        print(f"sizes: meas {s['N_MEAS']}, ref {s['N_REF']}, cmd {s['N_CMD']}, states {s['N_STATE']}")
        if result.cost is not None:
            c = result.cost
            ops = ", ".join(f"{k} {n}" for k, n in c.operations.items())
            print(f"cost: {c.median_us:.2f} us per call (median of {c.calls} calls), {ops}")
            memory = f"stack {c.stack_bytes} B, state {c.state_bytes} B, params {c.params_bytes} B"
            print(f"      {memory}, writable static {c.data_bss_bytes} B")
            print(f"      estimate for a 216 MHz Cortex-M7 (DP FPU): ~{c.m7_estimate_us:.0f} us (assumptions in README.md)")
        v = result.verification
        if v is not None:
            bound = "measured" if v.tolerance is None else f"bound {v.tolerance:g}"
            print(
                f"verify ({v.duration:g} s, {bound}): metrics {v.metrics:.3g}, requirements {v.requirements:.3g} ({v.worst_requirement}), "
                f"commands {v.commands:.3g} ({v.worst_command}); sanitizers {'clean' if v.sanitizer_clean else 'FAILED'}, "
                f"main.c {'agrees' if v.main_agrees else 'DIFFERS'}; {v.seconds:.1f} s"
            )
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
            print(f"json: {args.json}")
        return 0 if v is None or v.passed else 1
