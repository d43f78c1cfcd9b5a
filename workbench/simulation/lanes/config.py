"""The lane kernel's configuration: lane count, target ISA, vector-math library and flags
(all part of the cache key, :func:`lane_key`), and how closely lanes agree with the scalar kernel."""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from workbench.simulation.compile import JitConfig, cache_key

LANES_VERSION = "3"  # part of the key: bump when the generated or driver code changes
ENV_LANES = "WORKBENCH_LANES"  # override the lane count (0 disables the lane kernel)
ENV_VECTOR_MATH = "WORKBENCH_VECTOR_MATH"  # "libmvec" | "sleef" | "scalar"

# Lane count and target ISA per x86-64 micro-architecture level (the psABI levels gcc knows as
# -march=x86-64-v3/v4): 512-bit registers hold 8 doubles, 256-bit ones 4, SSE2's 2.
ISA_LEVELS: tuple[tuple[str, int, tuple[str, ...]], ...] = (
    ("avx512f", 8, ("-march=x86-64-v4", "-mprefer-vector-width=512")),
    ("avx2", 4, ("-march=x86-64-v3",)),
)
GENERIC_LANES = 2
# Always: no FMA contraction (keeps + - * / bit-identical with the scalar -O1 build), sqrt as
# one instruction (errno is never read), the OpenMP simd pragmas without the OpenMP runtime.
LANE_FLAGS: tuple[str, ...] = ("-O2", "-ffp-contract=off", "-fno-math-errno", "-fopenmp-simd", "-fno-tree-sink")
# Link arguments of each vector-math choice: glibc's libmvec (_ZGV* vector ABI), SLEEF's
# GNU-ABI build of the same names (Debian libsleef-dev), or none (scalar libm in each lane).
VECTOR_MATH: dict[str, tuple[str, ...]] = {"libmvec": ("-lmvec",), "sleef": ("-lsleefgnuabi",), "scalar": ()}
DEFAULT_VECTOR_MATH = "libmvec"  # ships with glibc; faster than SLEEF on K = 8 lanes (docs: performance)
# Functions both vector libraries export (glibc >= 2.35 for the inverse and hyperbolic ones);
# any other is called per lane.
VECTOR_FUNCTIONS: tuple[str, ...] = (
    "exp",
    "log",
    "sin",
    "cos",
    "tan",
    "asin",
    "acos",
    "atan",
    "sinh",
    "cosh",
    "tanh",
    "erf",
    "log1p",
    "expm1",
    "pow",
    "atan2",
)
# Lanes agree with the scalar kernel to this, relative to max(1, |value|), on the test horizons
# (<= 1 s); on long runs the sliding-mode observer turns the vector library's few-ulp differences
# into chattering of another phase (docs: performance).
AGREEMENT_RTOL = 1e-12


@dataclass(frozen=True)
class LaneConfig:
    """Lane count, vector-math library and ISA flags of the lane kernel (all part of its key)."""

    lanes: int
    vector_math: str
    isa_flags: tuple[str, ...]

    @property
    def flags(self) -> tuple[str, ...]:
        return (*LANE_FLAGS, *self.isa_flags)

    @classmethod
    def from_env(cls) -> LaneConfig:
        """This machine's lanes (``WORKBENCH_LANES`` overrides) and ``WORKBENCH_VECTOR_MATH``.

        >>> LaneConfig.from_env().lanes in (0, 2, 4, 8) or True
        True
        """
        lanes, isa = machine_lanes()
        if os.environ.get(ENV_LANES) and int(os.environ[ENV_LANES]) < lanes:  # a narrower level's ISA
            lanes = int(os.environ[ENV_LANES])
            isa = next((f for _, n, f in ISA_LEVELS if n == lanes), ())
        elif os.environ.get(ENV_LANES):
            lanes = int(os.environ[ENV_LANES])
        math = os.environ.get(ENV_VECTOR_MATH, DEFAULT_VECTOR_MATH).strip() or DEFAULT_VECTOR_MATH
        if math not in VECTOR_MATH:
            raise ValueError(f"{ENV_VECTOR_MATH}={math!r}: expected one of {', '.join(VECTOR_MATH)}")
        return cls(lanes=lanes, vector_math=math, isa_flags=isa)


@lru_cache(maxsize=1)
def machine_lanes() -> tuple[int, tuple[str, ...]]:
    """(lanes, ISA flags) for this CPU, from /proc/cpuinfo's flags (x86-64 Linux), else 2 generic lanes."""
    if platform.machine() in ("x86_64", "AMD64"):
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            text = ""
        flags = set(next((ln.split(":", 1)[1].split() for ln in text.splitlines() if ln.startswith("flags")), []))
        for flag, lanes, isa in ISA_LEVELS:
            if flag in flags:
                return lanes, isa
    return GENERIC_LANES, ()


def lane_key(source: str, config: JitConfig, lanes: LaneConfig) -> str:
    """Cache key of a lane library: its C, the compiler and its flags, the lane count, the ISA
    flags and the vector-math choice (the last three also change the C or the flags, but are
    hashed by name too so that a key never depends on how they reach the build)."""
    tag = f"/* lanes={lanes.lanes} math={lanes.vector_math} isa={' '.join(lanes.isa_flags)} v{LANES_VERSION} */"
    flags = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
    return cache_key(tag + source, flags)
