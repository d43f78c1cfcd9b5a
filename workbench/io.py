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
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename is None:  # a failed write (a full disk) names no file: name the one meant
            raise OSError(exc.errno, exc.strerror, str(path)) from exc
        raise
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
NAME_MAX = 255  # bytes in one path component on Linux, macOS and Windows file systems


def safe_folder(parent: Path, name: str, field: str) -> Path:
    """``parent / slug(name)``, guaranteed inside ``parent``; a name with no usable character is an InputError.

    Example: ``safe_folder(Path("reports/tune"), "../paper", "study name")`` is
    ``reports/tune/paper``; ``"x/../../y"`` gives ``reports/tune/x-..-..-y``; ``".."`` is refused.
    """
    slug = _UNSAFE.sub("-", name).lstrip(_LEADING).rstrip("-")
    if not slug:
        raise InputError(f"{field} {name!r}: no letter or digit to name a folder under {parent}/ (use --out)")
    if len(slug.encode()) > NAME_MAX:
        raise InputError(f"{field} {name[:40]!r}…: {len(slug)} characters, a folder name has at most {NAME_MAX} (use --out)")
    folder = parent / slug
    if folder.resolve().parent != parent.resolve():  # cannot happen after the slug; checked anyway
        raise InputError(f"{field} {name!r}: would be written outside {parent}/")
    return folder


def check_output_file(path: Path, flag: str) -> None:
    """Refuse, before any work, a file output that cannot be written: a folder, a dangling symbolic
    link, a name too long, a parent that is a file or not writable (missing parents are created).

    >>> check_output_file(Path("/"), "--json")
    Traceback (most recent call last):
    ...
    workbench.errors.InputError: --json /: is a folder, not a file
    """
    if path.is_dir():
        raise InputError(f"{flag} {path}: is a folder, not a file")
    if path.exists() and not path.is_file():  # a device or a pipe: the atomic rename would replace it
        raise InputError(f"{flag} {path}: is not a regular file (it would be replaced)")
    _check_path(path, flag)
    _check_writable_parent(path.parent, flag, path)


def check_output_folder(path: Path, flag: str) -> None:
    """Refuse, before any work, a folder output that cannot be written: an existing file, a dangling
    symbolic link, a name too long, a folder (or nearest existing parent) that is not writable."""
    if os.path.lexists(path) and not path.is_dir():
        raise InputError(f"{flag} {path}: is a file, not a folder" if path.exists() else f"{flag} {path}: {_dangling(path)}")
    _check_path(path, flag)
    _check_writable_parent(path, flag, path)


def _dangling(path: Path) -> str:
    return f"is a dangling symbolic link (to {os.readlink(path)})"


def _check_path(path: Path, flag: str) -> None:
    if path.is_symlink() and not path.exists():
        raise InputError(f"{flag} {path}: {_dangling(path)}")
    for part in path.parts:
        if len(part.encode()) > NAME_MAX:
            raise InputError(f"{flag} {str(path)[:60]}…: a name of {len(part)} characters, at most {NAME_MAX} allowed")


def _check_writable_parent(folder: Path, flag: str, path: Path) -> None:
    """The nearest existing ancestor of ``folder`` (itself included) is a writable folder."""
    existing = folder
    while not os.path.lexists(existing) and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise InputError(f"{flag} {path}: {existing} is not a folder" + (f" ({_dangling(existing)})" if existing.is_symlink() else ""))
    if not os.access(existing, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {path}: folder {existing} is not writable")
