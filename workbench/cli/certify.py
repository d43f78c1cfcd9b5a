"""``workbench certify STUDY --gains FILE``: the gains on held-out draws under the tuning conditions; exit 5 when not certified."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.analysis.certificate import DEFAULT_CONFIDENCE, DEFAULT_DRAWS, Certificate
from workbench.application.certify import MAX_DRAWS, certify
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, add_seed, count, probability
from workbench.io import atomic_write_json
from workbench.reports.certificate_figures import certificate_figures
from workbench.reports.progress import ProgressBar
from workbench.reports.tables import certificate_table

EXIT_NOT_CERTIFIED = 5  # some requirement's lower bound is below its probability


class Certify:
    name = "certify"
    help = "certify gains on held-out draws under the study's tuning conditions (exit 5: not certified)"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file with [tuning.constraints]")
        add_gains_argument(parser)
        parser.add_argument(
            "--draws", type=count, default=DEFAULT_DRAWS, metavar="N", help=f"held-out draws (default {DEFAULT_DRAWS}, at most {MAX_DRAWS})"
        )
        parser.add_argument(
            "--probability",
            type=probability,
            default=None,
            metavar="P",
            help="share of draws every requirement must hold on (default: each constraint's probability, else 0.95)",
        )
        parser.add_argument(
            "--confidence",
            type=probability,
            default=DEFAULT_CONFIDENCE,
            metavar="C",
            help=f"confidence of the Clopper–Pearson lower bound (default {DEFAULT_CONFIDENCE:g})",
        )
        add_seed(parser, "stream of the held-out run seeds (default: [tuning] seed)")
        parser.add_argument("--threads", type=count, default=None, help="threads (default: every core)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write the certificate and every draw's values")
        parser.add_argument("--plots", type=Path, metavar="DIR", help="write the certificate's figures (PNG)")
        add_duration(parser)

    def run(self, args: argparse.Namespace) -> int:
        result = certify(
            load_with_gains(args),
            draws=args.draws,
            probability=args.probability,
            confidence=args.confidence,
            seed=args.seed,
            duration=args.duration,
            threads=args.threads,
            progress=ProgressBar("certify"),
        )
        cert = result.certificate
        print(
            f"study {result.study.name}{'' if result.study.gains_file is None else f', gains {result.study.gains_file}'}: "
            f"{cert.draws} held-out draws under the tuning conditions; {result.wall_s:.2f} s"
        )
        print(certificate_table(cert))
        print(f"mean Σ RMSE over the draws (z in m + angles in deg): {result.sum_rmse:.4f}")
        if cert.scope():
            print(cert.scope())
        print(verdict_line(cert))
        if args.plots is not None:
            for path in certificate_figures(result.runs, result.nominal, cert, args.plots, result.rotor_limits):
                print(f"figure: {path}")
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
            print(f"json: {args.json}")
        return 0 if cert.certified else EXIT_NOT_CERTIFIED


def verdict_line(cert: Certificate) -> str:
    """The last line: the verdict and, when not certified, what to try (after :meth:`Certificate.scope`, if any)."""
    failed = f"; {cert.failed_runs} run(s) failed (counted as failing every requirement)" if cert.failed_runs else ""
    return f"{cert.verdict.upper()}: {cert.advice()}{failed}"
