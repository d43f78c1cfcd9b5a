"""The lane kernel's configuration: the vector ISA and its lane count, the vector-math library and
the flags (all part of the cache key, :func:`lane_key`), and how closely lanes agree with the scalar
kernel.  The ISA is this CPU's best (``WORKBENCH_ISA`` overrides it), see docs/performance.md."""

from __future__ import annotations

import ctypes
import os
import platform
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from workbench.simulation.compile import JitConfig, cache_key, warn

LANES_VERSION = "4"  # part of the key: bump when the generated or driver code changes
ENV_LANES = "WORKBENCH_LANES"  # override the lane count (0 disables the lane kernel)
ENV_ISA = "WORKBENCH_ISA"  # avx512 | avx2 | neon | none: build for this ISA (one this CPU runs)
ENV_VECTOR_MATH = "WORKBENCH_VECTOR_MATH"  # "libmvec" | "sleef" | "scalar"


@dataclass(frozen=True)
class Isa:
    """A vector ISA the lanes are built for: its lane count, ``width`` doubles per register, the
    compiler flags and the letter of the vector function ABI (``_ZGV<abi>N<width>v_exp``)."""

    name: str
    lanes: int
    width: int
    flags: tuple[str, ...]
    abi: str


# One register of doubles per chunk: x86-64's psABI levels gcc knows as -march=x86-64-v4 (AVX-512, 8) and
# x86-64-v3 (AVX2, 4), aarch64's AdvSIMD (NEON, 2).  Two registers per chunk ran no faster per run (gcc
# loops the one-register step twice: every vector-math call is a barrier) and pad a batch more (docs:
# performance).  NEON without jump threading: it copies input loads into the arms of selects, which NEON,
# without masked loads, cannot if-convert (the flight step stayed a scalar loop).  "none": the scalar kernel.
ISAS: dict[str, Isa] = {
    "avx512": Isa("avx512", 8, 8, ("-march=x86-64-v4", "-mprefer-vector-width=512"), "e"),
    "avx2": Isa("avx2", 4, 4, ("-march=x86-64-v3",), "d"),
    "neon": Isa("neon", 2, 2, ("-fno-thread-jumps",), "n"),
    "none": Isa("none", 0, 1, (), ""),
}
# The /proc/cpuinfo flags of each x86-64 level (gcc's x86-64-v3 and v4: AVX2 with FMA, BMI1/2, F16C,
# LZCNT, MOVBE; AVX-512 F, BW, CD, DQ, VL on top), best first.
X86_LEVELS: tuple[tuple[str, frozenset[str]], ...] = (
    ("avx512", frozenset({"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"})),
    ("avx2", frozenset({"avx2", "fma", "bmi1", "bmi2", "f16c", "abm", "movbe"})),
)
# Always: no FMA contraction (keeps + - * / bit-identical with the scalar -O1 build), sqrt as one
# instruction (errno is never read), the OpenMP simd pragmas without the OpenMP runtime, no FP traps:
# with -ftrapping-math (gcc's default) the arithmetic in the arms of a select may not be if-converted
# without masked instructions, and the AVX2 and NEON steps stayed scalar loops (docs: performance).
LANE_FLAGS: tuple[str, ...] = ("-O2", "-ffp-contract=off", "-fno-math-errno", "-fno-trapping-math", "-fopenmp-simd", "-fno-tree-sink")
# Each vector-math choice: the library whose _ZGV* vector-ABI symbols are called (glibc's libmvec, or
# SLEEF's GNU-ABI build, Debian libsleef-dev) and its link arguments; "scalar": libm in each lane.
VECTOR_MATH: dict[str, tuple[str | None, tuple[str, ...]]] = {
    "libmvec": ("libmvec.so.1", ("-lmvec",)),
    "sleef": ("libsleefgnuabi.so.3", ("-lsleefgnuabi",)),
    "scalar": (None, ()),
}
DEFAULT_VECTOR_MATH = "libmvec"  # ships with glibc; faster than SLEEF on K = 8 lanes (docs: performance)
# Functions that may have vector variants (each is used when the library exports it for the ISA,
# :func:`vector_functions`); any other is called per lane.
VECTOR_FUNCTIONS: tuple[tuple[str, int], ...] = (
    *((f, 1) for f in ("exp", "log", "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "erf", "log1p", "expm1")),
    ("pow", 2),
    ("atan2", 2),
)
# Lanes agree with the scalar kernel to this, relative to max(1, |value|), on the test horizons
# (<= 1 s); on long runs the sliding-mode observer turns the vector library's few-ulp differences
# into chattering of another phase (docs: performance).
AGREEMENT_RTOL = 1e-12


@dataclass(frozen=True)
class LaneConfig:
    """Lane count, ISA and vector-math library of the lane kernel (all part of its key)."""

    lanes: int
    vector_math: str
    isa: Isa

    @property
    def flags(self) -> tuple[str, ...]:
        return (*LANE_FLAGS, *self.isa.flags)

    @property
    def functions(self) -> tuple[str, ...]:
        """The math functions called in their vector variants (the others per lane)."""
        return vector_functions(self.vector_math, self.isa)

    @property
    def link(self) -> tuple[str, ...]:
        """Link arguments: the vector library's, when a function is called from it."""
        return VECTOR_MATH[self.vector_math][1] if self.functions else ()

    @classmethod
    def from_env(cls) -> LaneConfig:
        """This CPU's ISA (``WORKBENCH_ISA`` overrides) and its lanes (``WORKBENCH_LANES`` overrides),
        ``WORKBENCH_VECTOR_MATH``; lanes 0 on a CPU without a vector ISA (the scalar kernel).

        >>> LaneConfig.from_env().isa.name in ISAS
        True
        """
        isa = chosen_isa(os.environ.get(ENV_ISA, ""))
        lanes = int(os.environ[ENV_LANES]) if os.environ.get(ENV_LANES, "").strip() and isa.lanes else isa.lanes
        math = os.environ.get(ENV_VECTOR_MATH, DEFAULT_VECTOR_MATH).strip() or DEFAULT_VECTOR_MATH
        if math not in VECTOR_MATH:
            raise ValueError(f"{ENV_VECTOR_MATH}={math!r}: expected one of {', '.join(VECTOR_MATH)}")
        return cls(lanes=lanes, vector_math=math, isa=isa)


def chosen_isa(override: str = "") -> Isa:
    """``override`` (a name of :data:`ISAS`) if this CPU runs it, else this CPU's best ISA; an override
    this CPU cannot run gives the scalar kernel, with one warning line.

    >>> chosen_isa("none").lanes
    0
    """
    name = override.strip().lower()
    if not name:
        return ISAS[host_isas()[0]]
    if name not in ISAS:
        raise ValueError(f"{ENV_ISA}={override!r}: expected one of {', '.join(ISAS)}")
    if name not in host_isas():
        warn(f"{ENV_ISA}={name}: this CPU ({cpu_model()}) cannot run it; batches use the scalar kernel")
        return ISAS["none"]
    return ISAS[name]


@lru_cache(maxsize=1)
def host_isas() -> tuple[str, ...]:
    """The ISAs of :data:`ISAS` this CPU runs, best first ("none" always last).

    >>> host_isas()[-1]
    'none'
    """
    return isas_of(platform.machine(), frozenset(_cpuinfo("flags").split()))


def isas_of(machine: str, flags: frozenset[str]) -> tuple[str, ...]:
    """The ISAs a CPU of ``machine`` (``platform.machine()``) with the /proc/cpuinfo ``flags`` runs, best first.

    >>> isas_of("x86_64", frozenset({"sse2", "avx", "avx2", "fma", "bmi1", "bmi2", "f16c", "abm", "movbe"}))
    ('avx2', 'none')
    >>> isas_of("aarch64", frozenset())
    ('neon', 'none')
    """
    machine = machine.lower()
    if machine in ("aarch64", "arm64"):  # AdvSIMD is part of every AArch64 CPU
        return ("neon", "none")
    if machine in ("x86_64", "amd64"):
        return (*(name for name, needs in X86_LEVELS if needs <= flags), "none")
    return ("none",)


@lru_cache(maxsize=1)
def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo), else the platform's processor name."""
    return _cpuinfo("model name") or _cpuinfo("Model") or platform.processor() or platform.machine() or "unknown"


def _cpuinfo(field: str) -> str:
    """The first value of ``field`` in /proc/cpuinfo ("" without one)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    return next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.split(":", 1)[0].strip() == field), "")


@lru_cache(maxsize=16)
def vector_functions(vector_math: str, isa: Isa) -> tuple[str, ...]:
    """The functions of :data:`VECTOR_FUNCTIONS` whose ``isa`` variant the vector library exports
    (``_ZGVdN4vv_pow``: AVX2, 4 doubles, two vector arguments); none without the library.

    >>> vector_functions("scalar", ISAS["avx2"])
    ()
    """
    soname = VECTOR_MATH[vector_math][0]
    if soname is None or not isa.abi:
        return ()
    try:
        library = ctypes.CDLL(soname)
    except OSError:
        return ()
    return tuple(f for f, arity in VECTOR_FUNCTIONS if hasattr(library, f"_ZGV{isa.abi}N{isa.width}{'v' * arity}_{f}"))


def lane_key(source: str, config: JitConfig, lanes: LaneConfig) -> str:
    """Cache key of a lane library: its C, the compiler and its flags, the lane count, the ISA and
    the vector-math choice (the last three also change the C or the flags, but are hashed by name
    too so that a key never depends on how they reach the build)."""
    tag = f"/* lanes={lanes.lanes} math={lanes.vector_math} isa={lanes.isa.name} {' '.join(lanes.isa.flags)} v{LANES_VERSION} */"
    flags = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
    return cache_key(tag + source, flags)
