"""Compile SX functions to native code once, reuse the shared library from a disk cache.

``compile_function(f)`` generates C for ``f`` with CasADi's code generator, builds
it with the system C compiler into a shared library and loads it with
``casadi.external``.  The library is cached on disk under a name holding the
sha256 of the generated code, the compiler (resolved path and ``--version``) and
its flags, so a second process on the same model loads it without compiling;
a changed model or option is a different key, hence a different file (entries
are never stale, only unused).  Writes are atomic: compile to a temporary
name in the cache directory, then ``os.replace``.

Only the *evaluation* is compiled.  Derivatives stay CasADi's exact AD of the
SX function: the library exports stub symbols ``fwd1_<name>`` / ``adj1_<name>``
(so CasADi treats the external as differentiable) and the external's function
cache is pre-populated with ``f.forward(1)`` / ``f.reverse(1)``, which CasADi
then uses for every forward/reverse/Jacobian request (more directions are
batches of one).  The stubs themselves return an error code, so a cache miss
fails loudly instead of giving wrong numbers.  Compiling the derivatives too
was measured and rejected: the generated C is 7x larger and gcc takes 5-13x
longer (86 s at -O0 for a 20-step block).

Environment: ``WORKBENCH_CACHE`` (default ``~/.cache/workbench``),
``WORKBENCH_JIT=0`` disables compilation (CasADi's VM), ``WORKBENCH_CC``
(default ``cc``, else ``gcc``), ``WORKBENCH_CFLAGS`` (default ``-O1``).  Without
a usable compiler, or if compiling fails, the SX function is returned as is
(the VM) with one warning line on stderr.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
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

_STUB = """
/* workbench: derivative stubs.  CasADi never calls them: the external's function cache
   holds the exact AD derivatives of the SX function; a call means a cache miss. */
CASADI_SYMBOL_EXPORT int fwd1_{name}(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                                     casadi_real* w, int mem) {{ return 1; }}
CASADI_SYMBOL_EXPORT int adj1_{name}(const casadi_real** arg, casadi_real** res, casadi_int* iw,
                                     casadi_real* w, int mem) {{ return 1; }}
"""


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
    """One ``compile_function`` call: what happened and how long it took."""

    name: str
    outcome: str  # "compiled" | "cached" | "vm" (disabled) | "fallback" (no compiler / failed)
    seconds: float
    path: Path | None = None
    instructions: int = 0


# Every call of this process, in order (read by `workbench bench` and the tests).
EVENTS: list[CompileEvent] = []
_warned: set[str] = set()
_lock = threading.Lock()


def _warn(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        print(f"workbench: warning: {message}", file=sys.stderr)


@lru_cache(maxsize=8)
def compiler_identity(compiler: str) -> str:
    """Resolved path and first ``--version`` line: a different compiler is a different key."""
    real = os.path.realpath(compiler)
    try:
        out = subprocess.run([compiler, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        out = ""
    return f"{real}\n{out.splitlines()[0] if out else ''}"


def generate_source(f: ca.Function) -> str:
    """C source of ``f`` plus the derivative stubs."""
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    return cg.dump() + _STUB.format(name=f.name())


def cache_key(source: str, config: JitConfig) -> str:
    h = hashlib.sha256()
    for part in (source, compiler_identity(config.compiler or ""), *BASE_FLAGS, *config.flags, ca.__version__):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def library_path(f: ca.Function, config: JitConfig, source: str | None = None) -> Path:
    source = generate_source(f) if source is None else source
    return config.cache_dir / f"{f.name()}-{cache_key(source, config)}.so"


def _build(source: str, target: Path, config: JitConfig) -> None:
    """Compile ``source`` to ``target`` atomically (temporary names in the same directory)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, c_path = tempfile.mkstemp(prefix=f".{target.stem}-", suffix=".c", dir=target.parent)
    so_tmp = c_path[:-2] + ".so.tmp"
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        cmd = [str(config.compiler), *BASE_FLAGS, *config.flags, c_path, "-o", so_tmp, "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr.strip().splitlines() or ["(no output)"])[-1]
            raise RuntimeError(f"{Path(cmd[0]).name} exited with {done.returncode}: {tail}")
        os.replace(so_tmp, target)
    finally:
        for leftover in (c_path, so_tmp):
            try:
                os.unlink(leftover)
            except FileNotFoundError:
                pass


def _load(f: ca.Function, path: Path) -> ca.Function:
    name = f.name()
    derivatives = {f"fwd1_{name}": f.forward(1), f"adj1_{name}": f.reverse(1)}
    # The external's function cache owns these (checked: they outlive every Python reference).
    return ca.external(name, str(path), {"cache": derivatives})


def compile_function(f: ca.Function, config: JitConfig | None = None) -> ca.Function:
    """``f`` evaluated by native code (loaded from the cache or compiled now), same derivatives.

    Returns ``f`` itself when compilation is disabled or impossible."""
    config = JitConfig.from_env() if config is None else config
    t0 = time.perf_counter()
    n_instr = int(f.n_instructions()) if f.is_a("SXFunction") else 0

    def record(outcome: str, path: Path | None = None) -> None:
        EVENTS.append(CompileEvent(f.name(), outcome, time.perf_counter() - t0, path, n_instr))

    if not config.enabled:
        record("vm")
        return f
    if config.compiler is None:
        _warn("no C compiler found (cc/gcc, or WORKBENCH_CC); using the CasADi VM (slower)")
        record("fallback")
        return f
    try:
        source = generate_source(f)
        path = library_path(f, config, source)
        outcome = "cached"
        with _lock:
            if not path.exists():
                _build(source, path, config)
                outcome = "compiled"
        ext = _load(f, path)
    except Exception as exc:  # noqa: BLE001 -- any failure: the VM still gives the same results
        _warn(f"compiling {f.name()} failed ({exc}); using the CasADi VM (slower)")
        record("fallback")
        return f
    record(outcome, path)
    return ext


def jit_active(config: JitConfig | None = None) -> bool:
    """Whether compile_function would try to compile (enabled and a compiler found)."""
    config = JitConfig.from_env() if config is None else config
    return config.enabled and config.compiler is not None
