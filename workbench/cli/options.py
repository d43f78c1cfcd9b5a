"""The flags that change a horizon, a number of runs or a seed: parsed and validated in one place.

Every command declares them through these types, so a bad value is refused the same way
everywhere: exit 2 and one line (``workbench.cli.main`` makes argparse's errors one line).
A horizon is checked against the study's ``dt`` once the study is loaded
(:func:`workbench.study.overrides.with_duration`).
"""

from __future__ import annotations

import argparse
import math

from workbench.study.schema import MAX_RUNS

SEED_MAX = 2**32 - 1  # optuna's samplers and numpy's RandomState take seeds in [0, 2**32)

__all__ = ["SEED_MAX", "add_duration", "add_runs", "add_seed", "count", "duration", "probability", "runs", "seed", "trials"]


def duration(text: str) -> float:
    """``--duration S``: a finite number of seconds > 0.  Example: ``duration("2.5") == 2.5``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds > 0, got {text!r}")
    return value


def _integer(text: str, low: int, high: int | None) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < low or (high is not None and value > high):
        bound = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise argparse.ArgumentTypeError(f"must be an integer {bound}, got {value}")
    return value


def runs(text: str) -> int:
    """``--runs N``: Monte Carlo runs, as ``[montecarlo] runs``.  Example: ``runs("50") == 50``."""
    return _integer(text, 1, MAX_RUNS)


def seed(text: str) -> int:
    """``--seed S``: an integer in [0, 2**32).  Example: ``seed("2021") == 2021``."""
    return _integer(text, 0, SEED_MAX)


def probability(text: str) -> float:
    """``--probability P``, ``--confidence C``: a number in (0, 1].  Example: ``probability("0.95") == 0.95``."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and 0.0 < value <= 1.0):
        raise argparse.ArgumentTypeError(f"must be a number in (0, 1], got {text!r}")
    return value


def count(text: str) -> int:
    """A count >= 1 (trials, workers, threads, repeats).  Example: ``count("4") == 4``."""
    return _integer(text, 1, None)


def trials(text: str) -> int:
    """``--trials N``: search trials, >= 0 (0: refinement from the study's own gains only).
    Example: ``trials("0") == 0``."""
    return _integer(text, 0, None)


def add_duration(parser: argparse.ArgumentParser, help: str = "override the horizon (s)") -> None:
    parser.add_argument("--duration", type=duration, default=None, metavar="S", help=help)


def add_runs(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--runs", type=runs, default=None, metavar="N", help=help)


def add_seed(parser: argparse.ArgumentParser, help: str) -> None:
    parser.add_argument("--seed", type=seed, default=None, metavar="S", help=help)


class OneLineParser(argparse.ArgumentParser):
    """argparse, with a command-line error as one line (``workbench tune: --seed: must be …``), exit 2."""

    # argparse declares error() -> NoReturn; this one exits too (self.exit), typed as the base's callers use it
    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")
