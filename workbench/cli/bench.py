"""``workbench bench``: the benchmarks of a checkout (its ``benchmarks/`` folder, not installed), run and printed."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from types import ModuleType

import workbench
from workbench.cli.options import count
from workbench.errors import InputError
from workbench.io import atomic_write_json

PAPER_STUDY = Path("paper")  # the shipped study of that name (workbench.resources)
BENCHMARKS = Path(workbench.__file__).resolve().parents[1] / "benchmarks"  # beside the package in a checkout


def benchmarks_runner(folder: Path | None = None) -> ModuleType:
    """``benchmarks.runner`` of the checkout that holds ``folder`` (default :data:`BENCHMARKS`); an
    :class:`InputError` naming where the benchmarks are when the package is installed without them.

    >>> benchmarks_runner(Path("/nowhere/benchmarks"))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    workbench.errors.InputError: bench: the benchmarks are not installed with the package; they are ...
    """
    folder = BENCHMARKS if folder is None else folder
    if not (folder / "__init__.py").is_file():
        raise InputError(
            "bench: the benchmarks are not installed with the package; they are the benchmarks/ folder "
            "of the source repository: run `workbench bench` or `python -m benchmarks` from a checkout"
        )
    root = str(folder.parent)
    if root not in sys.path:
        sys.path.insert(0, root)
    return importlib.import_module(f"{folder.name}.runner")


def sections_of(text: str, known: tuple[str, ...]) -> tuple[str, ...]:
    """The sections named in ``--only`` (comma-separated), each one of ``known``.

    >>> sections_of("lanes, tuning", ("lanes", "tuning", "cli"))
    ('lanes', 'tuning')
    >>> sections_of("lane", ("lanes",))
    Traceback (most recent call last):
    workbench.errors.InputError: bench --only: unknown section 'lane'; the sections are lanes
    """
    names = tuple(n.strip() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        raise InputError(f"bench --only: unknown section {(unknown or [text])[0]!r}; the sections are {', '.join(known)}")
    return names


class Bench:
    name = "bench"
    help = (
        "time the compiled simulation against numpy RK4 and scipy RK45, the exact gradient against "
        "finite differences, Monte Carlo threads, CLI cold/warm start, memory against the horizon "
        "(from a checkout: its benchmarks/ folder)"
    )

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("study", type=Path, nargs="?", default=PAPER_STUDY, help="study file or shipped name (default: paper)")
        parser.add_argument("--json", type=Path, metavar="FILE", help="write every number")
        parser.add_argument("--quick", action="store_true", help="one run per median, shorter baselines, horizons 10 and 30 s only")
        parser.add_argument("--repeats", type=count, metavar="N", help="runs per median (default 3, 1 with --quick)")
        parser.add_argument(
            "--only", metavar="SECTIONS", help="comma-separated sections (e.g. lanes,tuning); the calibration and the simulation always run"
        )

    def run(self, args: argparse.Namespace) -> int:
        runner = benchmarks_runner()
        sections = None if args.only is None else sections_of(args.only, runner.SECTIONS)
        res = runner.run_bench(
            args.study,
            repeats=args.repeats,
            quick=args.quick,
            say=lambda s: print(f"bench: {s} ...", file=sys.stderr, flush=True),
            sections=sections,
        )
        print(runner.format_table(res))
        if args.json is not None:
            atomic_write_json(args.json, res)
            print(f"json: {args.json}")
        return 0
