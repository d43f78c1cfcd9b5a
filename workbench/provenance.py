"""What produced a result: package versions, machine, study hash, command line."""

from __future__ import annotations

import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

PACKAGES: tuple[str, ...] = ("workbench", "casadi", "numpy", "scipy", "matplotlib", "optuna")


def versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> dict[str, str]:
    """The operating system and processor of this machine (``platform``)."""
    return {"platform": platform.platform(), "processor": platform.machine()}


def command() -> list[str]:
    """The command line, with the program named ``workbench`` (not the path of this machine's script).

    Example: ``/home/u/.venv/bin/workbench simulate s.toml`` gives ``["workbench", "simulate", "s.toml"]``.
    """
    program = Path(sys.argv[0]).name if sys.argv else ""
    named = "workbench" if program in ("workbench", "__main__.py", "-m") else program
    return [named, *sys.argv[1:]]


def provenance(study_sha256: str, **extra: Any) -> dict[str, Any]:
    return {
        "versions": versions(),
        "study_sha256": study_sha256,
        "machine": machine(),
        "command": command(),
        **extra,
    }


def portable_provenance(study_sha256: str, **extra: Any) -> dict[str, Any]:
    """:func:`provenance` without the machine: what a committed file records, the same on every machine.

    >>> sorted(portable_provenance("abc", seed=0))
    ['command', 'seed', 'study_sha256', 'versions']
    """
    return {k: v for k, v in provenance(study_sha256, **extra).items() if k != "machine"}
