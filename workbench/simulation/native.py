"""The whole horizon as one native loop: ``sim(x0, T, p, w[, V]) -> (X, Y)`` and its exact derivatives.

A step with a fifth input ``v`` (flight conditions: sample clock, sensor noise) gives a loop with a
fifth input ``V`` (nv x (N+1)), indexed like ``T``: column ``k`` at step ``k`` in the simulation,
the tangent and the adjoint sweep (which returns ``adj_V`` column by column).

CasADi generates C for one step ``step(x, t, p, w) -> (x_next, y)`` and for its
forward and reverse derivatives (``step.forward(1)``, ``step.reverse(1)``, exact AD
of the SX function).  A small C driver (below) loops them over the grid:

* ``sim``: ``x_{k+1}, y_k = step(x_k, T_k, p, w)`` for ``k = 0..N`` (the state after the last
  output point is not kept);
* ``fwd1_sim``: the tangent recursion (forward mode), step by step;
* ``adj1_sim``: the discrete adjoint, backwards over the stored trajectory (the
  nominal output ``X`` CasADi passes to every reverse call), accumulating ``p`` and ``w``.
  With a hold-step adjoint (a sampled loop, workbench/simulation/hold.py) it calls that one on the
  steps where the clock ``V[0, k]`` is 0 and the seeds of the control law's rows of ``Y`` are zero.

The library is loaded with ``casadi.external``: it is a ``casadi.Function`` like any
other, so Monte Carlo ``map``s, metric graphs and reverse-mode gradients use it
unchanged.  The driver is integrator plumbing only; every number it moves comes from
the generated step functions.  Why: a chain of thousands of block calls takes a
noticeable time to build in every process and runs its backward pass on CasADi's VM;
one loop builds at once, and its adjoint is native (measured in ``workbench bench``).

The generated step code lives in its own library, keyed by the sha256 of the generated C
of ``step`` (the derivatives are a deterministic function of ``step`` and of the CasADi
version, part of every key), so a warm process never builds the derivative graphs; the
driver, with the horizon length compiled in, is a second small library linked to it, so a
new horizon costs a fraction of a second of gcc, not seconds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

from workbench.simulation.compile import EVENTS, CompileEvent, JitConfig, build_library, cache_key, warn
from workbench.simulation.hold import HoldAdjoint

# Names of the generated step functions inside the library.
STEP, STEP_FWD, STEP_ADJ, STEP_ADJ_HOLD = "wb_step", "wb_step_fwd", "wb_step_adj", "wb_step_adj_hold"
DRIVER_VERSION = "10"  # part of every key: bump when the generated or driver code changes

_DRIVER = r"""
/* ---- workbench horizon driver (version {version}) ----
   Grid t_k = T[k], k = 0..N (N = WB_N steps): X[:, 0] = x0, X[:, k+1] = step_x(X[:, k], T[k]),
   Y[:, k] = step_y(X[:, k], T[k]); the state after the last output point is not kept.
   With per-step inputs (WB_NV > 0) the step also reads column k of V (nv x (N+1)), like T. */
#define WB_N {n}
#define WB_NV {nv}
#define WB_NIN {nin}
#define WB_NX {nx}
#define WB_NY {ny}
#define WB_NP {np}
#define WB_NW {nw}
#define WB_SZ_ARG {sz_arg}
#define WB_SZ_RES {sz_res}
#define WB_SZ_IW {sz_iw}
#define WB_SZ_W {sz_w}
#define WB_HOLD {hold}  /* 1: the step library has a hold-step adjoint */
#define WB_NHOLD {nhold}  /* the rows of Y it ignores */

/* The step functions' argument and result pointers live on this thread's stack, not in the
   caller's pointer workspace: in a threaded map the workspaces of neighbouring threads can
   share a cache line, which every step would write. */
#define WB_LOCAL_POINTERS const casadi_real* a[WB_SZ_ARG]; casadi_real* r[WB_SZ_RES]

static const casadi_int wb_sp_x[3] = {{WB_NX, 1, 1}};
static const casadi_int wb_sp_T[3] = {{1, WB_N + 1, 1}};
static const casadi_int wb_sp_p[3] = {{WB_NP, 1, 1}};
static const casadi_int wb_sp_w[3] = {{WB_NW, 1, 1}};
static const casadi_int wb_sp_X[3] = {{WB_NX, WB_N + 1, 1}};
static const casadi_int wb_sp_Y[3] = {{WB_NY, WB_N + 1, 1}};
#if WB_NV
static const casadi_int wb_sp_V[3] = {{WB_NV, WB_N + 1, 1}};
#endif

#if WB_HOLD
/* Hold steps (workbench/simulation/hold.py): where the clock V[0, k] is 0 and the seeds of these rows of Y are
   zero, the hold-step adjoint is the step's adjoint without the control law. */
static const casadi_int wb_hold_rows[WB_NHOLD + 1] = {{{hold_rows}-1}};
static int wb_holds(const casadi_real* V, const casadi_real* adj_Y, casadi_int k) {{
  casadi_int i;
  if (V && V[k * WB_NV] != 0) return 0;
  if (adj_Y) for (i = 0; i < WB_NHOLD; ++i) if (adj_Y[k * WB_NY + wb_hold_rows[i]] != 0) return 0;
  return 1;
}}
#define WB_STEP_ADJ(k) (wb_holds(WB_NV ? arg[WB_NIN - 1] : 0, arg[WB_NIN + 3], k) ? {step_adj_hold} : {step_adj})
#else
#define WB_STEP_ADJ(k) {step_adj}
#endif

static void wb_copy(const casadi_real* src, casadi_real* dst, casadi_int n) {{
  casadi_int i;
  for (i = 0; i < n; ++i) dst[i] = src ? src[i] : 0;
}}

/* Forward loop into X (nx x (N+1)) and Y (ny x (N+1)); either may be NULL (X: two scratch
   columns hold the state).  Uses 3 nx doubles of w, then the step's own work. */
static int wb_forward(const casadi_real* x0, const casadi_real* T, const casadi_real* p,
                      const casadi_real* wv, const casadi_real* V, casadi_real* X, casadi_real* Y,
                      const casadi_real** a, casadi_real** r, casadi_int* iw, casadi_real* w) {{
  casadi_real* scratch = w;
  casadi_real* x = X ? X : scratch;
  casadi_int k;
  w += 3 * WB_NX;
  wb_copy(x0, x, WB_NX);
  for (k = 0; k <= WB_N; ++k) {{
    a[0] = x; a[1] = T ? T + k : 0; a[2] = p; a[3] = wv;
#if WB_NV
    a[4] = V ? V + k * WB_NV : 0;
#endif
    r[0] = k == WB_N ? scratch + 2 * WB_NX : X ? X + (k + 1) * WB_NX : scratch + ((k + 1) % 2) * WB_NX;
    r[1] = Y ? Y + k * WB_NY : 0;
    if ({step}(a, r, iw, w, 0)) return 1;
    x = r[0];
  }}
  return 0;
}}

CASADI_SYMBOL_EXPORT int sim(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  WB_LOCAL_POINTERS;
  return wb_forward(arg[0], arg[1], arg[2], arg[3], WB_NV ? arg[WB_NIN - 1] : 0, res[0], res[1], a, r, iw, w);
}}

/* Tangents: arg = (x0, T, p, w[, V], out_X, out_Y, fwd_x0, fwd_T, fwd_p, fwd_w[, fwd_V]), res = (fwd_X, fwd_Y). */
CASADI_SYMBOL_EXPORT int fwd1_sim(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  WB_LOCAL_POINTERS;
  casadi_real* traj = w;
  casadi_real* dX = res[0] ? res[0] : traj + (WB_N + 1) * WB_NX;
  const casadi_real* X = arg[WB_NIN];
  casadi_int k;
  w += 2 * (WB_N + 1) * WB_NX;
  if (!X) {{
    if (wb_forward(arg[0], arg[1], arg[2], arg[3], WB_NV ? arg[WB_NIN - 1] : 0, traj, 0, a, r, iw, w)) return 1;
    X = traj;
  }}
  wb_copy(arg[WB_NIN + 2], dX, WB_NX);
  for (k = 0; k <= WB_N; ++k) {{
    a[0] = X + k * WB_NX; a[1] = arg[1] ? arg[1] + k : 0; a[2] = arg[2]; a[3] = arg[3];
    a[WB_NIN] = X + (k < WB_N ? k + 1 : k) * WB_NX; a[WB_NIN + 1] = 0;  /* the stored next state (the last: itself) */
    a[WB_NIN + 2] = dX + k * WB_NX; a[WB_NIN + 3] = arg[WB_NIN + 3] ? arg[WB_NIN + 3] + k : 0;
    a[WB_NIN + 4] = arg[WB_NIN + 4]; a[WB_NIN + 5] = arg[WB_NIN + 5];
#if WB_NV
    a[4] = arg[4] ? arg[4] + k * WB_NV : 0;
    a[WB_NIN + 6] = arg[WB_NIN + 6] ? arg[WB_NIN + 6] + k * WB_NV : 0;
#endif
    r[0] = k < WB_N ? dX + (k + 1) * WB_NX : w;
    r[1] = res[1] ? res[1] + k * WB_NY : 0;
    if ({step_fwd}(a, r, iw, w + WB_NX, 0)) return 1;
  }}
  return 0;
}}

/* Adjoint: arg = (x0, T, p, w[, V], out_X, out_Y, adj_X, adj_Y), res = (adj_x0, adj_T, adj_p, adj_w[, adj_V]). */
CASADI_SYMBOL_EXPORT int adj1_sim(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem) {{
  WB_LOCAL_POINTERS;
  casadi_real* traj = w;
  casadi_real* lam = traj + (WB_N + 1) * WB_NX;
  casadi_real* seed = lam + WB_NX;
  casadi_real* gp = seed + WB_NX;
  casadi_real* gw = gp + WB_NP;
  const casadi_real* X = arg[WB_NIN];
  const casadi_real* adj_X = arg[WB_NIN + 2];
  casadi_int k, i;
  w = gw + WB_NW;
  if (!X) {{
    if (wb_forward(arg[0], arg[1], arg[2], arg[3], WB_NV ? arg[WB_NIN - 1] : 0, traj, 0, a, r, iw, w)) return 1;
    X = traj;
  }}
  for (i = 0; i < WB_NX; ++i) lam[i] = 0;
  if (res[2]) for (i = 0; i < WB_NP; ++i) res[2][i] = 0;
  if (res[3]) for (i = 0; i < WB_NW; ++i) res[3][i] = 0;
  for (k = WB_N; k >= 0; --k) {{
    /* lam: adjoint of X[:, k+1] from the later steps (0 past the last point) */
    for (i = 0; i < WB_NX; ++i) seed[i] = lam[i] + (adj_X && k < WB_N ? adj_X[(k + 1) * WB_NX + i] : 0);
    a[0] = X + k * WB_NX; a[1] = arg[1] ? arg[1] + k : 0; a[2] = arg[2]; a[3] = arg[3];
    a[WB_NIN] = X + (k < WB_N ? k + 1 : k) * WB_NX; a[WB_NIN + 1] = 0;  /* the stored next state (the last: itself) */
    a[WB_NIN + 2] = seed; a[WB_NIN + 3] = arg[WB_NIN + 3] ? arg[WB_NIN + 3] + k * WB_NY : 0;
    r[0] = lam; r[1] = res[1] ? res[1] + k : 0; r[2] = gp; r[3] = gw;
#if WB_NV
    a[4] = arg[4] ? arg[4] + k * WB_NV : 0;
    r[4] = res[4] ? res[4] + k * WB_NV : 0;
#endif
    if (WB_STEP_ADJ(k)(a, r, iw, w, 0)) return 1;
    if (res[2]) for (i = 0; i < WB_NP; ++i) res[2][i] += gp[i];
    if (res[3]) for (i = 0; i < WB_NW; ++i) res[3][i] += gw[i];
  }}
  if (res[0]) for (i = 0; i < WB_NX; ++i) res[0][i] = lam[i] + (adj_X ? adj_X[i] : 0);
  return 0;
}}
"""

# Metadata CasADi's external loader reads: counts, names, sparsities, work sizes.
_META = r"""
CASADI_SYMBOL_EXPORT casadi_int {name}_n_in(void) {{ return {n_in}; }}
CASADI_SYMBOL_EXPORT casadi_int {name}_n_out(void) {{ return {n_out}; }}
static const casadi_int* {name}_sp_in[{n_in}] = {{{sp_in}}};
static const casadi_int* {name}_sp_out[{n_out}] = {{{sp_out}}};
static const char* {name}_nm_in[{n_in}] = {{{nm_in}}};
static const char* {name}_nm_out[{n_out}] = {{{nm_out}}};
CASADI_SYMBOL_EXPORT const casadi_int* {name}_sparsity_in(casadi_int i) {{ return i >= 0 && i < {n_in} ? {name}_sp_in[i] : 0; }}
CASADI_SYMBOL_EXPORT const casadi_int* {name}_sparsity_out(casadi_int i) {{ return i >= 0 && i < {n_out} ? {name}_sp_out[i] : 0; }}
CASADI_SYMBOL_EXPORT const char* {name}_name_in(casadi_int i) {{ return i >= 0 && i < {n_in} ? {name}_nm_in[i] : 0; }}
CASADI_SYMBOL_EXPORT const char* {name}_name_out(casadi_int i) {{ return i >= 0 && i < {n_out} ? {name}_nm_out[i] : 0; }}
CASADI_SYMBOL_EXPORT int {name}_work(casadi_int* sz_arg, casadi_int* sz_res, casadi_int* sz_iw, casadi_int* sz_w) {{
  if (sz_arg) *sz_arg = {n_in};
  if (sz_res) *sz_res = {n_out};
  if (sz_iw) *sz_iw = WB_SZ_IW;
  if (sz_w) *sz_w = {extra_w} + WB_SZ_W;
  return 0;
}}
"""

_NOMINAL_IN = ("x0", "T", "p", "w")
_NOMINAL_OUT = ("X", "Y")
_SPARSITY = {"x0": "wb_sp_x", "T": "wb_sp_T", "p": "wb_sp_p", "w": "wb_sp_w", "X": "wb_sp_X", "Y": "wb_sp_Y",
             "V": "wb_sp_V"}


def _meta(name: str, ins: list[tuple[str, str]], outs: list[tuple[str, str]], extra_w: str) -> str:
    """``ins``/``outs``: (name, nominal signal whose sparsity it has)."""
    def join(items: list[str]) -> str:
        return ", ".join(items)
    return _META.format(
        name=name, n_in=len(ins), n_out=len(outs), extra_w=extra_w,
        sp_in=join([_SPARSITY[s] for _, s in ins]), sp_out=join([_SPARSITY[s] for _, s in outs]),
        nm_in=join([f'"{n}"' for n, _ in ins]), nm_out=join([f'"{n}"' for n, _ in outs]))


def _signatures(nv: int) -> str:
    ins = _NOMINAL_IN + (("V",) if nv else ())
    nominal_in = [(n, n) for n in ins]
    nominal_out = [(n, n) for n in _NOMINAL_OUT]
    outs_as_in = [(f"out_{n}", n) for n in _NOMINAL_OUT]
    fwd_in = nominal_in + outs_as_in + [(f"fwd_{n}", n) for n in ins]
    fwd_out = [(f"fwd_{n}", n) for n in _NOMINAL_OUT]
    adj_in = nominal_in + outs_as_in + [(f"adj_{n}", n) for n in _NOMINAL_OUT]
    adj_out = [(f"adj_{n}", n) for n in ins]
    return (_meta("sim", nominal_in, nominal_out, "3 * WB_NX")
            + _meta("fwd1_sim", fwd_in, fwd_out, "(2 * WB_N + 6) * WB_NX")
            + _meta("adj1_sim", adj_in, adj_out, "(WB_N + 6) * WB_NX + WB_NP + WB_NW"))


def _renamed(f: ca.Function, name: str, cse: bool = False) -> ca.Function:
    """``f`` under another name, with dense inputs (but those it does not read at all) and dense outputs: the
    driver passes and reads whole columns, and generated code stores only structural nonzeros, so a sparse
    seed or result (the hold-step adjoint's seed of ``y``, its result in ``p``) would be misread.  With ``cse``
    its common subexpressions merged (the adjoint: 7 167 -> 6 788 instructions on the paper study, about 6 %
    faster)."""
    sx_in = [s if f.sparsity_in(i).nnz() == 0 else ca.SX.sym(f.name_in(i), *f.size_in(i))
             for i, s in enumerate(f.sx_in())]
    out = [ca.densify(o) for o in f.call(sx_in)]
    return ca.Function(name, sx_in, ca.cse(out) if cse else out, f.name_in(), f.name_out())


def _derivatives(step: ca.Function) -> tuple[ca.Function, ca.Function]:
    """Forward and reverse derivative of ``step``, checked not to read the nominal outputs (the driver passes
    the stored next state as ``out_x_next`` and NULL as ``out_y``; exact AD reads neither)."""
    fwd, adj = (_renamed(d, name, cse=True) for d, name in ((step.forward(1), STEP_FWD), (step.reverse(1), STEP_ADJ)))
    return _reads_no_nominal(step, fwd), _reads_no_nominal(step, adj)


def _reads_no_nominal(step: ca.Function, d: ca.Function, next_state: bool = False) -> ca.Function:
    """``d``, checked not to read ``step``'s nominal outputs (the driver passes NULL for ``out_y``); with
    ``next_state`` it may read ``out_x_next``: the driver passes the stored next state, at the last point the
    state itself."""
    for i in range(step.n_in() + int(next_state), step.n_in() + step.n_out()):
        if d.nnz_in(i) != 0:
            raise RuntimeError(f"{d.name()} reads the nominal output {d.name_in(i)}")
    return d


_PRELUDE = r"""
/* ---- workbench horizon driver: links to the step library ---- */
#ifndef casadi_real
#define casadi_real double
#endif
#ifndef casadi_int
#define casadi_int long long int
#endif
#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))
int {step}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int {step_fwd}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int {step_adj}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
int {step_adj_hold}(const casadi_real** arg, casadi_real** res, casadi_int* iw, casadi_real* w, int mem);
"""


Derivatives = tuple[ca.Function, ca.Function]  # (forward, reverse) in the signatures of step.forward(1), step.reverse(1)


def _for_library(step: ca.Function, d: ca.Function, ref: ca.Function, name: str) -> ca.Function:
    """A given derivative ``d`` renamed ``name`` for the library, checked to have the signature of ``ref`` (the
    step's own derivative of that kind) and not to read the nominal outputs but the stored next state."""
    if d.n_in() != ref.n_in() or d.n_out() != ref.n_out() or any(
            d.sparsity_in(i).shape != ref.sparsity_in(i).shape for i in range(d.n_in())):
        raise ValueError(f"{name}: the given derivative does not have the signature of the step's")
    return _reads_no_nominal(step, _renamed(d, name, cse=True), next_state=True)


def _checked(step: ca.Function, derivatives: Derivatives) -> tuple[ca.Function, ca.Function]:
    """Given derivative functions renamed for the library, checked to match ``step``'s derivative signatures."""
    fwd, adj = derivatives
    return _for_library(step, fwd, step.forward(1), STEP_FWD), _for_library(step, adj, step.reverse(1), STEP_ADJ)


def _hold_reverse(step: ca.Function, hold: HoldAdjoint) -> ca.Function:
    """``hold``'s reverse renamed for the library, checked to have the signature of the step's reverse."""
    return _for_library(step, hold.reverse, step.reverse(1), STEP_ADJ_HOLD)


def step_source(step: ca.Function, derivatives: Derivatives | None = None,
                hold: HoldAdjoint | None = None) -> tuple[str, ...]:
    """C of the step library: the generated step and its exact forward and reverse derivatives,
    one translation unit each (compiled in parallel, faster than one file).

    ``derivatives`` (forward, reverse) replace the exact ones: a loop whose derivatives are not those of
    its step (workbench/simulation/linearised.py: the exact step, differentiated as the smoothed loop).
    ``hold``: the hold-step adjoint (workbench/simulation/hold.py), a fourth function."""
    step = _renamed(step, STEP)
    sources = []
    derivs = _derivatives(step) if derivatives is None else _checked(step, derivatives)
    for f in (step, *derivs, *(() if hold is None else (_hold_reverse(step, hold),))):
        cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
        cg.add(f)
        sources.append(cg.dump())
    return tuple(sources)


def step_key_source(step: ca.Function, derivatives: Derivatives | None = None,
                    hold: HoldAdjoint | None = None) -> str:
    """What the step library's key hashes: the generated C of ``step`` (its derivatives are a
    deterministic function of it and of the CasADi version, part of every key), of the given
    ``derivatives`` if any, of the hold-step adjoint and its rows if any (a few ms: it is any function of the
    step's signature, not one of ``step`` alone), and DRIVER_VERSION."""
    cg = ca.CodeGenerator("wb_key.c", {"with_header": False})
    cg.add(_renamed(step, STEP))
    for d, name in zip(derivatives or (), (STEP_FWD, STEP_ADJ)):
        cg.add(_renamed(d, name))
    if hold is not None:
        cg.add(_renamed(hold.reverse, STEP_ADJ_HOLD))
    rows = "" if hold is None else f"/* hold rows {list(hold.rows)} */"
    return cg.dump() + rows + DRIVER_VERSION


def driver_source(step: ca.Function, n_steps: int, work: dict[str, int], hold_rows: Sequence[int] | None = None) -> str:
    """C of the driver library for ``n_steps`` steps; ``work``: the step functions' largest work sizes.
    A step with a fifth input ``v`` (per-step inputs) gives a loop with a fifth input ``V``; ``hold_rows``
    (with a hold-step adjoint in the step library): the rows of ``Y`` it ignores."""
    names = {"step": STEP, "step_fwd": STEP_FWD, "step_adj": STEP_ADJ, "step_adj_hold": STEP_ADJ_HOLD}
    nv = step.nnz_in(4) if step.n_in() == 5 else 0
    if hold_rows is not None and not nv:
        raise ValueError("a hold-step adjoint needs the per-step input v (its clock)")
    rows = [] if hold_rows is None else list(hold_rows)
    return (_PRELUDE.format(**names)
            + _DRIVER.format(version=DRIVER_VERSION, n=n_steps, nx=step.nnz_out(0), ny=step.nnz_out(1),
                             np=step.nnz_in(2), nw=step.nnz_in(3), nv=nv, nin=step.n_in(),
                             hold=int(hold_rows is not None), nhold=len(rows), hold_rows="".join(f"{i}, " for i in rows),
                             **names, **work)
            + _signatures(nv))


def _work(path: Path, hold: bool = False) -> dict[str, int]:
    """Largest work sizes of the step library's functions, read from the library itself."""
    fs = [ca.external(n, str(path)) for n in (STEP, STEP_FWD, STEP_ADJ, *((STEP_ADJ_HOLD,) if hold else ()))]
    return {"sz_arg": max(int(f.sz_arg()) for f in fs), "sz_res": max(int(f.sz_res()) for f in fs),
            "sz_iw": max(int(f.sz_iw()) for f in fs), "sz_w": max(int(f.sz_w()) for f in fs)}


def horizon_kernel(step: ca.Function, n_steps: int, config: JitConfig,
                   derivatives: Derivatives | None = None, hold: HoldAdjoint | None = None) -> ca.Function | None:
    """The native loop, or None when compilation is disabled (``WORKBENCH_JIT=0``), there is
    no compiler (one warning line) or it fails (one warning line): then the caller uses the VM.
    ``hold``: the adjoint sweep calls it on hold steps (workbench/simulation/hold.py)."""
    if not config.enabled:
        EVENTS.append(CompileEvent("sim", "vm", 0.0))
        return None
    if config.compiler is None:
        warn("no C compiler found (cc/gcc, or WORKBENCH_CC); using the CasADi VM (slower)")
        EVENTS.append(CompileEvent("sim", "fallback", 0.0))
        return None
    return native_horizon(step, n_steps, config, derivatives, hold)


def native_horizon(step: ca.Function, n_steps: int, config: JitConfig,
                   derivatives: Derivatives | None = None, hold: HoldAdjoint | None = None) -> ca.Function | None:
    """``sim(x0, T[1 x (N+1)], p, w) -> (X[nx x (N+1)], Y[ny x (N+1)])`` from the cache or compiled now;
    None (after one warning line) when it cannot be built: the caller falls back to the VM.

    Two libraries: the step library (the generated code, seconds of gcc) keyed by the model only,
    and the driver (a fraction of a second) keyed by the step library and the horizon, linked to
    it by file name (``$ORIGIN``: the cache directory can move).  A new horizon compiles the driver
    only.  Outcome recorded: ``compiled`` (step library built), ``linked`` (driver only), ``cached``."""
    t0 = time.perf_counter()
    name = "sim"
    try:
        step_key = cache_key(step_key_source(step, derivatives, hold), config)
        step_path = config.cache_dir / f"step-{step_key}.so"
        outcome = "cached"
        if not step_path.exists():
            build_library(step_source(step, derivatives, hold), step_path, config, ("-Wl,-soname," + step_path.name,))
            outcome = "compiled"
        shape = f"/* step {step_key} N={n_steps} */"
        path = config.cache_dir / f"horizon-{cache_key(shape + _PRELUDE + _DRIVER + _META, config)}.so"
        if not path.exists():
            link = (f"-L{config.cache_dir}", f"-l:{step_path.name}", "-Wl,-rpath,$ORIGIN")
            work = _work(step_path, hold is not None)
            build_library(driver_source(step, n_steps, work, None if hold is None else hold.rows), path, config, link)
            outcome = "linked" if outcome == "cached" else outcome
        f = ca.external(name, str(path))
    except Exception as exc:  # noqa: BLE001 -- any failure: the VM still gives the same results
        warn(f"compiling the horizon loop failed ({exc}); using the CasADi VM (slower)")
        EVENTS.append(CompileEvent(name, "fallback", time.perf_counter() - t0))
        return None
    EVENTS.append(CompileEvent(name, outcome, time.perf_counter() - t0, path, int(step.n_instructions())))
    return f
