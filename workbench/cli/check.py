"""``workbench check``: mechanical derivation checks of the paper and self-checks of the implementation."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from workbench.io import atomic_write_json, staged_folder
from workbench.paper.checks import check_ids, run_checks
from workbench.paper.checks.report import table, write_report
from workbench.paper.checks.resources import PAPER_STUDY
from workbench.provenance import provenance
from workbench.resources import resolve_study

DEFAULT_REPORT = Path("reports/checks")
REPORT_FILES = ("index.md", "index.html")  # what write_report writes: the set replaced as one


class Check:
    name = "check"
    help = (
        "check the paper's derivations mechanically (findings) and our implementation against them "
        "(self-checks); exit 1 only if a self-check fails"
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--json", type=Path, metavar="FILE", help="write every check record and a summary")
        parser.add_argument(
            "--report", type=Path, metavar="DIR", default=DEFAULT_REPORT, help=f"write index.md and index.html (default {DEFAULT_REPORT})"
        )
        parser.add_argument("--no-report", action="store_true", help="do not write the report")
        parser.add_argument(
            "--strict", action="store_true", help="also fail on self-check warnings (inconclusive or conditional self-checks)"
        )
        parser.add_argument(
            "--only", action="append", metavar="PATTERN", help="run only checks whose id matches this glob (repeatable), e.g. 'theorem1.*'"
        )
        parser.add_argument(
            "--study", type=Path, default=None, help=f"study of the simulation checks, a file or a shipped name (default {PAPER_STUDY})"
        )
        parser.add_argument("--list", action="store_true", help="list the check ids and exit")

    def run(self, args: argparse.Namespace) -> int:
        if args.list:
            print("\n".join(check_ids()))
            return 0
        report = run_checks(None if args.study is None else resolve_study(args.study), args.only)
        print(table(report))
        if args.json is not None:
            atomic_write_json(args.json, report.to_json(provenance(report.study_sha256)))
            print(f"json: {args.json}")
        if not args.no_report:
            # the whole set or none of it (docs/outputs.md#report-sets); other files in the folder are kept
            with staged_folder(args.report, made=lambda old: REPORT_FILES, flag="--report") as stage:
                written = write_report(stage, report)
            for path in written:
                print(f"report: {args.report / path.name}")
        if report.self_checks_pass(strict=args.strict):
            return 0
        print(
            f"workbench check: self-checks {'did not all hold' if args.strict else 'failed'}: {', '.join(report.failures())}",
            file=sys.stderr,
        )
        return 1
