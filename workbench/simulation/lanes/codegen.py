"""C of one SX step over K lanes: the step's algorithm as the body of one ``#pragma omp simd``
loop, in the form CasADi's own code generator writes each operation, and the declarations of the
library functions it calls (a vector library's variants, or the scalar libm per lane)."""

from __future__ import annotations

import casadi as ca

from workbench.simulation.lanes.config import LaneConfig
from workbench.simulation.lanes.schedule import call_rounds, instructions


def _c(v: float) -> str:
    if v != v:
        return "(0.0/0.0)"
    if v in (float("inf"), float("-inf")):
        return "(1.0/0.0)" if v > 0 else "(-1.0/0.0)"
    return repr(float(v))


# One CasADi op -> C on scalars a, b, in the form CasADi's own code generator writes them
# (casadi_fabs and casadi_sign included), so that the lane arithmetic is the scalar kernel's.
# Library functions are called as wb_<name> (declared by _math_decls).
LIBM_UNARY: tuple[str, ...] = ("exp", "log", "sin", "cos", "tan", "asin", "acos", "atan", "sinh", "cosh", "tanh", "erf", "log1p", "expm1")
LIBM_BINARY: tuple[str, ...] = ("pow", "atan2", "fmod")
_UNARY = {
    ca.OP_NEG: "(-{a})",
    ca.OP_SQ: "({a}*{a})",
    ca.OP_TWICE: "(2.*{a})",
    ca.OP_INV: "(1./{a})",
    ca.OP_FABS: "({a}>0 ? {a} : -{a})",
    ca.OP_SIGN: "({a}<0 ? -1. : {a}>0 ? 1. : {a})",
    ca.OP_NOT: "(!{a})",
    ca.OP_SQRT: "__builtin_sqrt({a})",
    ca.OP_FLOOR: "__builtin_floor({a})",
    ca.OP_CEIL: "__builtin_ceil({a})",
    ca.OP_ASSIGN: "{a}",
    **{getattr(ca, f"OP_{f.upper()}"): f"wb_{f}({{a}})" for f in LIBM_UNARY},
}
_BINARY = {
    ca.OP_ADD: "({a}+{b})",
    ca.OP_SUB: "({a}-{b})",
    ca.OP_MUL: "({a}*{b})",
    ca.OP_DIV: "({a}/{b})",
    ca.OP_LT: "({a}<{b})",
    ca.OP_LE: "({a}<={b})",
    ca.OP_EQ: "({a}=={b})",
    ca.OP_NE: "({a}!={b})",
    ca.OP_AND: "({a}&&{b})",
    ca.OP_OR: "({a}||{b})",
    ca.OP_IF_ELSE_ZERO: "({a}?{b}:0)",
    ca.OP_POW: "wb_pow({a},{b})",
    ca.OP_CONSTPOW: "wb_pow({a},{b})",
    ca.OP_ATAN2: "wb_atan2({a},{b})",
    # fmin/fmax as selects with C99's NaN rule (the non-NaN operand): gcc has no vector form of the
    # library calls without -ffinite-math-only, and one scalar call in the loop body left the whole
    # step unvectorised (measured: the step with rotor limits 60 ms a run against 16 without)
    ca.OP_FMOD: "wb_fmod({a},{b})",
    ca.OP_FMIN: "(({a}<{b} || {b}!={b}) ? {a} : {b})",
    ca.OP_FMAX: "(({a}>{b} || {b}!={b}) ? {a} : {b})",
    ca.OP_COPYSIGN: "__builtin_copysign({a},{b})",
}
# the operations emitted as calls of a library function (scheduled in rounds: schedule.py)
CALL_OPS = frozenset(getattr(ca, f"OP_{f.upper()}") for f in LIBM_UNARY + LIBM_BINARY) | {ca.OP_CONSTPOW}


class UnsupportedStep(ValueError):
    """The step uses an operation the lane generator does not emit (the scalar kernel is used)."""


def lane_step_source(step: ca.Function, name: str = "wb_lane_step") -> str:
    """C of ``name(in_0, ..., out_0, ...)``: ``step`` on K lanes, each argument ``double (*)[K]``
    (row = nonzero, column = lane).  One ``#pragma omp simd`` loop whose body is the step's
    algorithm, one statement per instruction, in the order of :func:`call_rounds`.

    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> "exp" in lane_step_source(ca.Function("f", [x], [ca.exp(x) * 2]))
    True
    """
    lines = []
    for ins in call_rounds(instructions(step), CALL_OPS):
        op, k, a = ins.op, ins.k, [f"v{j}" for j in ins.operands]
        if op == ca.OP_INPUT:
            i, nz = step.instruction_input(k)
            lines.append(f"const double v{k}=i{i}[{nz}][l];")
        elif op == ca.OP_OUTPUT:
            o, nz = step.instruction_output(k)
            lines.append(f"o{o}[{nz}][l]={a[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"const double v{k}={_c(step.instruction_constant(k))};")
        elif op in _UNARY:
            lines.append(f"const double v{k}={_UNARY[op].format(a=a[0])};")
        elif op in _BINARY:
            lines.append(f"const double v{k}={_BINARY[op].format(a=a[0], b=a[1])};")
        else:
            raise UnsupportedStep(f"operation {op} of {step.name()} has no lane form")
    args = [f"const double (*restrict i{i})[WB_K]" for i in range(step.n_in())]
    args += [f"double (*restrict o{i})[WB_K]" for i in range(step.n_out())]
    body = "\n    ".join(lines)
    return (
        f"static void {name}({', '.join(args)}) {{\n  int l;\n  #pragma omp simd\n  for (l = 0; l < WB_K; ++l) {{\n    {body}\n  }}\n}}\n"
    )


ISA_RECORD = "workbench-lanes-isa="  # then the ISA's name and ";", in the library's bytes


def lane_prelude(config: LaneConfig) -> str:
    """The C every lane library starts with: its lane count, the record of the ISA it is built for
    (read back by :func:`recorded_isa` before the library is loaded) and the math declarations."""
    record = f"{ISA_RECORD}{config.isa.name};lanes={config.lanes};"
    head = f'#define WB_K {config.lanes}\n__attribute__((used)) static const char wb_isa_record[] = "{record}";\n'
    return head + _math_decls(config.functions)


def recorded_isa(library: bytes) -> str | None:
    """The ISA name recorded in a lane library's bytes (:func:`lane_prelude`), None without a record.

    >>> recorded_isa(b"...workbench-lanes-isa=avx2;lanes=8;...")
    'avx2'
    """
    at = library.find(ISA_RECORD.encode())
    if at < 0:
        return None
    start = at + len(ISA_RECORD)
    return library[start : library.find(b";", start)].decode(errors="replace")


def _math_decls(functions: tuple[str, ...]) -> str:
    """Declarations of the wb_<f> functions the lane step calls.

    Each of ``functions`` (those the vector library has for the ISA) is the library's ``f`` under
    another C name (``__asm__``: not a gcc builtin, so gcc cannot merge sin and cos into a ``sincos``
    that has no vector form) declared ``omp declare simd``: gcc calls its vector variant
    ``_ZGV<isa>N<width>v_f`` (the vector function ABI), which libmvec and SLEEF's GNU-ABI library
    export.  glibc's own headers declare these only under -ffast-math, which would also drop NaN
    semantics.  Any other ``wb_f`` is a SIMD-clonable wrapper that calls the scalar libm once per
    lane: the rest of the step stays vectorised."""
    lines = []
    for f, arity in [(f, 1) for f in LIBM_UNARY] + [(f, 2) for f in LIBM_BINARY]:
        params = ", ".join(["double"] * arity)
        if f in functions:
            lines.append(f'_Pragma("omp declare simd notinbranch") __attribute__((const)) double wb_{f}({params}) __asm__("{f}");')
        else:
            names = ", ".join(f"double {v}" for v in "ab"[:arity])
            lines.append(f'__attribute__((const)) double wb_libm_{f}({params}) __asm__("{f}");')
            lines.append(
                f'_Pragma("omp declare simd notinbranch") __attribute__((noinline, const, unused)) '
                f"static double wb_{f}({names}) {{ return wb_libm_{f}({', '.join('ab'[:arity])}); }}"
            )
    return "\n".join(lines) + "\n"


# Step inputs by role: the state, the time row (one value per step, shared by the lanes), the
# per-step exogenous input v (column k of each run's V), and the rest (per run, constant).
STATE, TIME, PER_STEP = "x", "t", "v"
