"""``workbench`` entry point: a registry of small command objects, ``main() -> int``."""

from __future__ import annotations

import argparse
import errno
import importlib
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path

from workbench import __version__
from workbench.cli.base import Command
from workbench.cli.options import OneLineParser
from workbench.errors import DivergenceError, InputError
from workbench.io import check_output_file, check_output_folder

EXIT_INPUT = 2  # bad study file, gain or command line
EXIT_DIVERGED = 3  # the simulation left the model's domain
EXIT_INTERNAL = 1
# the destinations commands write to, checked before any work: a file (--json) or a folder (--out)
OUTPUT_FILES = ("json", "trajectory")
OUTPUT_FOLDERS = ("out", "plots", "report")
# the machine's faults, not the program's: exit 2 naming the path
ENVIRONMENT_ERRNOS = frozenset(
    {
        errno.ENOSPC,
        errno.EDQUOT,
        errno.EIO,
        errno.EROFS,
        errno.EACCES,
        errno.EPERM,
        errno.ENAMETOOLONG,
        errno.EISDIR,
        errno.ENOTDIR,
        errno.EEXIST,
    }
)

# name -> "module:Class".  Only the command that runs is imported (matplotlib, optuna and
# scipy.optimize cost about a second together); --help and unknown commands load them all.
COMMANDS: dict[str, str] = {
    "reproduce": "workbench.cli.reproduce:Reproduce",
    "simulate": "workbench.cli.simulate:Simulate",
    "compare": "workbench.cli.compare:Compare",
    "montecarlo": "workbench.cli.montecarlo:MonteCarlo",
    "sensitivity": "workbench.cli.sensitivity:Sensitivity",
    "tune": "workbench.cli.tune:Tune",
    "certify": "workbench.cli.certify:Certify",
    "check": "workbench.cli.check:Check",
    "bench": "workbench.cli.bench:Bench",
    "gains": "workbench.cli.gains:Gains",
    "export": "workbench.cli.export:Export",
}


def load(name: str) -> Command:
    module, cls = COMMANDS[name].split(":")
    command: Command = getattr(importlib.import_module(module), cls)()
    return command


def parser(names: Sequence[str] | None = None) -> argparse.ArgumentParser:
    top = OneLineParser(prog="workbench", description="CasADi workbench for the NTSM-DSC quadrotor controller")
    top.add_argument("--debug", action="store_true", help="show tracebacks")
    top.add_argument("--version", action="version", version=f"workbench {__version__}")
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in names or COMMANDS:
        cmd = load(name)
        p = sub.add_parser(cmd.name, help=cmd.help, description=cmd.help)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks")
        cmd.add_arguments(p)
        p.set_defaults(handler=cmd)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["--version"]:  # without loading every command
        print(f"workbench {__version__}")
        return 0
    chosen = next((a for a in argv if not a.startswith("-")), None)
    only = [chosen] if chosen in COMMANDS and not ({"-h", "--help"} & set(argv[: argv.index(chosen)])) else None
    try:
        args = parser(only).parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a bad command line (2, one line already printed)
        return int(exc.code or 0)
    try:
        check_outputs(args)
        return int(args.handler.run(args))
    except InputError as exc:
        return _fail(args, f"error: {exc}", EXIT_INPUT)
    except OSError as exc:
        if exc.errno not in ENVIRONMENT_ERRNOS or exc.filename is None:
            return _internal(args, exc)
        return _fail(args, f"error: {exc.filename}: {exc.strerror}", EXIT_INPUT)
    except DivergenceError as exc:
        return _fail(args, f"diverged: {exc}", EXIT_DIVERGED)
    except BrokenPipeError:  # output piped into e.g. `head`
        return 0
    except KeyboardInterrupt:
        return _fail(args, "interrupted", 130)
    except Exception as exc:  # noqa: BLE001 -- a bug: still one line unless --debug
        return _internal(args, exc)


def check_outputs(args: argparse.Namespace) -> None:
    """Refuse an output flag (``--json FILE``, ``--out DIR``, …) that could not be written, before the run."""
    for name in OUTPUT_FILES + OUTPUT_FOLDERS:
        path = getattr(args, name, None)
        if isinstance(path, Path):
            check = check_output_file if name in OUTPUT_FILES else check_output_folder
            check(path, f"--{name}")


def _internal(args: argparse.Namespace, exc: BaseException) -> int:
    return _fail(args, f"internal error: {type(exc).__name__}: {exc} (rerun with --debug)", EXIT_INTERNAL)


def _fail(args: argparse.Namespace, message: str, code: int) -> int:
    if getattr(args, "debug", False):
        traceback.print_exc()
    print(f"workbench: {message}", file=sys.stderr)
    return code


def entry() -> None:
    sys.exit(main())
