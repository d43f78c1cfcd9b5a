"""Arguments shared by several commands."""

from __future__ import annotations

import argparse
from pathlib import Path

from workbench.study.overrides import apply_gains_file
from workbench.study.schema import Study, load_study


def add_gains_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--gains", type=Path, metavar="FILE", help="TOML fragment with [controller.gains] / [baseline.gains] applied over the study"
    )


def load_with_gains(args: argparse.Namespace) -> Study:
    study = load_study(args.study)
    return study if args.gains is None else apply_gains_file(study, args.gains)
