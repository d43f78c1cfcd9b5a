"""The C of the horizon driver (workbench/simulation/native.py): the loops ``sim``, ``fwd1_sim`` and ``adj1_sim``
over the generated step functions, and the metadata CasADi's external loader reads.  Text only: native.py
generates the step library, builds both libraries and loads them.

>>> "adj1_sim" in _DRIVER and STEP_ADJ in _PRELUDE.format(step=STEP, step_fwd=STEP_FWD, step_adj=STEP_ADJ,
...                                                      step_adj_hold=STEP_ADJ_HOLD)
True
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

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
_SPARSITY = {"x0": "wb_sp_x", "T": "wb_sp_T", "p": "wb_sp_p", "w": "wb_sp_w", "X": "wb_sp_X", "Y": "wb_sp_Y", "V": "wb_sp_V"}


def _meta(name: str, ins: list[tuple[str, str]], outs: list[tuple[str, str]], extra_w: str) -> str:
    """``ins``/``outs``: (name, nominal signal whose sparsity it has)."""

    def join(items: list[str]) -> str:
        return ", ".join(items)

    return _META.format(
        name=name,
        n_in=len(ins),
        n_out=len(outs),
        extra_w=extra_w,
        sp_in=join([_SPARSITY[s] for _, s in ins]),
        sp_out=join([_SPARSITY[s] for _, s in outs]),
        nm_in=join([f'"{n}"' for n, _ in ins]),
        nm_out=join([f'"{n}"' for n, _ in outs]),
    )


def _signatures(nv: int) -> str:
    ins = _NOMINAL_IN + (("V",) if nv else ())
    nominal_in = [(n, n) for n in ins]
    nominal_out = [(n, n) for n in _NOMINAL_OUT]
    outs_as_in = [(f"out_{n}", n) for n in _NOMINAL_OUT]
    fwd_in = nominal_in + outs_as_in + [(f"fwd_{n}", n) for n in ins]
    fwd_out = [(f"fwd_{n}", n) for n in _NOMINAL_OUT]
    adj_in = nominal_in + outs_as_in + [(f"adj_{n}", n) for n in _NOMINAL_OUT]
    adj_out = [(f"adj_{n}", n) for n in ins]
    return (
        _meta("sim", nominal_in, nominal_out, "3 * WB_NX")
        + _meta("fwd1_sim", fwd_in, fwd_out, "(2 * WB_N + 6) * WB_NX")
        + _meta("adj1_sim", adj_in, adj_out, "(WB_N + 6) * WB_NX + WB_NP + WB_NW")
    )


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


def driver_source(step: ca.Function, n_steps: int, work: dict[str, int], hold_rows: Sequence[int] | None = None) -> str:
    """C of the driver library for ``n_steps`` steps; ``work``: the step functions' largest work sizes.
    A step with a fifth input ``v`` (per-step inputs) gives a loop with a fifth input ``V``; ``hold_rows``
    (with a hold-step adjoint in the step library): the rows of ``Y`` it ignores."""
    names = {"step": STEP, "step_fwd": STEP_FWD, "step_adj": STEP_ADJ, "step_adj_hold": STEP_ADJ_HOLD}
    nv = step.nnz_in(4) if step.n_in() == 5 else 0
    if hold_rows is not None and not nv:
        raise ValueError("a hold-step adjoint needs the per-step input v (its clock)")
    rows = [] if hold_rows is None else list(hold_rows)
    return (
        _PRELUDE.format(**names)
        + _DRIVER.format(
            version=DRIVER_VERSION,
            n=n_steps,
            nx=step.nnz_out(0),
            ny=step.nnz_out(1),
            np=step.nnz_in(2),
            nw=step.nnz_in(3),
            nv=nv,
            nin=step.n_in(),
            hold=int(hold_rows is not None),
            nhold=len(rows),
            hold_rows="".join(f"{i}, " for i in rows),
            **names,
            **work,
        )
        + _signatures(nv)
    )


# what the driver library's key hashes besides the step library's key and the horizon: every template
DRIVER_TEMPLATES = _PRELUDE + _DRIVER + _META
