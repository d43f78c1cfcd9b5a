"""The system C compiler and the on-disk cache of compiled libraries.

A library's name holds the sha256 of its C, the compiler (path and ``--version``), its flags and the
CasADi version (:func:`cache_key`): entries are never stale, only unused; writes are atomic.
Environment: ``WORKBENCH_CACHE`` (default ``~/.cache/workbench``), ``WORKBENCH_JIT=0`` (CasADi's VM
instead), ``WORKBENCH_CC`` (default ``cc``, else ``gcc``), ``WORKBENCH_CFLAGS`` (default ``-O1``).
Without a usable compiler, or if compiling fails, the caller uses the VM, with one warning line.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casadi as ca

ENV_CACHE = "WORKBENCH_CACHE"
ENV_JIT = "WORKBENCH_JIT"
ENV_CC = "WORKBENCH_CC"
ENV_CFLAGS = "WORKBENCH_CFLAGS"
DEFAULT_FLAGS: tuple[str, ...] = ("-O1",)
DEFAULT_COMPILERS: tuple[str, ...] = ("cc", "gcc")
# Always passed (not part of the choice, but part of the key).
BASE_FLAGS: tuple[str, ...] = ("-fPIC", "-shared")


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
    """Compile ``sources`` into the shared library ``target`` atomically (temporary names in the
    same directory); ``link``: further arguments after the objects (libraries, linker options).

    Several sources are compiled in parallel, one process each (gcc's time on generated code
    grows faster than its size), each with its own CasADi codegen prefix so that their
    internal symbols cannot clash, then linked."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, base = tempfile.mkstemp(prefix=f".{target.stem}-", dir=target.parent)
    os.close(fd)
    c_files = [f"{base}-{i}.c" for i in range(len(sources))]
    objects = [f"{base}-{i}.o" for i in range(len(sources))]
    so_tmp = f"{base}.so.tmp"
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
        cmd = [cc, *BASE_FLAGS, *config.flags, *objects, "-o", so_tmp, *link, "-lm"]
        _check(_run(cmd), cmd)
        os.replace(so_tmp, target)
    finally:
        for leftover in (base, *c_files, *objects, so_tmp):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(leftover)


def build_library(sources: str | tuple[str, ...], target: Path, config: JitConfig, link: tuple[str, ...] = ()) -> None:
    """Compile ``sources`` (C, one or several translation units) to ``target`` unless another
    thread already did."""
    with _lock:
        if not target.exists():
            _build((sources,) if isinstance(sources, str) else tuple(sources), target, config, link)


def jit_active(config: JitConfig | None = None) -> bool:
    """Whether a compiled library would be tried (enabled and a compiler found)."""
    config = JitConfig.from_env() if config is None else config
    return config.enabled and config.compiler is not None
