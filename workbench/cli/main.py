"""``workbench`` entry point: a registry of small command objects, ``main() -> int``."""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Sequence

from workbench.cli.base import Command
from workbench.cli.bench import Bench
from workbench.cli.check import Check
from workbench.cli.compare import Compare
from workbench.cli.gains import Gains
from workbench.cli.montecarlo import MonteCarlo
from workbench.cli.reproduce import Reproduce
from workbench.cli.sensitivity import Sensitivity
from workbench.cli.simulate import Simulate
from workbench.cli.tune import Tune
from workbench.errors import DivergenceError, InputError

EXIT_INPUT = 2  # bad study file, gain or command line
EXIT_DIVERGED = 3  # the simulation left the model's domain
EXIT_INTERNAL = 1

COMMANDS: tuple[Command, ...] = (Reproduce(), Simulate(), Compare(), MonteCarlo(), Sensitivity(), Tune(), Check(), Bench(), Gains())


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="workbench", description="CasADi workbench for the NTSM-DSC quadrotor controller")
    top.add_argument("--debug", action="store_true", help="show tracebacks")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for cmd in COMMANDS:
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        cmd.add_arguments(p)
        p.set_defaults(handler=cmd)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return int(args.handler.run(args))
    except InputError as exc:
        return _fail(args, f"error: {exc}", EXIT_INPUT)
    except DivergenceError as exc:
        return _fail(args, f"diverged: {exc}", EXIT_DIVERGED)
    except BrokenPipeError:  # output piped into e.g. `head`
        return 0
    except KeyboardInterrupt:
        return _fail(args, "interrupted", 130)
    except Exception as exc:  # a bug: still one line unless --debug
        return _fail(args, f"internal error: {type(exc).__name__}: {exc} (rerun with --debug)", EXIT_INTERNAL)


def _fail(args: argparse.Namespace, message: str, code: int) -> int:
    if getattr(args, "debug", False):
        traceback.print_exc()
    print(f"workbench: {message}", file=sys.stderr)
    return code


def entry() -> None:
    sys.exit(main())
