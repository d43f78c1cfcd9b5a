"""Atomic file output: a crash never leaves a half-written result."""

from __future__ import annotations

import io
import json
import os
import re
import tempfile
from pathlib import Path
from typing import Any

from workbench.errors import InputError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write to a temporary file in the same folder, then rename over ``path`` (ordinary permissions)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def atomic_savefig(fig: Any, path: str | Path, dpi: int) -> None:
    """A matplotlib figure as PNG, atomically (rendered in memory, then renamed into place)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    atomic_write_bytes(path, buf.getvalue())


# a folder name taken from a study's contents: letters, digits, '.', '_', '-'; never '.', '..' or hidden
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_LEADING = "._-"


def safe_folder(parent: Path, name: str, field: str) -> Path:
    """``parent / slug(name)``, guaranteed inside ``parent``; a name with no usable character is an InputError.

    Example: ``safe_folder(Path("reports/tune"), "../paper", "study name")`` is
    ``reports/tune/paper``; ``"x/../../y"`` gives ``reports/tune/x-..-..-y``; ``".."`` is refused.
    """
    slug = _UNSAFE.sub("-", name).lstrip(_LEADING).rstrip("-")
    if not slug:
        raise InputError(f"{field} {name!r}: no letter or digit to name a folder under {parent}/ (use --out)")
    folder = parent / slug
    if folder.resolve().parent != parent.resolve():  # cannot happen after the slug; checked anyway
        raise InputError(f"{field} {name!r}: would be written outside {parent}/")
    return folder
