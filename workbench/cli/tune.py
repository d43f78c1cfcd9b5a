"""``workbench tune STUDY``: optuna search under the paper's constraints, then gradient refinement."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.analysis.certificate import DEFAULT_DRAWS
from workbench.application.tune import default_out, default_storage, no_feasible_message, tune
from workbench.application.tune_report import GAINS_FILE, REPORT_HTML, write_report
from workbench.application.tune_result import TuneResult
from workbench.cli.certify import EXIT_NOT_CERTIFIED, verdict_line
from workbench.cli.common import add_gains_argument, load_with_gains
from workbench.cli.options import add_duration, add_seed, count, trials
from workbench.io import atomic_write_json
from workbench.reports.progress import ProgressBar
from workbench.reports.tables import certificate_table
from workbench.tuning.report import bound_warnings
from workbench.tuning.storage import sqlite_path

EXIT_NO_FEASIBLE = 4  # no trial met every constraint: no tuned gains
EXIT_INTERRUPTED = 130  # Ctrl-C: every finished trial is saved


class Tune:
    name = "tune"
    help = "tune the gains of [tuning.gains] with optuna (TPE/CMA-ES/NSGA-II) and exact-gradient refinement"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, help="study file with a [tuning] section")
        parser.add_argument(
            "--trials", type=trials, default=None, help="total search trials, 0: refinement only (default: [tuning] trials)"
        )
        parser.add_argument("--storage", default=None, help="optuna storage URL (default: SQLite in the report folder)")
        parser.add_argument("--study-name", default=None, help="optuna study name (default: the study's name)")
        parser.add_argument("--workers", type=count, default=1, help="trials evaluated together, one thread each")
        add_seed(parser, "sampler seed (default: [tuning] seed)")
        parser.add_argument("--out", type=Path, default=None, help="report folder (default reports/tune/NAME)")
        add_duration(parser)
        parser.add_argument("--json", type=Path, metavar="FILE", help="best value, best gains, trials by state, wall time")
        parser.add_argument("--refine-only", action="store_true", help="no search: refine from the study's own gains (same as --trials 0)")
        parser.add_argument(
            "--multistart", type=count, default=None, metavar="K", help="refinement starts (default: [tuning] refine_starts)"
        )
        parser.add_argument(
            "--certify-draws",
            type=trials,
            default=DEFAULT_DRAWS,
            metavar="N",
            help=f"held-out draws certifying the tuned gains under [tuning.constraints] (default {DEFAULT_DRAWS}; 0: none)",
        )
        parser.add_argument(
            "--fresh", action="store_true", help="start a new optuna study: the SQLite database is first moved aside to optuna.db.TIME.bak"
        )
        add_gains_argument(parser)

    def run(self, args: argparse.Namespace) -> int:
        study = load_with_gains(args)
        out = args.out or default_out(study, args.study_name)
        storage = args.storage or default_storage(out)
        result = tune(
            study,
            storage=storage,
            trials=args.trials,
            seed=args.seed,
            multistart=args.multistart,
            refine_only=args.refine_only,
            duration=args.duration,
            workers=args.workers,
            study_name=args.study_name,
            progress=ProgressBar("tune"),
            refine_progress=ProgressBar("refine"),
            certify_draws=args.certify_draws,
            certify_progress=ProgressBar("certify"),
            fresh=args.fresh,
            on_set_aside=lambda aside: print(f"--fresh: moved {sqlite_path(storage)} aside to {aside}; a new optuna study starts"),
        )
        write_report(result, out)
        if args.json is not None:
            atomic_write_json(args.json, result.to_json())
        summarise(result, out)
        if result.interrupted:
            print("interrupted: every finished trial is saved; run the same command again to continue")
            return EXIT_INTERRUPTED
        if result.best_params is None:
            print(no_feasible_message(result))
            return EXIT_NO_FEASIBLE
        if result.certification is not None and not result.certification.certificate.certified:
            return EXIT_NOT_CERTIFIED
        return 0


def summarise(result: TuneResult, out: Path) -> None:
    """The lines ``tune`` prints: trials, costs, refinement, constrained requirements, warnings, files."""
    if result.stale_trials:
        print(f"failed {result.stale_trials} stale trial(s) of a worker that died (reason recorded)")
    print(f"optuna study {result.optuna_study!r} on {result.storage}: trials {dict(result.trials)}")
    print(f"cost: start {result.start_value}, best {result.best_value} ({result.wall_s:.1f} s)")
    if result.refine:
        r = result.refine
        print(
            f"refinement ({r.get('method', 'L-BFGS-B')}, {r.get('from', 'best trial')}, "
            f"{len(r.get('starts', [])) or 1} start(s)): {_value(r['start_value'])} -> {_value(r['end_value'])} "
            f"unsmoothed, in {r['evaluations']} evaluations; {r.get('message', '')}"
        )
    if result.requirements and result.spec.constraints:
        if result.spec.constraint_margin:
            print(
                f"constraints as tuned: {result.spec.constraint_margin:.0%} inside the declared bounds (constraint_margin); "
                "the certificate judges the declared ones"
            )
        for c in result.spec.constraints:
            q = result.requirements[c.name]
            print(
                f"requirement {c.name} {c.describe()}: start {_value(q['start'])} "
                f"({'pass' if q['start_pass'] else 'FAIL'}), tuned {_value(q['tuned'])} "
                f"({'pass' if q['tuned_pass'] else 'FAIL'})"
            )
    if result.certification is not None:
        cert = result.certification.certificate
        print(f"certificate of the tuned gains on {cert.draws} held-out draws ({result.certification.wall_s:.1f} s):")
        print(certificate_table(cert))
        if cert.scope():
            print(cert.scope())
        print(verdict_line(cert))
    for warning in bound_warnings(result.space, result.best_params):
        print(f"warning: {warning}")
    if result.best_params is not None:
        print(f"tuned gains: {out / GAINS_FILE} (use with --gains); report: {out / REPORT_HTML}")
    else:
        print(f"report: {out / REPORT_HTML}")


def _value(v: float | None) -> str:
    return "undefined" if v is None else f"{v:.4g}"
