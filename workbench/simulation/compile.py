"""The system C compiler and the on-disk cache of compiled libraries.

A library's name holds the sha256 of its C, the compiler (path and ``--version``), its flags and the
CasADi version (:func:`cache_key`): entries are never stale, only unused; writes are atomic.  Each
library's sha256 is kept beside it and checked before it is loaded: a corrupt entry is rebuilt.
Environment: ``WORKBENCH_CACHE`` (default ``~/.cache/workbench``), ``WORKBENCH_JIT=0`` (CasADi's VM
instead), ``WORKBENCH_CC`` (default ``cc``, else ``gcc``), ``WORKBENCH_CFLAGS`` (default ``-O1``).
Without a usable compiler, or if compiling fails, the caller uses the VM, with one warning line.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import shlex
import shutil
import struct
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TypeVar

import casadi as ca

ENV_CACHE = "WORKBENCH_CACHE"
ENV_JIT = "WORKBENCH_JIT"
ENV_CC = "WORKBENCH_CC"
ENV_CFLAGS = "WORKBENCH_CFLAGS"
DEFAULT_FLAGS: tuple[str, ...] = ("-O1",)
DEFAULT_COMPILERS: tuple[str, ...] = ("cc", "gcc")
# Always passed (not part of the choice, but part of the key).
BASE_FLAGS: tuple[str, ...] = ("-fPIC", "-shared")
CHECKSUM_SUFFIX = ".sha256"  # beside each library: its sha256, written after it
LOCK_SUFFIX = ".lock"  # beside each library: held while it is checked again and built
MISSING = "is missing"

T = TypeVar("T")


@dataclass(frozen=True)
class JitConfig:
    """Where and how to compile; ``compiler`` None means "no compiler: use the VM"."""

    enabled: bool
    cache_dir: Path
    compiler: str | None
    flags: tuple[str, ...] = DEFAULT_FLAGS

    @classmethod
    def from_env(cls) -> JitConfig:
        enabled = os.environ.get(ENV_JIT, "1").strip().lower() not in ("0", "false", "no", "off")
        cache = Path(os.environ.get(ENV_CACHE) or Path.home() / ".cache" / "workbench").expanduser()
        cc = os.environ.get(ENV_CC)
        compiler = shutil.which(cc) if cc else next(filter(None, map(shutil.which, DEFAULT_COMPILERS)), None)
        flags = tuple(shlex.split(os.environ[ENV_CFLAGS])) if os.environ.get(ENV_CFLAGS) else DEFAULT_FLAGS
        return cls(enabled=enabled, cache_dir=cache, compiler=compiler, flags=flags)


@dataclass(frozen=True)
class CompileEvent:
    """One request for a compiled library: what happened and how long it took."""

    name: str
    outcome: str  # "compiled" | "cached" | "vm" (disabled) | "fallback" (no compiler / failed)
    seconds: float
    path: Path | None = None
    instructions: int = 0


# Every call of this process, in order (read by `workbench bench` and the tests).
EVENTS: list[CompileEvent] = []
_warned: set[str] = set()
_lock = threading.Lock()


def warn(message: str) -> None:
    """One warning line on stderr, once per process."""
    if message not in _warned:
        _warned.add(message)
        print(f"workbench: warning: {message}", file=sys.stderr)


@lru_cache(maxsize=8)
def compiler_identity(compiler: str) -> str:
    """Resolved path and first ``--version`` line: a different compiler is a different key."""
    real = os.path.realpath(compiler)
    try:
        out = subprocess.run([compiler, "--version"], check=False, capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    return f"{real}\n{out.splitlines()[0] if out else ''}"


def cache_key(source: str, config: JitConfig) -> str:
    h = hashlib.sha256()
    for part in (source, compiler_identity(config.compiler or ""), *BASE_FLAGS, *config.flags, ca.CasadiMeta.version()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def _run(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _check(proc: subprocess.Popen, cmd: list[str]) -> None:
    _, err = proc.communicate()
    if proc.returncode != 0:
        tail = (err.strip().splitlines() or ["(no output)"])[-1]
        raise RuntimeError(f"{Path(cmd[0]).name} exited with {proc.returncode}: {tail}")


def _build(sources: tuple[str, ...], target: Path, config: JitConfig, link: tuple[str, ...] = ()) -> None:
    """Compile ``sources`` into the shared library ``target``, then write its checksum; both atomically
    (built in a temporary folder beside ``target``, moved into place with ``os.replace``); ``link``:
    further arguments after the objects (libraries, linker options).

    Several sources are compiled in parallel, one process each (gcc's time on generated code
    grows faster than its size), each with its own CasADi codegen prefix so that their
    internal symbols cannot clash, then linked.  Fixed file names in the temporary folder make
    the bytes a function of the sources and flags: two builds of one entry agree."""
    target.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix=f".{target.stem}-", dir=target.parent))
    c_files = [str(work / f"src-{i}.c") for i in range(len(sources))]
    objects = [str(work / f"src-{i}.o") for i in range(len(sources))]
    library = work / "library.so"
    try:
        for path, text in zip(c_files, sources):
            Path(path).write_text(text)
        cc = str(config.compiler)
        prefix = ("-DCASADI_CODEGEN_PREFIX",)
        compiles = [
            [cc, "-fPIC", "-c", *config.flags, *prefix, f"-DCODEGEN_PREFIX=wb{i}_", c, "-o", o]
            for i, (c, o) in enumerate(zip(c_files, objects))
        ]
        for proc, cmd in [(_run(cmd), cmd) for cmd in compiles]:
            _check(proc, cmd)
        cmd = [cc, *BASE_FLAGS, *config.flags, *objects, "-o", str(library), *link, "-lm"]
        _check(_run(cmd), cmd)
        digest = _digest(library)
        os.replace(library, target)
        checksum = work / "library.sha256"
        checksum.write_text(f"{digest}  {target.name}\n")
        os.replace(checksum, checksum_path(target))
    finally:
        shutil.rmtree(work, ignore_errors=True)


def checksum_path(library: Path) -> Path:
    """Where the sha256 of the cached ``library`` is kept (``sha256sum -c`` reads it)."""
    return library.with_name(library.name + CHECKSUM_SUFFIX)


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def entry_problem(library: Path) -> str | None:
    """Why the cache entry ``library`` cannot be loaded as it is; None when it matches its checksum."""
    try:
        size = library.stat().st_size
    except FileNotFoundError:
        return MISSING
    try:
        recorded = checksum_path(library).read_text().split()[0]
    except (FileNotFoundError, IndexError):
        return "has no checksum"
    if size == 0:
        return "is empty"
    if _digest(library) == recorded:
        return None
    expected = _elf_size(library)
    return f"is truncated ({size} of {expected} bytes)" if size < expected else "does not match its checksum"


def _elf_size(library: Path) -> int:
    """The least size of a 64-bit little-endian ELF file from its header (where its section headers
    end); 0 when the header is not one."""
    with open(library, "rb") as handle:
        header = handle.read(64)
    if len(header) < 64 or header[:6] != b"\x7fELF\x02\x01":
        return 0
    shoff, shentsize, shnum = struct.unpack_from("<Q", header, 0x28)[0], *struct.unpack_from("<HH", header, 0x3A)
    return int(shoff + shentsize * shnum)


@contextlib.contextmanager
def _entry_lock(library: Path) -> Iterator[None]:
    """This process's threads and other processes one at a time on ``library`` (a lock file beside it)."""
    library.parent.mkdir(parents=True, exist_ok=True)
    with _lock, open(library.with_name(library.name + LOCK_SUFFIX), "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def cached_library(target: Path, sources: Callable[[], str | tuple[str, ...]], config: JitConfig, link: tuple[str, ...] = ()) -> str:
    """Make the cache entry ``target`` match its checksum: ``"cached"`` when it does, else ``"compiled"``
    from ``sources()`` (C, one or several translation units); when an entry was there (corrupt,
    truncated, empty, without checksum), one warning line naming the file and why, or one error
    saying so if the rebuild fails."""
    if entry_problem(target) is None:
        return "cached"
    with _entry_lock(target):
        problem = entry_problem(target)  # another thread or process may have built it meanwhile
        if problem is None:
            return "cached"
        _rebuild(target, sources, config, link, None if problem == MISSING else problem)
    return "compiled"


def _rebuild(
    target: Path, sources: Callable[[], str | tuple[str, ...]], config: JitConfig, link: tuple[str, ...], problem: str | None
) -> None:
    """Build ``target``; when it was there but ``problem``, one warning line after, or one error if the build fails."""
    try:
        text = sources()
        _build((text,) if isinstance(text, str) else tuple(text), target, config, link)
    except Exception as exc:
        if problem is None:
            raise
        raise RuntimeError(f"cached library {target} {problem}, and rebuilding it failed: {brief(exc)}") from exc
    if problem is not None:
        warn(f"cached library {target} {problem}: rebuilt")


def load_cached(
    target: Path,
    sources: Callable[[], str | tuple[str, ...]],
    config: JitConfig,
    load: Callable[[Path], T],
    link: tuple[str, ...] = (),
) -> tuple[T, str]:
    """``load(target)`` of the checked cache entry (:func:`cached_library`) and the outcome; a load that
    fails rebuilds the entry once (one warning line) and loads it again, and a second failure raises."""
    outcome = cached_library(target, sources, config, link)
    try:
        return load(target), outcome
    except Exception as exc:  # noqa: BLE001 -- any load failure: rebuild once, then let the caller fall back
        with _entry_lock(target):
            _rebuild(target, sources, config, link, f"failed to load ({brief(exc)})")
    return load(target), "compiled"


def brief(exc: BaseException) -> str:
    """One line of ``exc``: the loader's own error of a CasADi "Cannot load shared library" (many lines)."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    codes = [line.removeprefix("Error code:").strip() for line in lines if line.startswith("Error code:")]
    found = [code for code in codes if "No such file or directory" not in code]
    return (found or codes or lines or [type(exc).__name__])[-1]


def jit_active(config: JitConfig | None = None) -> bool:
    """Whether a compiled library would be tried (enabled and a compiler found)."""
    config = JitConfig.from_env() if config is None else config
    return config.enabled and config.compiler is not None
