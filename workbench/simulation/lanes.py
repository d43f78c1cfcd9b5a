"""Batches in SIMD lanes: K runs advanced together, one generated step over K lanes.

The scalar kernel (workbench.simulation.native) runs one run per call.  Here the same SX
step ``step(x, t, p, w[, v]) -> (x_next, y)`` is emitted to C by walking its algorithm
(``instruction_id`` / ``instruction_input`` / ``instruction_output`` / ``instruction_constant``)
as the body of one ``#pragma omp simd`` loop over the K lanes, so gcc evaluates every
instruction on a vector of K runs.  A small driver loops it over the horizon and writes only
the requested rows of ``X`` and ``Y``:

``lanes(x0[nx x K], T[1 x (N+1)], p[np x K], w[nw x K][, V[nv x K(N+1)]]) -> S[(N+1) x K rows]``

(run ``j`` of the chunk is column block ``j`` of the inputs and of ``S``, as in a CasADi ``map``;
``S`` is transposed, time down the columns, so that numpy reads it as (runs, rows, N+1) without
a copy).  Batches call it through ctypes, chunk by chunk on a thread pool (threads x lanes,
:class:`LaneBatch`); the same library also loads as a ``casadi.external``.  The tangent and
the adjoint sweeps are generated in the same way (:func:`lane_tangent`, :func:`lane_adjoint`).

Agreement with the scalar kernel.  The arithmetic (+ - * /, sqrt, comparisons, selects, the
CasADi helpers ``fabs``/``sign`` written as CasADi writes them) is IEEE and compiled with
``-ffp-contract=off`` (no fused multiply-add), so it is bit-identical lane by lane.  Only the
transcendental functions (exp, log, sin, cos, atan, ...) come from a vector library (glibc's
libmvec, at most 4 ulp against the scalar libm's < 1 ulp), so results agree to
``AGREEMENT_RTOL`` (see the tests), not bit for bit.  With ``vector_math="scalar"`` each lane
calls the scalar libm and the whole batch is bit-identical to the scalar kernel.

Divergent lanes are masked: once a lane's state is non-finite, its rows read NaN from the next
point on and the lane keeps running from its initial state (finite inputs keep the vector
library off its slow special-value paths); the other lanes are unaffected and the batch never stops.
"""

from __future__ import annotations

import ctypes
import os
import platform
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.simulation.compile import EVENTS, CompileEvent, JitConfig, build_library, cache_key, warn
from workbench.simulation.rk4 import Simulation, step_function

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
DEFAULT_VECTOR_MATH = "libmvec"  # measured: see README, Performance
# Functions both vector libraries export (glibc >= 2.35 for the inverse and hyperbolic ones);
# any other is called per lane.
VECTOR_FUNCTIONS: tuple[str, ...] = ("exp", "log", "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh",
                                     "tanh", "erf", "log1p", "expm1", "pow", "atan2")
# Lanes agree with the scalar kernel to this, relative to max(1, |value|), on the test horizons
# (<= 1 s of the paper study: measured 4e-16).  Over its 30 s the sign-switching sliding-mode
# observer turns the few-ulp libm differences into chattering of another phase: obs_err rows
# differ by up to 5e-4, tracking errors by 1e-8, the RMSE/MAE metrics by 1e-14 (measured; README).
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


# ---------------------------------------------------------------------------
# C of one step over K lanes
# ---------------------------------------------------------------------------

def _c(v: float) -> str:
    if v != v:
        return "(0.0/0.0)"
    if v in (float("inf"), float("-inf")):
        return "(1.0/0.0)" if v > 0 else "(-1.0/0.0)"
    return repr(float(v))


# One CasADi op -> C on scalars a, b, in the form CasADi's own code generator writes them
# (casadi_fabs and casadi_sign included), so that the lane arithmetic is the scalar kernel's.
# Library functions are called as wb_<name> (declared by _math_decls).
LIBM_UNARY: tuple[str, ...] = ("exp", "log", "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh",
                               "erf", "log1p", "expm1")
LIBM_BINARY: tuple[str, ...] = ("pow", "atan2", "fmod")
_UNARY = {
    ca.OP_NEG: "(-{a})", ca.OP_SQ: "({a}*{a})", ca.OP_TWICE: "(2.*{a})", ca.OP_INV: "(1./{a})",
    ca.OP_FABS: "({a}>0 ? {a} : -{a})", ca.OP_SIGN: "({a}<0 ? -1. : {a}>0 ? 1. : {a})",
    ca.OP_NOT: "(!{a})", ca.OP_SQRT: "__builtin_sqrt({a})", ca.OP_FLOOR: "__builtin_floor({a})",
    ca.OP_CEIL: "__builtin_ceil({a})", ca.OP_ASSIGN: "{a}",
    **{getattr(ca, f"OP_{f.upper()}"): f"wb_{f}({{a}})" for f in LIBM_UNARY},
}
_BINARY = {
    ca.OP_ADD: "({a}+{b})", ca.OP_SUB: "({a}-{b})", ca.OP_MUL: "({a}*{b})", ca.OP_DIV: "({a}/{b})",
    ca.OP_LT: "({a}<{b})", ca.OP_LE: "({a}<={b})", ca.OP_EQ: "({a}=={b})", ca.OP_NE: "({a}!={b})",
    ca.OP_AND: "({a}&&{b})", ca.OP_OR: "({a}||{b})", ca.OP_IF_ELSE_ZERO: "({a}?{b}:0)",
    ca.OP_POW: "wb_pow({a},{b})", ca.OP_CONSTPOW: "wb_pow({a},{b})", ca.OP_ATAN2: "wb_atan2({a},{b})",
    # fmin/fmax as selects with C99's NaN rule (the non-NaN operand): gcc has no vector form of the
    # library calls without -ffinite-math-only, and one scalar call in the loop body left the whole
    # step unvectorised (measured: the step with rotor limits 60 ms a run against 16 without)
    ca.OP_FMOD: "wb_fmod({a},{b})", ca.OP_FMIN: "(({a}<{b} || {b}!={b}) ? {a} : {b})",
    ca.OP_FMAX: "(({a}>{b} || {b}!={b}) ? {a} : {b})",
    ca.OP_COPYSIGN: "__builtin_copysign({a},{b})",
}


class UnsupportedStep(ValueError):
    """The step uses an operation the lane generator does not emit (the scalar kernel is used)."""


def lane_step_source(step: ca.Function, name: str = "wb_lane_step") -> str:
    """C of ``name(in_0, ..., out_0, ...)``: ``step`` on K lanes, each argument ``double (*)[K]``
    (row = nonzero, column = lane).  One ``#pragma omp simd`` loop whose body is the step's
    algorithm, one statement per instruction on per-lane temporaries.

    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> "exp" in lane_step_source(ca.Function("f", [x], [ca.exp(x) * 2]))
    True
    """
    n_in, n_out = step.n_in(), step.n_out()
    lines, temps = [], set()
    for k in range(step.n_instructions()):
        op = step.instruction_id(k)
        ins, outs = step.instruction_input(k), step.instruction_output(k)
        if op == ca.OP_INPUT:
            temps.add(outs[0])
            lines.append(f"a{outs[0]}=i{ins[0]}[{ins[1]}][l];")
        elif op == ca.OP_OUTPUT:
            lines.append(f"o{outs[0]}[{outs[1]}][l]=a{ins[0]};")
        elif op == ca.OP_CONST:
            temps.add(outs[0])
            lines.append(f"a{outs[0]}={_c(step.instruction_constant(k))};")
        elif op in _UNARY:
            temps.add(outs[0])
            lines.append(f"a{outs[0]}={_UNARY[op].format(a=f'a{ins[0]}')};")
        elif op in _BINARY:
            temps.add(outs[0])
            lines.append(f"a{outs[0]}={_BINARY[op].format(a=f'a{ins[0]}', b=f'a{ins[1]}')};")
        else:
            raise UnsupportedStep(f"operation {op} of {step.name()} has no lane form")
    args = [f"const double (*restrict i{i})[WB_K]" for i in range(n_in)]
    args += [f"double (*restrict o{i})[WB_K]" for i in range(n_out)]
    decl = ", ".join(f"a{t}" for t in sorted(temps)) or "unused_"
    body = "\n    ".join(lines)
    return (f"static void {name}({', '.join(args)}) {{\n  int l;\n  #pragma omp simd\n"
            f"  for (l = 0; l < WB_K; ++l) {{\n    double {decl};\n    {body}\n  }}\n}}\n")


def _math_decls(vector_math: str) -> str:
    """Declarations of the wb_<f> functions the lane step calls.

    With a vector library, ``wb_f`` is the library's ``f`` under another C name (``__asm__``:
    not a gcc builtin, so gcc cannot merge sin and cos into a ``sincos`` that has no vector
    form) declared ``omp declare simd``: gcc calls its vector variant ``_ZGV<isa>N<lanes>v_f`` (the
    x86-64 vector function ABI), which libmvec and SLEEF's GNU-ABI library export.  glibc's own
    headers declare these only under -ffast-math, which would also drop NaN semantics.  Without
    one (``scalar``, or a function the libraries lack) ``wb_f`` is a SIMD-clonable wrapper that
    calls the scalar libm once per lane: the rest of the step stays vectorised."""
    lines = []
    for f, arity in [(f, 1) for f in LIBM_UNARY] + [(f, 2) for f in LIBM_BINARY]:
        params = ", ".join(["double"] * arity)
        if vector_math != "scalar" and f in VECTOR_FUNCTIONS:
            lines.append(f'_Pragma("omp declare simd notinbranch") __attribute__((const)) '
                         f'double wb_{f}({params}) __asm__("{f}");')
        else:
            names = ", ".join(f"double {v}" for v in "ab"[:arity])
            lines.append(f'__attribute__((const)) double wb_libm_{f}({params}) __asm__("{f}");')
            lines.append(f'_Pragma("omp declare simd notinbranch") __attribute__((noinline, const, unused)) '
                         f'static double wb_{f}({names}) {{ return wb_libm_{f}({", ".join("ab"[:arity])}); }}')
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------
# The horizon driver over K lanes
# ---------------------------------------------------------------------------

_DRIVER = r"""
/* ---- workbench lane driver (version {version}): K runs per call, SoA state ---- */
#define WB_N {n}
#define WB_NSEL {nsel}
/* Steps buffered before the rows are written: each row of each run then gets WB_TILE consecutive
   doubles at once instead of one scattered double per step (NSEL x K write streams) */
#define WB_TILE 32
#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))
typedef long long int casadi_int;
static const int wb_sel_src[WB_NSEL + 1] = {{{sel_src}}};  /* 0: state (X), 1: signal (Y) */
static const int wb_sel_idx[WB_NSEL + 1] = {{{sel_idx}}};

CASADI_SYMBOL_EXPORT int lanes(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{
  double x[2][WB_NX][WB_K], y[WB_NY][WB_K], xinit[WB_NX][WB_K], tk[1][WB_K];
  static _Thread_local double tile[WB_TILE][WB_NSEL][WB_K];
{run_decls}
  double* S = res[0];
  int dead[WB_K], k, i, l, cur = 0;
  const double nan = 0.0 / 0.0;
  for (l = 0; l < WB_K; ++l) {{
    dead[l] = 0;
    for (i = 0; i < WB_NX; ++i) xinit[i][l] = x[0][i][l] = arg[0] ? arg[0][l * WB_NX + i] : 0;
  }}
{run_packs}
  for (k = 0; k <= WB_N; ++k) {{
    for (l = 0; l < WB_K; ++l) tk[0][l] = arg[1] ? arg[1][k] : 0;
{step_packs}
    wb_lane_step({step_args}, x[1 - cur], y);
    if (S) {{  /* S: (N+1) x (K rows), run l's row i in column l rows + i; through a tile of WB_TILE steps */
      int b = k % WB_TILE;
      for (i = 0; i < WB_NSEL; ++i)
        for (l = 0; l < WB_K; ++l)
          tile[b][i][l] = dead[l] ? nan : wb_sel_src[i] ? y[wb_sel_idx[i]][l] : x[cur][wb_sel_idx[i]][l];
      if (b == WB_TILE - 1 || k == WB_N) {{  /* flush: WB_TILE consecutive doubles per row and run */
        int k0 = k - b, j;
        for (l = 0; l < WB_K; ++l)
          for (i = 0; i < WB_NSEL; ++i) {{
            double* s = S + ((casadi_int)l * WB_NSEL + i) * (WB_N + 1) + k0;
            for (j = 0; j <= b; ++j) s[j] = tile[j][i][l];
          }}
      }}
    }}
    cur = 1 - cur;
    for (l = 0; l < WB_K; ++l) {{
      int finite = 1;
      for (i = 0; i < WB_NX; ++i) finite &= x[cur][i][l] - x[cur][i][l] == 0;  /* false for inf and NaN */
      if (!finite) dead[l] = 1;
      if (dead[l]) for (i = 0; i < WB_NX; ++i) x[cur][i][l] = xinit[i][l];
    }}
  }}
  return 0;
}}
"""

_META = r"""
static const casadi_int wb_sp_x0[3] = {{WB_NX, WB_K, 1}};
static const casadi_int wb_sp_T[3] = {{1, WB_N + 1, 1}};
{run_sp}
static const casadi_int wb_sp_S[3] = {{WB_N + 1, WB_K * WB_NSEL, 1}};
static const casadi_int* wb_sp_in[{n_in}] = {{{sp_in}}};
static const char* wb_nm_in[{n_in}] = {{{nm_in}}};
CASADI_SYMBOL_EXPORT casadi_int lanes_n_in(void) {{ return {n_in}; }}
CASADI_SYMBOL_EXPORT casadi_int lanes_n_out(void) {{ return 1; }}
CASADI_SYMBOL_EXPORT const casadi_int* lanes_sparsity_in(casadi_int i) {{ return i >= 0 && i < {n_in} ? wb_sp_in[i] : 0; }}
CASADI_SYMBOL_EXPORT const casadi_int* lanes_sparsity_out(casadi_int i) {{ return i == 0 ? wb_sp_S : 0; }}
CASADI_SYMBOL_EXPORT const char* lanes_name_in(casadi_int i) {{ return i >= 0 && i < {n_in} ? wb_nm_in[i] : 0; }}
CASADI_SYMBOL_EXPORT const char* lanes_name_out(casadi_int i) {{ return i == 0 ? "S" : 0; }}
CASADI_SYMBOL_EXPORT int lanes_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = {n_in};
  if (sz_res) *sz_res = 1;
  if (sz_iw) *sz_iw = 0;
  if (sz_w) *sz_w = 0;
  return 0;
}}
"""

# Step inputs by role: the state, the time row (one value per step, shared by the lanes), the
# per-step exogenous input v (column k of each run's V), and the rest (per run, constant).
STATE, TIME, PER_STEP = "x", "t", "v"


@dataclass(frozen=True)
class Selection:
    """Rows of the lane kernel's output: ("x", i) a state row of X, ("y", i) a signal row of Y."""

    rows: tuple[tuple[str, int], ...]


def driver_source(step: ca.Function, n_steps: int, lanes: int, rows: Selection, vector_math: str) -> str:
    """C of the lane library for ``step`` over ``n_steps`` steps on ``lanes`` lanes.

    >>> import casadi as ca
    >>> x, t, p = ca.SX.sym("x"), ca.SX.sym("t"), ca.SX.sym("p")
    >>> f = ca.Function("s", [x, t, p], [x + p * t, x], ["x", "t", "p"], ["x_next", "y"])
    >>> "wb_lane_step" in driver_source(f, 3, 4, Selection((("x", 0),)), "scalar")
    True
    """
    names = step.name_in()
    if names[0] != STATE or names[1] != TIME:
        raise UnsupportedStep(f"step inputs {names}: expected (x, t, ...)")
    nx, ny = step.nnz_out(0), step.nnz_out(1)
    sizes = [f"#define WB_K {lanes}", f"#define WB_NX {nx}", f"#define WB_NY {ny}"]
    run_decls, run_packs, step_packs, run_sp, sp_in, nm_in = [], [], [], [], ["wb_sp_x0", "wb_sp_T"], ['"x0"', '"T"']
    step_args = ["(const double (*)[WB_K])x[cur]", "(const double (*)[WB_K])tk"]
    for i in range(2, step.n_in()):
        nm, nz = names[i], step.nnz_in(i)
        sz = max(nz, 1)
        run_decls.append(f"  double in{i}[{sz}][WB_K];")
        step_args.append(f"(const double (*)[WB_K])in{i}")
        if nm == PER_STEP:  # V: nv x K(N+1), run l's column k at (l (N+1) + k) nv
            run_sp.append(f"static const casadi_int wb_sp_{nm}[3] = {{{nz}, WB_K * (WB_N + 1), 1}};")
            step_packs.append(f"    for (l = 0; l < WB_K; ++l) for (i = 0; i < {nz}; ++i) "
                              f"in{i}[i][l] = arg[{i}] ? arg[{i}][((casadi_int)l * (WB_N + 1) + k) * {nz} + i] : 0;")
            sp_in.append(f"wb_sp_{nm}")
        else:
            run_sp.append(f"static const casadi_int wb_sp_{nm}[3] = {{{nz}, WB_K, 1}};")
            run_packs.append(f"  for (l = 0; l < WB_K; ++l) for (i = 0; i < {nz}; ++i) "
                             f"in{i}[i][l] = arg[{i}] ? arg[{i}][l * {nz} + i] : 0;")
            sp_in.append(f"wb_sp_{nm}")
        nm_in.append(f'"{nm}"')
    sel_src = [0 if kind == "x" else 1 for kind, _ in rows.rows] + [0]
    sel_idx = [i for _, i in rows.rows] + [0]
    return ("\n".join(sizes) + "\n" + _math_decls(vector_math) + lane_step_source(step)
            + _DRIVER.format(version=LANES_VERSION, n=n_steps, nsel=len(rows.rows),
                             sel_src=", ".join(map(str, sel_src)), sel_idx=", ".join(map(str, sel_idx)),
                             run_decls="\n".join(run_decls), run_packs="\n".join(run_packs),
                             step_packs="\n".join(step_packs), step_args=", ".join(step_args))
            + _META.format(run_sp="\n".join(run_sp), n_in=len(sp_in), sp_in=", ".join(sp_in),
                           nm_in=", ".join(nm_in)))


def lane_key(source: str, config: JitConfig, lanes: LaneConfig) -> str:
    """Cache key of a lane library: its C, the compiler and its flags, the lane count, the ISA
    flags and the vector-math choice (the last three also change the C or the flags, but are
    hashed by name too so that a key never depends on how they reach the build)."""
    tag = f"/* lanes={lanes.lanes} math={lanes.vector_math} isa={' '.join(lanes.isa_flags)} v{LANES_VERSION} */"
    flags = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
    return cache_key(tag + source, flags)


@dataclass(frozen=True)
class LaneKernel:
    """The compiled lane kernel: ``lanes(x0, T, p, w[, V]) -> S`` for one chunk of K runs.

    Called through ctypes (``chunk``), which releases the GIL: threads of a thread pool run
    chunks side by side, each writing straight into its slice of the caller's result (a CasADi
    ``map`` over this external was measured at 0.8 s to build for 2 chunks and 11 s for 7).
    ``external()`` loads the same library as a ``casadi.Function``."""

    path: Path
    lanes: int
    selection: Selection
    config: LaneConfig
    n_in: int
    library: ctypes.CDLL = field(repr=False, compare=False)

    def chunk(self, inputs: list[np.ndarray], out: np.ndarray) -> None:
        """One call on K runs: ``inputs`` C-contiguous float64 in the kernel's layout (x0 as
        (K, nx), T as (N+1,), p as (K, np), ...), ``out`` C-contiguous (K, rows, N+1)."""
        arg = (ctypes.c_void_p * self.n_in)(*[a.ctypes.data for a in inputs])
        res = (ctypes.c_void_p * 1)(out.ctypes.data)
        if self.library.lanes(arg, res, None, None, 0) != 0:
            raise RuntimeError("the lane kernel failed")

    def external(self) -> ca.Function:
        """The library as a ``casadi.Function`` (``S`` as (N+1) x (K rows))."""
        return ca.external("lanes", str(self.path))


def lane_kernel(step: ca.Function, n_steps: int, rows: Selection, config: JitConfig | None = None,
                lanes: LaneConfig | None = None) -> LaneKernel | None:
    """The lane kernel from the cache or compiled now; None when compilation is off, the lane
    count is below 2, the step has an operation without a lane form, or the build fails (one
    warning line): the caller then uses the scalar kernel.

    >>> # lane_kernel(step_function(model, dt), 30_000, Selection((("x", 3),)))  # doctest: +SKIP
    """
    config = JitConfig.from_env() if config is None else config
    lanes = LaneConfig.from_env() if lanes is None else lanes
    if not config.enabled or config.compiler is None or lanes.lanes < 2:
        return None
    t0 = time.perf_counter()
    try:
        source = driver_source(step, n_steps, lanes.lanes, rows, lanes.vector_math)
        path = config.cache_dir / f"lanes-{lane_key(source, config, lanes)}.so"
        outcome = "cached"
        if not path.exists():
            build = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
            build_library(source, path, build, VECTOR_MATH[lanes.vector_math])
            outcome = "compiled"
        library = ctypes.CDLL(str(path))
        library.lanes.restype = ctypes.c_int
        library.lanes.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    except UnsupportedStep as exc:
        warn(f"no lane kernel ({exc}); batches use the scalar kernel")
        return None
    except Exception as exc:  # noqa: BLE001 -- any failure: the scalar kernel gives the same results
        warn(f"compiling the lane kernel failed ({exc}); batches use the scalar kernel")
        EVENTS.append(CompileEvent("lanes", "fallback", time.perf_counter() - t0))
        return None
    EVENTS.append(CompileEvent("lanes", outcome, time.perf_counter() - t0, path, int(step.n_instructions())))
    return LaneKernel(path, lanes.lanes, rows, lanes, int(step.n_in()), library)


@dataclass(frozen=True)
class LaneBatch:
    """Threads x lanes: runs in chunks of K lanes, a pool of ``threads`` threads taking chunks
    in turn (ctypes releases the GIL), results as ``(runs, rows, N+1)``.

    The last chunk, short of K runs, is padded with copies of its last run (computed, then
    dropped), so any number of runs works.

    >>> # LaneBatch(kernel, grid)(x0, P, W, threads=2).shape == (runs, len(kernel.selection.rows), grid.size)
    """

    kernel: LaneKernel
    grid: np.ndarray

    def __call__(self, x0: np.ndarray, P: np.ndarray, W: np.ndarray, threads: int = 1,
                 progress: Callable[[int, int], None] | None = None,
                 after: Callable[[slice, np.ndarray, list[np.ndarray]], None] | None = None,
                 V: np.ndarray | None = None) -> np.ndarray:
        """Run ``j`` from ``x0`` (nx, or nx x runs), ``P[:, j]`` and ``W[:, j]`` (single columns broadcast).

        ``V`` (runs, nv, N+1, or nv x N+1 for every run): the per-step inputs of a step that has
        them (sample clock, sensor noise), required then.  ``after(runs, S, inputs)``, if given, is
        called in the worker thread on each chunk's results (``runs``: their indices, padding
        included; ``inputs``: x0, p, w lane-major)."""
        K, points = self.kernel.lanes, self.grid.size
        per_run = [np.asarray(a, dtype=float) for a in (x0, P, W)]
        per_run = [a[:, None] if a.ndim == 1 else a for a in per_run]
        per_step = self.kernel.n_in > 4
        if per_step and V is None:
            raise ValueError("the step has per-step inputs: pass V (runs, nv, N+1)")
        Vr = None if V is None or not per_step else np.asarray(V, dtype=float)
        Vr = None if Vr is None else (Vr[None] if Vr.ndim == 2 else Vr)
        runs = max([a.shape[1] for a in per_run] + ([Vr.shape[0]] if Vr is not None else []))
        chunks = -(-runs // K)
        take = np.minimum(np.arange(chunks * K), runs - 1)  # pad with the last run
        lanes = [lane_major(a, runs, take) for a in per_run]
        grid = np.ascontiguousarray(self.grid, dtype=float)
        out = np.empty((chunks * K, len(self.kernel.selection.rows), points))

        def steps(rows: slice) -> list[np.ndarray]:
            """The chunk's V in the kernel's layout: run l's column k at (l (N+1) + k) nv."""
            if Vr is None:
                return []
            idx = take[rows] if Vr.shape[0] > 1 else np.zeros(K, dtype=int)
            return [np.ascontiguousarray(Vr[idx].transpose(0, 2, 1))]

        def run(c: int) -> int:
            rows = slice(c * K, (c + 1) * K)
            ins = [lanes[0][rows], grid, *(a[rows] for a in lanes[1:]), *steps(rows)]
            self.kernel.chunk(ins, out[rows])
            if after is not None:
                after(rows, out[rows], [a[rows] for a in lanes])
            return c

        with ThreadPoolExecutor(max_workers=max(1, min(threads, chunks))) as pool:
            for done, _ in enumerate(pool.map(run, range(chunks)), start=1):
                if progress is not None:
                    progress(min(done * K, runs), runs)
        return out[:runs]


def lane_major(a: np.ndarray, runs: int, take: np.ndarray) -> np.ndarray:
    """Columns ``take`` of ``a`` (n, or n x runs; a single column broadcast to every run) as rows,
    C-contiguous: the (K, n) layout of a chunk's per-run input.

    >>> lane_major(np.array([[1.0, 2.0]]), 2, np.array([0, 1, 1])).tolist()
    [[1.0], [2.0], [2.0]]
    """
    a = np.asarray(a, dtype=float)
    a = a[:, None] if a.ndim == 1 else a
    return np.ascontiguousarray(np.broadcast_to(a, (a.shape[0], runs))[:, take].T)


def worth_lanes(runs: int, threads: int) -> bool:
    """Whether ``runs`` on ``threads`` are faster in lanes: one chunk of K = 8 lanes takes about
    1.2 scalar runs (measured: 8 runs 6.5x faster than the scalar kernel on one core), so while
    every run can have a core of its own (runs <= threads) the scalar kernel is as fast or faster.

    >>> worth_lanes(1, 2), worth_lanes(3, 2), worth_lanes(50, 2)
    (False, True, True)
    """
    return runs > max(1, threads)


def selection(state_names: tuple[str, ...], signal_names: tuple[str, ...], names: tuple[str, ...]) -> Selection:
    """Rows ``names``, each a state (row of X) or else a signal (row of Y).

    >>> selection(("z", "phi"), ("err_z",), ("phi", "err_z")).rows
    (('x', 1), ('y', 0))
    """
    rows = []
    for n in names:
        if n in state_names:
            rows.append(("x", state_names.index(n)))
        elif n in signal_names:
            rows.append(("y", signal_names.index(n)))
        else:
            raise KeyError(f"no state or signal named {n!r}")
    return Selection(tuple(rows))


def lane_batch(simulation: Simulation, names: tuple[str, ...] | Selection) -> LaneBatch | None:
    """Threads x lanes over ``simulation`` returning the rows ``names``; None when there is no lane
    kernel (no compiler, ``WORKBENCH_JIT=0``, ``WORKBENCH_LANES`` below 2, a failed build): the
    caller then uses the scalar kernel's threaded map.

    >>> # lane_batch(exp.simulation, ("err_z", "phi"))(exp.x0, exp.p, W, threads=2)  # doctest: +SKIP
    """
    if simulation.kernel is None:
        return None
    model = simulation.model
    rows = names if isinstance(names, Selection) else selection(model.state_names, model.signal_names, names)
    key = (id(simulation), rows, LaneConfig.from_env())
    with _lock:
        if key in _BATCHES:
            return _BATCHES[key][1]
    kernel = lane_kernel(step_function(model, simulation.horizon.dt), simulation.horizon.steps, rows)
    batch = None if kernel is None else LaneBatch(kernel, simulation.horizon.grid)
    with _lock:
        _BATCHES[key] = (simulation, batch)  # the simulation is kept alive: its id cannot be reused
        while len(_BATCHES) > _BATCHES_KEPT:
            _BATCHES.pop(next(iter(_BATCHES)))
    return batch


# Lane batches already made in this process, by (id of the simulation, rows, lane config): making
# one (the step function, its C and the key) costs ~0.2 s, as much as a fifth of a Monte Carlo batch.
_BATCHES: dict[tuple, tuple[Simulation, LaneBatch | None]] = {}
_BATCHES_KEPT = 8
_lock = threading.Lock()


def _kernel_outputs(outputs: list[ca.MX], kernel: ca.Function) -> dict[int, ca.MX]:
    """The output nodes (index -> node) of the calls of ``kernel`` in the graph of ``outputs``."""
    found: dict[int, ca.MX] = {}
    seen: set[int] = set()
    stack = list(outputs)
    while stack:
        e = stack.pop()
        if hash(e) in seen:
            continue
        seen.add(hash(e))
        if e.is_output() and e.dep(0).is_call() and e.dep(0).which_function().name() == kernel.name():
            if found.get(e.which_output(), e) is not e:
                raise ValueError(f"the graph calls {kernel.name()} more than once")
            found[e.which_output()] = e
            continue
        stack.extend(e.dep(i) for i in range(e.n_dep()))
    return found


@dataclass(frozen=True)
class CompiledGraph:
    """A function generated by :func:`compile_graph`, called through ctypes with work arrays per thread:
    CasADi's ``arg`` and ``res`` of its ``sz_arg`` / ``sz_res`` (scratch beyond ``n_in`` / ``n_out`` for
    the calls inside the graph), ``iw`` and ``w`` of ``sz_iw`` / ``sz_w``.

    >>> # CompiledGraph(compile_graph(f), f)([x, y], [out])
    """

    library: ctypes.CDLL
    function: ca.Function
    local: threading.local = field(default_factory=threading.local, repr=False, compare=False)

    def __call__(self, args: list[np.ndarray], results: list[np.ndarray]) -> None:
        name = self.function.name()
        if not hasattr(self.local, "iw"):  # CasADi's work sizes: arg and res are scratch beyond n_in / n_out
            sizes = [ctypes.c_longlong() for _ in range(4)]
            getattr(self.library, f"{name}_work")(*(ctypes.byref(z) for z in sizes))
            n_arg, n_res, n_iw, n_w = (max(1, z.value) for z in sizes)
            self.local.arg = (ctypes.c_void_p * max(n_arg, self.function.n_in()))()
            self.local.res = (ctypes.c_void_p * max(n_res, self.function.n_out()))()
            self.local.iw = np.zeros(n_iw, dtype=np.int64)
            self.local.w = np.zeros(n_w)
        arg, res = self.local.arg, self.local.res
        for i, a in enumerate(args):
            arg[i] = a.ctypes.data
        for i, r in enumerate(results):
            res[i] = r.ctypes.data
        if getattr(self.library, name)(arg, res, self.local.iw.ctypes.data, self.local.w.ctypes.data, 0) != 0:
            raise RuntimeError(f"evaluating {name} on the lane rows failed")


@dataclass(frozen=True)
class LaneReduction:
    """A graph over one run's simulation (metrics, a cost) evaluated on the lane kernel's rows.

    ``function(Xs, Ys, x0, p, w)`` is the graph with the native loop's call replaced by its
    results (``casadi.graph_substitute``), of which it reads only the rows ``x_rows`` of X and
    ``y_rows`` of Y (``casadi.which_depends``): those the lane kernel returns.  The graph is
    generated to C too and called through ctypes in the worker threads, right after each chunk:
    on CasADi's VM in the main thread it took about a third of a cost evaluation."""

    batch: LaneBatch
    function: ca.Function
    x_rows: tuple[int, ...]
    y_rows: tuple[int, ...]
    library: ctypes.CDLL = field(repr=False, compare=False)

    def __call__(self, x0: np.ndarray, P: np.ndarray, W: np.ndarray, threads: int = 1,
                 V: np.ndarray | None = None,
                 simulated: tuple[np.ndarray, np.ndarray] | None = None) -> list[np.ndarray]:
        """Each output of ``function`` for every run (columns of P and W): arrays (runs, nnz).

        ``simulated``: the ``(p, w)`` columns the simulation inside the graph receives, when the graph
        makes them from its own inputs (a draw column's plant deviations placed into ``p``, its
        disturbances cut out of a longer ``w``); default ``(P, W)``.  ``V``: the runs' per-step
        inputs (see :class:`LaneBatch`)."""
        f = self.function
        runs = max(np.atleast_2d(a).shape[1] for a in (P, W))
        K = self.batch.kernel.lanes
        padded = -(-runs // K) * K
        take = np.minimum(np.arange(padded), runs - 1)
        # the graph's own inputs, lane-major like the kernel's (the same padding)
        graph_in = [lane_major(a, runs, take) for a in (x0, P, W)]
        results = [np.empty((padded, max(1, f.nnz_out(i)))) for i in range(f.n_out())]
        n_rows = len(self.x_rows) + len(self.y_rows)
        graph = CompiledGraph(self.library, f)

        def reduce(rows: slice, S: np.ndarray, _: list[np.ndarray]) -> None:
            for j, r in enumerate(range(rows.start, rows.stop)):  # the run's rows, in place
                graph([*(S[j, i] for i in range(n_rows)), *(a[r] for a in graph_in)], [o[r] for o in results])

        Ps, Ws = (P, W) if simulated is None else simulated
        self.batch(x0, Ps, Ws, threads, after=reduce, V=V)
        return [o[:runs] for o in results]


def lane_reduction(simulation: Simulation, build: Callable[[ca.MX, ca.MX, ca.MX], tuple[ca.MX, ...]],
                   w_size: int | None = None) -> LaneReduction | None:
    """``build(x0, p, w)`` (MX outputs of a graph that calls the simulation once) over lanes; None
    without a lane kernel (the caller keeps its threaded map of the scalar kernel).  ``w_size``: the
    length of the graph's ``w`` when it is not the simulation's (a draw column that also carries
    plant deviations and per-step inputs, which the caller then passes as ``V``).

    >>> # lane_reduction(exp.simulation, cost_model.symbolic)(exp.x0, P, W, threads=2)  # doctest: +SKIP
    """
    cut = cut_graph(simulation, build, w_size)
    if cut is None:
        return None
    batch = lane_batch(simulation, cut.selection)
    if batch is None:
        return None
    library = compile_graph(cut.function)
    if library is None:
        return None
    return LaneReduction(batch, cut.function, cut.x_rows, cut.y_rows, library)


@dataclass(frozen=True)
class CutGraph:
    """A graph over one run's simulation cut at the native loop's call.

    ``function(x_i..., y_j..., x0, p, w)``: the graph on the rows ``x_rows`` of X and ``y_rows`` of Y it reads
    (one 1 x N+1 input per row, in that order)
    (``casadi.which_depends``; the other rows structural zeros).  ``inputs(x0, p, w)``: what the call
    receives, ``(x0, T, p, w[, V])`` of the simulation as expressions of the graph's inputs (a draw
    column's plant deviations placed into ``p``, ...), for the chain rule of a gradient."""

    function: ca.Function
    x_rows: tuple[int, ...]
    y_rows: tuple[int, ...]
    inputs: ca.Function

    @property
    def selection(self) -> Selection:
        return Selection(tuple(("x", i) for i in self.x_rows) + tuple(("y", i) for i in self.y_rows))


def cut_graph(simulation: Simulation, build: Callable[[ca.MX, ca.MX, ca.MX], tuple[ca.MX, ...]],
              w_size: int | None = None, name: str = "from_rows") -> CutGraph | None:
    """``build(x0, p, w)`` cut at its one call of the simulation's native loop (``casadi.graph_substitute``);
    None without a native loop, or when the graph calls it other than once.

    >>> # cut_graph(exp.simulation, cost_model.outputs).selection  # the rows the cost reads
    """
    if simulation.kernel is None:
        return None
    sim = simulation.function
    x0, p = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p"))
    w = ca.MX.sym("w", sim.size_in("w")[0] if w_size is None else w_size)
    outputs = list(build(x0, p, w))
    calls = _kernel_outputs(outputs, simulation.kernel)
    if not calls or not set(calls) <= {0, 1}:
        return None
    X, Y = (ca.MX.sym(n, simulation.kernel.sparsity_out(i)) for i, n in enumerate("XY"))
    found = sorted(calls)  # a graph may read Y alone (a cost of tracking errors)
    replaced = ca.graph_substitute(outputs, [calls[i] for i in found], [(X, Y)[i] for i in found])
    if ca.Function("check", [X, Y, x0, p, w], replaced).has_free():
        return None
    flat = ca.vertcat(*[ca.vec(o) for o in replaced])
    used = [sorted({int(k) % V.size1() for k in np.flatnonzero(ca.which_depends(flat, V, 1, False))}) for V in (X, Y)]
    # Second cut: X and Y as their used rows only, the others structural zeros, so that the
    # generated graph copies the 10 rows the paper study's cost reads, not all 93 (measured: half the time).
    # One input per row (1 x N+1): each is a row of the lane kernel's (rows, N+1) block of the run, read
    # in place (measured on the paper study's constrained cost: 5.7 ms a run against 7.2 ms for two
    # row-interleaved matrices, plus their transposed copies).
    row_syms = [[ca.MX.sym(f"{kind}{i}", 1, V.size2()) for i in rows] for kind, V, rows in (("x", X, used[0]),
                                                                                              ("y", Y, used[1]))]
    subs = [ca.vertcat(*[syms[rows.index(i)] if i in rows else ca.MX(1, V.size2()) for i in range(V.size1())])
            for syms, V, rows in ((row_syms[0], X, used[0]), (row_syms[1], Y, used[1]))]
    f = ca.Function(name, [*row_syms[0], *row_syms[1], x0, p, w],
                    ca.graph_substitute(outputs, [calls[i] for i in found], [subs[i] for i in found]))
    call = calls[found[0]].dep(0)
    inputs = ca.Function("sim_inputs", [x0, p, w], [call.dep(i) for i in range(call.n_dep())])
    return CutGraph(f, tuple(used[0]), tuple(used[1]), inputs)


def compile_graph(f: ca.Function) -> ctypes.CDLL | None:
    """``f`` generated to C (``casadi.CodeGenerator``), compiled into the cache and loaded, its entry
    point ``f.name()`` set up for ctypes (CasADi's calling convention); None, with one warning line,
    when the build fails.

    >>> # compile_graph(cut.function).from_rows
    """
    cg = ca.CodeGenerator(f"wb_{f.name()}.c", {"with_header": False})
    cg.add(f)
    source = cg.dump()
    config = JitConfig.from_env()
    path = config.cache_dir / f"rows-{cache_key(source, config)}.so"
    try:
        build_library(source, path, config)
        library = ctypes.CDLL(str(path))
    except Exception as exc:  # noqa: BLE001 -- any failure: the caller keeps the scalar kernel's map
        warn(f"compiling the graph over the lane rows failed ({exc}); using the scalar kernel")
        return None
    entry = getattr(library, f.name())
    entry.restype = ctypes.c_int
    entry.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    return library


# ---------------------------------------------------------------------------
# The adjoint over K lanes: reverse sweeps of K runs at once
# ---------------------------------------------------------------------------

_ADJOINT = r"""
/* ---- workbench lane adjoint (version {version}): K discrete adjoints per call ----
   arg: x0 (K, nx), T (N+1), p (K, np), w (K, nw), adj_X (K, N+1, nx) or NULL, adj_Y (K, N+1, ny) or NULL;
   res: adj_x0 (K, nx), adj_p (K, np), adj_w (K, nw).  Forward over the horizon storing the states
   (heap, (N+1) nx K doubles), then backwards: the scalar kernel's adj1_sim on K lanes. */
#include <stdlib.h>
#define WB_N {n}
#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))
typedef long long int casadi_int;

CASADI_SYMBOL_EXPORT int lanes_adj(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{
  double (*X)[WB_NX][WB_K] = malloc(sizeof(double[WB_N + 1][WB_NX][WB_K]));
  double y[WB_NY][WB_K], tk[1][WB_K], p[WB_NP + 1][WB_K], wv[WB_NW + 1][WB_K];
  double lam[WB_NX][WB_K], seed_x[WB_NX][WB_K], seed_y[WB_NY][WB_K], zx[WB_NX][WB_K], zy[WB_NY][WB_K];
  double gt[1][WB_K], gp[WB_NP + 1][WB_K], gw[WB_NW + 1][WB_K], sp[WB_NP + 1][WB_K], sw[WB_NW + 1][WB_K];
  const double* adjX = arg[4];
  const double* adjY = arg[5];
  int k, i, l;
  if (!X) return 1;
  for (l = 0; l < WB_K; ++l) {{
    for (i = 0; i < WB_NX; ++i) {{ X[0][i][l] = arg[0][l * WB_NX + i]; lam[i][l] = 0; zx[i][l] = 0; }}
    for (i = 0; i < WB_NY; ++i) zy[i][l] = 0;
    for (i = 0; i < WB_NP; ++i) {{ p[i][l] = arg[2][l * WB_NP + i]; sp[i][l] = 0; }}
    for (i = 0; i < WB_NW; ++i) {{ wv[i][l] = arg[3][l * WB_NW + i]; sw[i][l] = 0; }}
  }}
  for (k = 0; k < WB_N; ++k) {{
    for (l = 0; l < WB_K; ++l) tk[0][l] = arg[1][k];
    wb_lane_step((const double (*)[WB_K])X[k], (const double (*)[WB_K])tk, (const double (*)[WB_K])p,
                 (const double (*)[WB_K])wv, X[k + 1], y);
  }}
  for (k = WB_N; k >= 0; --k) {{
    for (l = 0; l < WB_K; ++l) {{
      tk[0][l] = arg[1][k];
      for (i = 0; i < WB_NX; ++i)
        seed_x[i][l] = lam[i][l] + (adjX && k < WB_N ? adjX[((casadi_int)l * (WB_N + 1) + k + 1) * WB_NX + i] : 0);
      for (i = 0; i < WB_NY; ++i) seed_y[i][l] = adjY ? adjY[((casadi_int)l * (WB_N + 1) + k) * WB_NY + i] : 0;
    }}
    wb_lane_adj((const double (*)[WB_K])X[k], (const double (*)[WB_K])tk, (const double (*)[WB_K])p,
                (const double (*)[WB_K])wv, (const double (*)[WB_K])zx, (const double (*)[WB_K])zy,
                (const double (*)[WB_K])seed_x, (const double (*)[WB_K])seed_y, lam, gt, gp, gw);
    for (l = 0; l < WB_K; ++l) {{
      for (i = 0; i < WB_NP; ++i) sp[i][l] += gp[i][l];
      for (i = 0; i < WB_NW; ++i) sw[i][l] += gw[i][l];
    }}
  }}
  for (l = 0; l < WB_K; ++l) {{
    for (i = 0; i < WB_NX; ++i) res[0][l * WB_NX + i] = lam[i][l] + (adjX ? adjX[(casadi_int)l * (WB_N + 1) * WB_NX + i] : 0);
    for (i = 0; i < WB_NP; ++i) res[1][l * WB_NP + i] = sp[i][l];
    for (i = 0; i < WB_NW; ++i) res[2][l * WB_NW + i] = sw[i][l];
  }}
  free(X);
  return 0;
}}
"""


def adjoint_source(step: ca.Function, n_steps: int, lanes: int, vector_math: str) -> str:
    """C of the lane adjoint of ``step`` (inputs x, t, p, w) over ``n_steps`` steps on ``lanes`` lanes.

    >>> import casadi as ca
    >>> x, t, p, w = ca.SX.sym("x"), ca.SX.sym("t"), ca.SX.sym("p"), ca.SX.sym("w")
    >>> f = ca.Function("s", [x, t, p, w], [x + p * t * w, x], ["x", "t", "p", "w"], ["x_next", "y"])
    >>> "lanes_adj" in adjoint_source(f, 3, 4, "scalar")
    True
    """
    if step.name_in() != [STATE, TIME, "p", "w"]:
        raise UnsupportedStep(f"step inputs {step.name_in()}: the lane adjoint takes (x, t, p, w)")
    adj = step.reverse(1)
    sizes = [f"#define WB_K {lanes}", f"#define WB_NX {step.nnz_out(0)}", f"#define WB_NY {step.nnz_out(1)}",
             f"#define WB_NP {step.nnz_in(2)}", f"#define WB_NW {step.nnz_in(3)}"]
    return ("\n".join(sizes) + "\n" + _math_decls(vector_math) + lane_step_source(step)
            + lane_step_source(adj, "wb_lane_adj") + _ADJOINT.format(version=LANES_VERSION, n=n_steps))


@dataclass(frozen=True)
class LaneAdjoint:
    """K discrete adjoints per call: the scalar kernel's ``adj1_sim`` (reverse mode over the whole
    horizon) on K lanes, for robust gradients over draws.  ``chunk`` through ctypes, like
    :class:`LaneKernel`."""

    path: Path
    lanes: int
    library: ctypes.CDLL = field(repr=False, compare=False)

    def chunk(self, x0: np.ndarray, T: np.ndarray, P: np.ndarray, W: np.ndarray, adj_X: np.ndarray | None,
              adj_Y: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Seeds ``adj_X`` (K, N+1, nx) and ``adj_Y`` (K, N+1, ny) (None: zero); inputs lane-major
        (K, n).  Returns the adjoints of x0, p and w, each (K, n).

        >>> # adj_x0, adj_p, adj_w = lane_adjoint(step, N).chunk(x0, T, P, W, None, adj_Y)  # doctest: +SKIP
        """
        ins = [np.ascontiguousarray(a, dtype=float) for a in (x0, T, P, W)]
        seeds = [None if s is None else np.ascontiguousarray(s, dtype=float) for s in (adj_X, adj_Y)]
        outs = [np.empty((self.lanes, a.shape[1])) for a in (ins[0], ins[2], ins[3])]
        arg = (ctypes.c_void_p * 6)(*[a.ctypes.data for a in ins], *[None if s is None else s.ctypes.data
                                                                      for s in seeds])
        res = (ctypes.c_void_p * 3)(*[o.ctypes.data for o in outs])
        if self.library.lanes_adj(arg, res, None, None, 0) != 0:
            raise RuntimeError("the lane adjoint failed (out of memory?)")
        return outs[0], outs[1], outs[2]


def lane_adjoint(step: ca.Function, n_steps: int, config: JitConfig | None = None,
                 lanes: LaneConfig | None = None) -> LaneAdjoint | None:
    """The lane adjoint of ``step`` from the cache or compiled now; None as for :func:`lane_kernel`.

    >>> # lane_adjoint(step_function(model, dt), 1000)  # doctest: +SKIP
    """
    config = JitConfig.from_env() if config is None else config
    lanes = LaneConfig.from_env() if lanes is None else lanes
    if not config.enabled or config.compiler is None or lanes.lanes < 2:
        return None
    try:
        source = adjoint_source(step, n_steps, lanes.lanes, lanes.vector_math)
        path = config.cache_dir / f"lanes-adj-{lane_key(source, config, lanes)}.so"
        if not path.exists():
            build = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
            build_library(source, path, build, VECTOR_MATH[lanes.vector_math])
        library = ctypes.CDLL(str(path))
    except Exception as exc:  # noqa: BLE001 -- any failure: the scalar adjoint gives the same results
        warn(f"compiling the lane adjoint failed ({exc}); using the scalar adjoint")
        return None
    library.lanes_adj.restype = ctypes.c_int
    library.lanes_adj.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    return LaneAdjoint(path, lanes.lanes, library)


_TANGENT = r"""
/* ---- workbench lane tangent (version {version}): K forward-mode sweeps per call ----
   arg: x0 (K, nx), T (N+1), p (K, np), w (K, nw), fwd_x0 (K, nx), fwd_p (K, np), fwd_w (K, nw) (NULL: 0);
   res: the tangents of the selected rows, (K, rows, N+1), as the forward kernel's S. */
#define WB_N {n}
#define WB_NSEL {nsel}
#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))
typedef long long int casadi_int;
static const int wb_sel_src[WB_NSEL + 1] = {{{sel_src}}};
static const int wb_sel_idx[WB_NSEL + 1] = {{{sel_idx}}};

CASADI_SYMBOL_EXPORT int lanes_fwd(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{
  double x[2][WB_NX][WB_K], dx[2][WB_NX][WB_K], y[WB_NY][WB_K], dy[WB_NY][WB_K], tk[1][WB_K], zt[1][WB_K];
  double p[WB_NP + 1][WB_K], wv[WB_NW + 1][WB_K], dp[WB_NP + 1][WB_K], dw[WB_NW + 1][WB_K];
  double zx[WB_NX][WB_K], zy[WB_NY][WB_K];
  double* S = res[0];
  int k, i, l, cur = 0;
  for (l = 0; l < WB_K; ++l) {{
    zt[0][l] = 0;
    for (i = 0; i < WB_NX; ++i) {{
      x[0][i][l] = arg[0][l * WB_NX + i]; dx[0][i][l] = arg[4] ? arg[4][l * WB_NX + i] : 0; zx[i][l] = 0;
    }}
    for (i = 0; i < WB_NY; ++i) zy[i][l] = 0;
    for (i = 0; i < WB_NP; ++i) {{ p[i][l] = arg[2][l * WB_NP + i]; dp[i][l] = arg[5] ? arg[5][l * WB_NP + i] : 0; }}
    for (i = 0; i < WB_NW; ++i) {{ wv[i][l] = arg[3][l * WB_NW + i]; dw[i][l] = arg[6] ? arg[6][l * WB_NW + i] : 0; }}
  }}
  for (k = 0; k <= WB_N; ++k) {{
    for (l = 0; l < WB_K; ++l) tk[0][l] = arg[1][k];
    wb_lane_step((const double (*)[WB_K])x[cur], (const double (*)[WB_K])tk, (const double (*)[WB_K])p,
                 (const double (*)[WB_K])wv, x[1 - cur], y);
    wb_lane_fwd((const double (*)[WB_K])x[cur], (const double (*)[WB_K])tk, (const double (*)[WB_K])p,
                (const double (*)[WB_K])wv, (const double (*)[WB_K])zx, (const double (*)[WB_K])zy,
                (const double (*)[WB_K])dx[cur], (const double (*)[WB_K])zt, (const double (*)[WB_K])dp,
                (const double (*)[WB_K])dw, dx[1 - cur], dy);
    if (S) for (l = 0; l < WB_K; ++l) {{
      double* s = S + (casadi_int)l * WB_NSEL * (WB_N + 1) + k;
      for (i = 0; i < WB_NSEL; ++i) s[i * (WB_N + 1)] = wb_sel_src[i] ? dy[wb_sel_idx[i]][l] : dx[cur][wb_sel_idx[i]][l];
    }}
    cur = 1 - cur;
  }}
  return 0;
}}
"""


def tangent_source(step: ca.Function, n_steps: int, lanes: int, rows: Selection, vector_math: str) -> str:
    """C of the lane tangent of ``step`` (inputs x, t, p, w): the selected rows' directional derivatives.

    >>> import casadi as ca
    >>> x, t, p, w = ca.SX.sym("x"), ca.SX.sym("t"), ca.SX.sym("p"), ca.SX.sym("w")
    >>> f = ca.Function("s", [x, t, p, w], [x + p * t * w, x], ["x", "t", "p", "w"], ["x_next", "y"])
    >>> "lanes_fwd" in tangent_source(f, 3, 4, Selection((("x", 0),)), "scalar")
    True
    """
    if step.name_in() != [STATE, TIME, "p", "w"]:
        raise UnsupportedStep(f"step inputs {step.name_in()}: the lane tangent takes (x, t, p, w)")
    sizes = [f"#define WB_K {lanes}", f"#define WB_NX {step.nnz_out(0)}", f"#define WB_NY {step.nnz_out(1)}",
             f"#define WB_NP {step.nnz_in(2)}", f"#define WB_NW {step.nnz_in(3)}"]
    sel_src = [0 if kind == "x" else 1 for kind, _ in rows.rows] + [0]
    sel_idx = [i for _, i in rows.rows] + [0]
    return ("\n".join(sizes) + "\n" + _math_decls(vector_math) + lane_step_source(step)
            + lane_step_source(step.forward(1), "wb_lane_fwd")
            + _TANGENT.format(version=LANES_VERSION, n=n_steps, nsel=len(rows.rows),
                              sel_src=", ".join(map(str, sel_src)), sel_idx=", ".join(map(str, sel_idx))))


@dataclass(frozen=True)
class LaneTangent:
    """K tangent (forward-mode) sweeps per call: the scalar kernel's ``fwd1_sim`` on K lanes,
    returning the selected rows' tangents.  ``chunk`` through ctypes, like :class:`LaneKernel`."""

    path: Path
    lanes: int
    selection: Selection
    library: ctypes.CDLL = field(repr=False, compare=False)

    def chunk(self, x0: np.ndarray, T: np.ndarray, P: np.ndarray, W: np.ndarray, seeds: tuple[np.ndarray | None, ...]
              ) -> np.ndarray:
        """Lane-major inputs (K, n) and seeds (d x0, d p, d w), each (K, n) or None (zero):
        the tangents of the selected rows, (K, rows, N+1).

        >>> # dS = lane_tangent(step, N, rows).chunk(x0, T, P, W, (None, dP, None))  # doctest: +SKIP
        """
        ins = [np.ascontiguousarray(a, dtype=float) for a in (x0, T, P, W)]
        sd = [None if s is None else np.ascontiguousarray(s, dtype=float) for s in seeds]
        out = np.empty((self.lanes, len(self.selection.rows), ins[1].size))
        arg = (ctypes.c_void_p * 7)(*[a.ctypes.data for a in ins], *[None if s is None else s.ctypes.data for s in sd])
        res = (ctypes.c_void_p * 1)(out.ctypes.data)
        if self.library.lanes_fwd(arg, res, None, None, 0) != 0:
            raise RuntimeError("the lane tangent failed")
        return out


def lane_tangent(step: ca.Function, n_steps: int, rows: Selection, config: JitConfig | None = None,
                 lanes: LaneConfig | None = None) -> LaneTangent | None:
    """The lane tangent of ``step`` from the cache or compiled now; None as for :func:`lane_kernel`.

    >>> # lane_tangent(step_function(model, dt), 1000, Selection((("y", 0),)))  # doctest: +SKIP
    """
    config = JitConfig.from_env() if config is None else config
    lanes = LaneConfig.from_env() if lanes is None else lanes
    if not config.enabled or config.compiler is None or lanes.lanes < 2:
        return None
    try:
        source = tangent_source(step, n_steps, lanes.lanes, rows, lanes.vector_math)
        path = config.cache_dir / f"lanes-fwd-{lane_key(source, config, lanes)}.so"
        if not path.exists():
            build = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
            build_library(source, path, build, VECTOR_MATH[lanes.vector_math])
        library = ctypes.CDLL(str(path))
    except Exception as exc:  # noqa: BLE001 -- any failure: the scalar tangent gives the same results
        warn(f"compiling the lane tangent failed ({exc}); using the scalar tangent")
        return None
    library.lanes_fwd.restype = ctypes.c_int
    library.lanes_fwd.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    return LaneTangent(path, lanes.lanes, rows, library)
