"""``workbench sensitivity-audit``: the reported gradients against central secants of the unmodified loop
over the corpus of studies (issue 11); writes ``reports/sensitivity/audit.md`` and ``audit.json``."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from workbench.analysis.sensitivity import LINEARISED, METHODS
from workbench.analysis.sensitivity_audit import CORPUS, audit_corpus
from workbench.cli.options import count
from workbench.cli.sensitivity import available_threads
from workbench.io import atomic_write_bytes, atomic_write_json
from workbench.provenance import provenance
from workbench.reports.sensitivity_audit_page import markdown, percent

DEFAULT_OUT = Path("reports/sensitivity")
QUICK_DURATION = 4.0  # s: --quick runs every case on this horizon (transients over, errors at round-off)


class SensitivityAudit:
    name = "sensitivity-audit"
    help = "reported gradients vs central secants (0.5 and 2 percent steps) of the unmodified loop over a corpus"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"report folder (default {DEFAULT_OUT})")
        parser.add_argument("--quick", action="store_true", help=f"every case on {QUICK_DURATION:g} s")
        parser.add_argument("--threads", type=count, default=None, help="threads for the secant batches")
        parser.add_argument("--method", choices=METHODS, default=LINEARISED,
                            help=f"the method audited (default {LINEARISED})")

    def run(self, args: argparse.Namespace) -> int:
        corpus = tuple(dataclasses.replace(c, duration=QUICK_DURATION) for c in CORPUS) if args.quick else CORPUS
        audit = audit_corpus(corpus, threads=args.threads or available_threads(), method=args.method)
        doc = {"summary": audit.summary(), "cases": [{"summary": c.summary(), "gains": c.rows(), "width_scan": c.scan_summary()}
                                                  for c in audit.cases],
               "provenance": provenance("")}
        args.out.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(args.out / "audit.md", markdown(audit).encode())
        atomic_write_json(args.out / "audit.json", doc)
        s = audit.summary()
        effect = "-" if s["effect_share_min"] is None else f"{s['effect_share_min']:.0%}"
        print(f"{s['cases']} studies: {s['share_reported']:.0%} of the gains reported; floor share at worst "
              f"{s['floor_share_min']:.0%} ({effect} among the gains of effect); "
              f"worst error {percent(s['worst_error'])} ({s['wrong']} beyond 25 %); "
              f"cost gradient {s['cost_gradient_forward_runs_median']:.1f} forward runs (median)")
        print(f"report: {args.out / 'audit.md'}")
        return 0
