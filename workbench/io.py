"""Atomic file output: a crash never leaves a half-written result."""

from __future__ import annotations

import fcntl
import hashlib
import io
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Collection, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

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
TAG_HEX = 8  # hex digits of sha256(name) appended to a name that had to be changed: 2**32 names apart


def safe_folder(parent: Path, name: str, field: str) -> Path:
    """``parent / slug(name)``, guaranteed inside ``parent``; a name with no usable character is an InputError.

    A name that is not already a clean folder name gets ``-`` and the first hex digits of its sha256,
    so two names that reduce alike (``../x``, ``~/x``) never share a folder (docs/cli.md, "Report folders"):

    >>> safe_folder(Path("reports/tune"), "paper-4.1", "name").as_posix()
    'reports/tune/paper-4.1'
    >>> [safe_folder(Path("r"), n, "name").name for n in ("../x", "~/x")]
    ['x-d6b96a97', 'x-a46d2df6']
    """
    slug = _UNSAFE.sub("-", name).lstrip(_LEADING).rstrip("-")
    if not slug:
        raise InputError(f"{field} {name!r}: no letter or digit to name a folder under {parent}/ (use --out)")
    if slug != name:
        slug = f"{slug}-{hashlib.sha256(name.encode(errors='surrogatepass')).hexdigest()[:TAG_HEX]}"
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


# Report sets (docs/outputs.md#report-sets): a folder of files that belong together is written into a
# staging folder beside it, then swapped in; one process at a time per folder, under a lock file.
STAGED, ASIDE, DOOMED, LOCK, READY = ".new", ".old", ".del", ".lock", ".ready"  # suffixes of the hidden ``.<name><suffix>``
SET, MEMBERS = ".set", "members.json"  # staged_files: the hidden ``.set.*`` inside the folder, its list of names


def _sibling(folder: Path, suffix: str) -> Path:
    return folder.parent / f".{folder.name}{suffix}"


@contextmanager
def folder_lock(path: Path, label: str, wait: bool = False) -> Iterator[None]:
    """Hold the lock file ``path`` (fcntl; released and removed on exit) for the output ``label`` (e.g.
    ``--out reports/paper``); another process holding it is an InputError naming its pid, or, with
    ``wait``, is waited for."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fh: IO[str] = open(path, "a+")  # noqa: SIM115 -- closed below, or held until the block ends
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            fh.seek(0)
            pid = fh.read().strip() or "?"
            fh.close()
            raise InputError(f"{label}: another process (pid {pid}) is writing this folder; wait for it or use another") from None
        try:  # the holder before us may have removed the file: lock the one at the path
            same = os.stat(path).st_ino == os.fstat(fh.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        fh.close()
    try:
        fh.truncate(0)
        fh.write(str(os.getpid()))
        fh.flush()
        yield
    finally:
        path.unlink(missing_ok=True)  # still ours: nobody else can lock it while we hold it
        fh.close()


def _everything(folder: Path) -> Collection[str]:
    return os.listdir(folder)


def recover_folder(folder: Path, made: Callable[[Path], Collection[str]] = _everything) -> None:
    """Undo what a killed :func:`staged_folder` left (call under :func:`folder_lock`): a staging folder is
    removed; an old set put aside goes back in place when ``folder`` is missing, else it gives the new one
    the entries that are not ``made`` by the set, and is removed."""
    staged, aside, doomed = _sibling(folder, STAGED), _sibling(folder, ASIDE), _sibling(folder, DOOMED)
    shutil.rmtree(staged, ignore_errors=True)
    shutil.rmtree(doomed, ignore_errors=True)
    if not aside.is_dir():
        return
    if not os.path.lexists(folder):
        os.rename(aside, folder)
        return
    set_entries = set(made(aside))
    for entry in os.listdir(aside):
        if entry not in set_entries and not os.path.lexists(folder / entry):
            os.rename(aside / entry, folder / entry)
    os.rename(aside, doomed)  # only the old set is left in it: a kill while deleting cannot mix it in again
    shutil.rmtree(doomed)


@contextmanager
def staged_folder(folder: Path, made: Callable[[Path], Collection[str]] = _everything, flag: str = "--out") -> Iterator[Path]:
    """Yield a fresh staging folder beside ``folder`` to write a whole set into; when the block ends
    normally, swap it in: the old folder is renamed aside, the new one renamed in, the old one's entries
    that its set did not make (``made(old)``: the set's names) moved over, the old one deleted.  An
    exception removes the staging folder and leaves ``folder`` as it was.  Holds :func:`folder_lock`
    throughout: a second process is refused (docs/outputs.md#report-sets).  A mount point, the working
    folder or a folder above it cannot be renamed aside: an InputError.
    """
    given, folder = folder, Path(os.path.realpath(folder))  # a symbolic link: swap the folder it names
    if os.path.ismount(folder) or Path.cwd().resolve().is_relative_to(folder):  # renamed, it would take the mount or cwd
        where = "a mount point" if os.path.ismount(folder) else "the working folder or one that holds it"
        raise InputError(f"{flag} {given}: is {where}, which a report set cannot replace; use a folder inside it")
    staged, aside = _sibling(folder, STAGED), _sibling(folder, ASIDE)
    with folder_lock(_sibling(folder, LOCK), f"{flag} {given}"):
        recover_folder(folder, made)
        staged.mkdir()
        try:
            yield staged
            if folder.is_dir():
                shutil.copymode(folder, staged)
                os.rename(folder, aside)
        except BaseException:
            shutil.rmtree(staged, ignore_errors=True)
            raise
        os.rename(staged, folder)
        recover_folder(folder, made)


@contextmanager
def staged_files(folder: Path, names: Iterable[str], flag: str = "--out") -> Iterator[Path]:
    """The same for a set of files ``names`` inside ``folder``, beside files that are not part of it (a
    database): written into ``<folder>/.set.new``, renamed to ``.set.ready`` when whole (the commit), then
    each file moved into place and the set's files the new one lacks removed.  A kill before the commit
    leaves the old set; after it, the next call finishes the moves before anything else.  Waits for
    another process writing the same set.
    """
    staged, ready = folder / f"{SET}{STAGED}", folder / f"{SET}{READY}"
    names = list(names)
    folder.mkdir(parents=True, exist_ok=True)
    with folder_lock(folder / f"{SET}{LOCK}", f"{flag} {folder}", wait=True):
        if ready.is_dir():
            _move_set(ready, folder)
        shutil.rmtree(staged, ignore_errors=True)
        staged.mkdir()
        try:
            yield staged
        except BaseException:
            shutil.rmtree(staged, ignore_errors=True)
            raise
        members = [n for n in names if (staged / n).exists()]
        (staged / MEMBERS).write_text(json.dumps({"all": names, "new": members}))
        os.rename(staged, ready)
        _move_set(ready, folder)


def _move_set(ready: Path, folder: Path) -> None:
    """Move a committed set into place (again, after a kill: each step can be repeated)."""
    members = json.loads((ready / MEMBERS).read_text())
    for name in members["all"]:
        if name not in members["new"]:
            (folder / name).unlink(missing_ok=True)
        elif (ready / name).exists():
            os.replace(ready / name, folder / name)
    shutil.rmtree(ready)
