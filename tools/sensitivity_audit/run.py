"""The sensitivity audit: the reported gradients against central secants of the unmodified loop over the corpus of
studies; writes ``audit.md`` and ``audit.json``.  Run from a checkout, with the workbench installed::

    python tools/sensitivity_audit/run.py [--quick] [--method linearised|smoothed|exact] [--out DIR] [--threads N]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from audit import CORPUS, audit_corpus
from page import markdown, percent

from workbench.cli.options import count
from workbench.io import atomic_write_bytes, atomic_write_json
from workbench.provenance import provenance
from workbench.sensitivity.use_case import available_threads
from workbench.study.sensitivity_spec import LINEARISED, METHODS

DEFAULT_OUT = Path(__file__).resolve().parent / "reports"
QUICK_DURATION = 4.0  # s: --quick runs every case on this horizon (transients over, errors at round-off)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="tools/sensitivity_audit/run.py", description="reported gradients against central secants over the corpus"
    )
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"report folder (default {DEFAULT_OUT})")
    parser.add_argument("--quick", action="store_true", help=f"every case on {QUICK_DURATION:g} s")
    parser.add_argument("--threads", type=count, default=None, help="threads for the secant batches")
    parser.add_argument("--method", choices=METHODS, default=LINEARISED, help=f"the method audited (default {LINEARISED})")
    args = parser.parse_args(argv)
    corpus = tuple(dataclasses.replace(c, duration=QUICK_DURATION) for c in CORPUS) if args.quick else CORPUS
    audit = audit_corpus(corpus, threads=args.threads or available_threads(), method=args.method)
    doc = {
        "summary": audit.summary(),
        "cases": [{"summary": c.summary(), "gains": c.rows(), "width_scan": c.scan_summary()} for c in audit.cases],
        "provenance": provenance(""),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(args.out / "audit.md", markdown(audit).encode())
    atomic_write_json(args.out / "audit.json", doc)
    s = audit.summary()
    effect = "-" if s["effect_share_min"] is None else f"{s['effect_share_min']:.0%}"
    print(
        f"{s['cases']} studies: {s['share_reported']:.0%} of the gains reported; floor share at worst "
        f"{s['floor_share_min']:.0%} ({effect} among the gains of effect); "
        f"worst error {percent(s['worst_error'])} ({s['wrong']} beyond 25 %); "
        f"cost gradient {s['cost_gradient_forward_runs_median']:.1f} forward runs (median)"
    )
    print(f"report: {args.out / 'audit.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
