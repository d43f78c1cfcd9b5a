"""What one step costs: operations by kind (CasADi's instruction list), time per call, memory.

The time is measured by ``bench.c`` of the export folder (the median of batches of calls); the
stack by the compiler (``-fstack-usage``); static memory by ``size`` of the object and the structs'
sizes.  :func:`cortex_m7_estimate` turns the counts into an estimate for a 216 MHz Cortex-M7 with a
double-precision FPU, under the cycle costs of :data:`M7_CYCLES` (assumptions, not measurements).
"""

from __future__ import annotations

import re
import subprocess
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca

from workbench.export.compiled import STRICT_FLAGS, manifest, run_compiler

KINDS: dict[str, tuple[str, ...]] = {
    "add": ("OP_ADD", "OP_SUB", "OP_NEG"),
    "mul": ("OP_MUL", "OP_SQ", "OP_TWICE"),
    "div": ("OP_DIV", "OP_INV"),
    "sqrt": ("OP_SQRT",),
    "pow": ("OP_POW", "OP_CONSTPOW", "OP_EXP", "OP_LOG"),
    "trig": ("OP_SIN", "OP_COS", "OP_TAN", "OP_ASIN", "OP_ACOS", "OP_ATAN", "OP_ATAN2", "OP_SINH", "OP_COSH", "OP_TANH"),
    "compare/select": (
        "OP_LT", "OP_LE", "OP_EQ", "OP_NE", "OP_NOT", "OP_AND", "OP_OR", "OP_IF_ELSE_ZERO",
        "OP_FABS", "OP_SIGN", "OP_FMIN", "OP_FMAX", "OP_FLOOR", "OP_CEIL",
    ),
}  # fmt: skip
_NOT_ARITHMETIC = ("OP_INPUT", "OP_OUTPUT", "OP_CONST", "OP_PARAMETER", "OP_ASSIGN")

# Assumed cycles per operation on a Cortex-M7 (FPv5-D16, 216 MHz): FPU add/mul about 1 (pipelined),
# double divide and square root about 30 (VDIV.F64, VSQRT.F64), libm calls (exp, log, pow, atan, cos)
# about 100-300 in software, compare/select about 2; a factor for loads, stores and calls.
M7_CLOCK_HZ = 216e6
M7_CYCLES: dict[str, float] = {"add": 1.0, "mul": 1.0, "div": 30.0, "sqrt": 30.0, "pow": 150.0, "trig": 150.0, "compare/select": 2.0}
M7_OVERHEAD = 1.5  # loads, stores, branches and call overhead over the arithmetic (assumed)
BENCH_CALLS = 100_000
BENCH_BATCH = 100


def operation_counts(f: ca.Function) -> dict[str, int]:
    """Operations of one evaluation of ``f`` (an SX Function) by kind; ``other`` for the rest.

    >>> x = ca.SX.sym("x")
    >>> operation_counts(ca.Function("f", [x], [ca.sqrt(x) * x + 1]))["mul"]
    1
    """
    names = {getattr(ca, n): kind for kind, ops in KINDS.items() for n in ops if hasattr(ca, n)}
    skip = {getattr(ca, n) for n in _NOT_ARITHMETIC if hasattr(ca, n)}
    counts: Counter[str] = Counter({kind: 0 for kind in KINDS})
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op in skip:
            continue
        counts[names.get(op, "other")] += 1
    return dict(counts)


def cortex_m7_estimate(counts: dict[str, int]) -> float:
    """Estimated microseconds per step on a 216 MHz Cortex-M7 (assumptions: :data:`M7_CYCLES`)."""
    cycles = sum(M7_CYCLES.get(kind, 2.0) * n for kind, n in counts.items()) * M7_OVERHEAD
    return cycles / M7_CLOCK_HZ * 1e6


@dataclass(frozen=True)
class Cost:
    """One step's cost: median time per call (µs, this CPU), operations, stack and static bytes, the M7 estimate."""

    median_us: float
    calls: int
    operations: dict[str, int]
    stack_bytes: int
    state_bytes: int
    params_bytes: int
    text_bytes: int
    rodata_bytes: int
    data_bss_bytes: int
    m7_estimate_us: float

    def record(self) -> dict[str, Any]:
        return dict(self.__dict__)


def measure(folder: Path, f: ca.Function) -> Cost:
    """Compile ``bench.c`` with the export in ``folder`` and measure; count ``f``'s operations."""
    m = manifest(folder)
    prefix = m["prefix"]
    with tempfile.TemporaryDirectory(prefix="workbench-cost-") as tmp:
        obj, exe = Path(tmp) / f"{prefix}.o", Path(tmp) / "bench"
        run_compiler([*STRICT_FLAGS, "-fstack-usage", "-c", str(folder / f"{prefix}.c"), "-o", str(obj)])
        stack = _stack_usage(obj.with_suffix(".su"), prefix)
        text, rodata, data_bss = _sections(obj)
        run_compiler(["-std=c99", "-O2", str(folder / "bench.c"), str(folder / f"{prefix}.c"), "-o", str(exe), "-lm"])
        out = subprocess.run([str(exe), str(BENCH_CALLS), str(BENCH_BATCH)], capture_output=True, text=True, check=True).stdout
    values = dict(line.split("=", 1) for line in out.split())
    counts = operation_counts(f)
    return Cost(
        median_us=float(values["median_ns"]) / 1e3,
        calls=BENCH_CALLS,
        operations=counts,
        stack_bytes=stack,
        state_bytes=int(values["state_bytes"]),
        params_bytes=int(values["params_bytes"]),
        text_bytes=text,
        rodata_bytes=rodata,
        data_bss_bytes=data_bss,
        m7_estimate_us=cortex_m7_estimate(counts),
    )


def _stack_usage(su: Path, prefix: str) -> int:
    """The step's stack: its frame and that of every function it calls (``casadi_f0`` and helpers)."""
    total = 0
    for line in su.read_text().splitlines():
        m = re.match(r".*:(\w+)\s+(\d+)\s+(\w+)", line)
        if m and (m.group(1) == f"{prefix}_step" or m.group(1).startswith(f"{prefix}_f0") or m.group(1) == "casadi_f0"):
            total += int(m.group(2))
    return total


def _sections(obj: Path) -> tuple[int, int, int]:
    """Bytes of code, read-only data and writable data (.data + .bss) of ``obj``."""
    out = subprocess.run(["size", "-A", str(obj)], capture_output=True, text=True, check=True).stdout
    sizes: Counter[str] = Counter()
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            name, n = parts[0], int(parts[1])
            key = (
                "text"
                if name.startswith(".text")
                else "rodata"
                if name.startswith(".rodata")
                else "rw"
                if name.startswith((".data", ".bss"))
                else ""
            )
            if key:
                sizes[key] += n
    return sizes["text"], sizes["rodata"], sizes["rw"]
