"""``workbench check``: mechanical derivation checks of the paper and self-checks of the implementation."""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

from workbench.checks.registry import REGISTRY, run, select
from workbench.checks.report import table, write_json, write_report
from workbench.checks.resources import PAPER_STUDY, Resources, default_study
from workbench.errors import InputError
from workbench.provenance import provenance
from workbench.resources import resolve_study

DEFAULT_REPORT = Path("reports/checks")


class Check:
    name = "check"
    help = ("check the paper's derivations mechanically (findings) and our implementation against them "
            "(self-checks); exit 1 only if a self-check fails")

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--json", type=Path, metavar="FILE", help="write every check record and a summary")
        parser.add_argument("--report", type=Path, metavar="DIR", default=DEFAULT_REPORT,
                            help=f"write index.md and index.html (default {DEFAULT_REPORT})")
        parser.add_argument("--no-report", action="store_true", help="do not write the report")
        parser.add_argument("--strict", action="store_true",
                            help="also fail on self-check warnings (inconclusive or conditional self-checks)")
        parser.add_argument("--only", action="append", metavar="PATTERN",
                            help="run only checks whose id matches this glob (repeatable), e.g. 'theorem1.*'")
        parser.add_argument("--study", type=Path, default=None,
                            help=f"study of the simulation checks, a file or a shipped name (default {PAPER_STUDY})")
        parser.add_argument("--list", action="store_true", help="list the check ids and exit")

    def run(self, args: argparse.Namespace) -> int:
        if args.list:
            print("\n".join(i for i, _ in REGISTRY))
            return 0
        entries = select(args.only)
        if not entries:
            raise InputError(f"--only {' '.join(args.only)}: no check id matches (see workbench check --list)")
        study = resolve_study(args.study) if args.study is not None else default_study()
        result = run(Resources(study_path=study), entries)
        print(table(result))
        if args.json is not None:
            digest = hashlib.sha256(study.read_bytes()).hexdigest() if study.is_file() else ""
            write_json(args.json, result, provenance(digest))
            print(f"json: {args.json}")
        if not args.no_report:
            for path in write_report(args.report, result):
                print(f"report: {path}")
        if result.self_checks_pass(strict=args.strict):
            return 0
        bad = [c.id for c in result.checks if c.kind == "self" and c.verdict != "holds"] + [i for i, _ in result.errors]
        print(f"workbench check: self-checks {'did not all hold' if args.strict else 'failed'}: {', '.join(bad)}",
              file=sys.stderr)
        return 1
