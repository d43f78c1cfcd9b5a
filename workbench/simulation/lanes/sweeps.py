"""The adjoint and the tangent over K lanes: K reverse-mode (adjoint) or forward-mode (tangent)
sweeps of the horizon per call, the scalar kernel's ``adj1_sim`` and ``fwd1_sim`` on lanes."""

from __future__ import annotations

import ctypes
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.simulation.compile import JitConfig, brief, load_cached, warn
from workbench.simulation.lanes.codegen import PER_STEP, STATE, TIME, UnsupportedStep, lane_prelude, lane_step_source
from workbench.simulation.lanes.config import LANES_VERSION, LaneConfig, lane_key
from workbench.simulation.lanes.kernel import Selection, load_lanes, runs_here

# ---------------------------------------------------------------------------
# The adjoint over K lanes: reverse sweeps of K runs at once
# ---------------------------------------------------------------------------

_ADJOINT = r"""
/* ---- workbench lane adjoint (version {version}): K discrete adjoints per call ----
   arg: x0 (K, nx), T (N+1), p (K, np), w (K, nw), adj_X (K, N+1, nx) or NULL, adj_Y (K, N+1, ny) or NULL
   [, V (K, N+1, nv): the per-step inputs of a step that has them];
   res: adj_x0 (K, nx), adj_p (K, np), adj_w (K, nw) [, adj_V (K, N+1, nv) or NULL].  Forward over the
   horizon storing the states (heap, (N+1) nx K doubles), then backwards: the scalar kernel's adj1_sim
   on K lanes. */
#include <stdlib.h>
#define WB_N {n}
#define CASADI_SYMBOL_EXPORT __attribute__ ((visibility ("default")))
typedef long long int casadi_int;

CASADI_SYMBOL_EXPORT int lanes_adj(const double** arg, double** res, casadi_int* iw, double* w, int mem) {{
  double (*X)[WB_NX][WB_K] = malloc(sizeof(double[WB_N + 1][WB_NX][WB_K]));
  double y[WB_NY][WB_K], tk[1][WB_K], p[WB_NP + 1][WB_K], wv[WB_NW + 1][WB_K];
  double lam[WB_NX][WB_K], seed_x[WB_NX][WB_K], seed_y[WB_NY][WB_K], zx[WB_NX][WB_K], zy[WB_NY][WB_K];
  double gt[1][WB_K], gp[WB_NP + 1][WB_K], gw[WB_NW + 1][WB_K], sp[WB_NP + 1][WB_K], sw[WB_NW + 1][WB_K];
{v_decls}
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
{v_pack}
    wb_lane_step((const double (*)[WB_K])X[k], (const double (*)[WB_K])tk, (const double (*)[WB_K])p,
                 (const double (*)[WB_K])wv, {v_arg}X[k + 1], y);
  }}
  for (k = WB_N; k >= 0; --k) {{
    for (l = 0; l < WB_K; ++l) {{
      tk[0][l] = arg[1][k];
      for (i = 0; i < WB_NX; ++i)
        seed_x[i][l] = lam[i][l] + (adjX && k < WB_N ? adjX[((casadi_int)l * (WB_N + 1) + k + 1) * WB_NX + i] : 0);
      for (i = 0; i < WB_NY; ++i) seed_y[i][l] = adjY ? adjY[((casadi_int)l * (WB_N + 1) + k) * WB_NY + i] : 0;
    }}
{v_pack}
    wb_lane_adj((const double (*)[WB_K])X[k], (const double (*)[WB_K])tk, (const double (*)[WB_K])p,
                (const double (*)[WB_K])wv, {v_arg}(const double (*)[WB_K])zx, (const double (*)[WB_K])zy,
                (const double (*)[WB_K])seed_x, (const double (*)[WB_K])seed_y, lam, gt, gp, gw{v_out});
    for (l = 0; l < WB_K; ++l) {{
      for (i = 0; i < WB_NP; ++i) sp[i][l] += gp[i][l];
      for (i = 0; i < WB_NW; ++i) sw[i][l] += gw[i][l];
    }}
{v_store}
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
# The per-step input v of a step that has one: column k of each run's V, packed at every step of both
# sweeps, and its adjoint (one value per step) stored when the caller asks for it.
_V_DECLS = "  double vk[WB_NV][WB_K], gv[WB_NV][WB_K];\n  const double* V = arg[6];"
_V_PACK = "    for (l = 0; l < WB_K; ++l) for (i = 0; i < WB_NV; ++i) vk[i][l] = V[((casadi_int)l * (WB_N + 1) + k) * WB_NV + i];"
_V_STORE = (
    "    if (res[3]) for (l = 0; l < WB_K; ++l) for (i = 0; i < WB_NV; ++i) "
    "res[3][((casadi_int)l * (WB_N + 1) + k) * WB_NV + i] = gv[i][l];"
)


def adjoint_source(step: ca.Function, n_steps: int, config: LaneConfig) -> str:
    """C of the lane adjoint of ``step`` (inputs x, t, p, w[, v]) over ``n_steps`` steps on the lanes of ``config``.

    >>> import casadi as ca
    >>> from workbench.simulation.lanes.config import ISAS
    >>> x, t, p, w = ca.SX.sym("x"), ca.SX.sym("t"), ca.SX.sym("p"), ca.SX.sym("w")
    >>> f = ca.Function("s", [x, t, p, w], [x + p * t * w, x], ["x", "t", "p", "w"], ["x_next", "y"])
    >>> "lanes_adj" in adjoint_source(f, 3, LaneConfig(4, "scalar", ISAS["avx2"]))
    True
    """
    names = step.name_in()
    if names not in ([STATE, TIME, "p", "w"], [STATE, TIME, "p", "w", PER_STEP]):
        raise UnsupportedStep(f"step inputs {names}: the lane adjoint takes (x, t, p, w[, v])")
    per_step = len(names) == 5
    adj = step.reverse(1)
    sizes = [
        f"#define WB_NX {step.nnz_out(0)}",
        f"#define WB_NY {step.nnz_out(1)}",
        f"#define WB_NP {step.nnz_in(2)}",
        f"#define WB_NW {step.nnz_in(3)}",
    ]
    if per_step:
        sizes.append(f"#define WB_NV {max(step.nnz_in(4), 1)}")
    parts = {
        "v_decls": _V_DECLS if per_step else "",
        "v_pack": _V_PACK if per_step else "",
        "v_arg": "(const double (*)[WB_K])vk, " if per_step else "",
        "v_out": ", gv" if per_step else "",
        "v_store": _V_STORE if per_step else "",
    }
    return (
        lane_prelude(config)
        + "\n".join(sizes)
        + "\n"
        + lane_step_source(step)
        + lane_step_source(adj, "wb_lane_adj")
        + _ADJOINT.format(version=LANES_VERSION, n=n_steps, **parts)
    )


@dataclass(frozen=True)
class LaneAdjoint:
    """K discrete adjoints per call: the scalar kernel's ``adj1_sim`` (reverse mode over the whole
    horizon) on K lanes, for robust gradients over draws.  ``chunk`` through ctypes, like
    :class:`LaneKernel`."""

    path: Path
    lanes: int
    library: ctypes.CDLL = field(repr=False, compare=False)
    per_step: bool = False  # the step takes a per-step input v (column k of each run's V)

    def chunk(
        self,
        x0: np.ndarray,
        T: np.ndarray,
        P: np.ndarray,
        W: np.ndarray,
        adj_X: np.ndarray | None,
        adj_Y: np.ndarray | None,
        V: np.ndarray | None = None,
        adj_V: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Seeds ``adj_X`` (K, N+1, nx) and ``adj_Y`` (K, N+1, ny) (None: zero); inputs lane-major
        (K, n); ``V`` (K, N+1, nv): the per-step inputs of a step that has them (required then).
        Returns the adjoints of x0, p and w, each (K, n); ``adj_V`` (K, N+1, nv), if given, receives
        the adjoint of every step's v."""
        if self.per_step and V is None:
            raise ValueError("the step has per-step inputs: pass V (K, N+1, nv)")
        ins = [np.ascontiguousarray(a, dtype=float) for a in (x0, T, P, W)]
        seeds = [None if s is None else np.ascontiguousarray(s, dtype=float) for s in (adj_X, adj_Y)]
        steps = np.ascontiguousarray(V, dtype=float) if self.per_step else None
        outs = [np.empty((self.lanes, a.shape[1])) for a in (ins[0], ins[2], ins[3])]
        if adj_V is not None and not (adj_V.flags.c_contiguous and adj_V.dtype == np.float64):
            raise ValueError("adj_V must be a C-contiguous float64 array")
        arg = (ctypes.c_void_p * 7)(
            *[a.ctypes.data for a in ins],
            *[None if s is None else s.ctypes.data for s in seeds],
            None if steps is None else steps.ctypes.data,
        )
        res = (ctypes.c_void_p * 4)(*[o.ctypes.data for o in outs], None if adj_V is None else adj_V.ctypes.data)
        if self.library.lanes_adj(arg, res, None, None, 0) != 0:
            raise RuntimeError("the lane adjoint failed (out of memory?)")
        return outs[0], outs[1], outs[2]


def lane_adjoint(step: ca.Function, n_steps: int, config: JitConfig | None = None, lanes: LaneConfig | None = None) -> LaneAdjoint | None:
    """The lane adjoint of ``step`` from the cache or compiled now; None as for :func:`lane_kernel`."""
    config = JitConfig.from_env() if config is None else config
    lanes = LaneConfig.from_env() if lanes is None else lanes
    loaded = _load_sweep(lambda: adjoint_source(step, n_steps, lanes), "adj", config, lanes)
    if loaded is None:
        return None
    path, library = loaded
    return LaneAdjoint(path, lanes.lanes, library, per_step=step.n_in() == 5)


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


def tangent_source(step: ca.Function, n_steps: int, rows: Selection, config: LaneConfig) -> str:
    """C of the lane tangent of ``step`` (inputs x, t, p, w): the selected rows' directional derivatives.

    >>> import casadi as ca
    >>> from workbench.simulation.lanes.config import ISAS
    >>> x, t, p, w = ca.SX.sym("x"), ca.SX.sym("t"), ca.SX.sym("p"), ca.SX.sym("w")
    >>> f = ca.Function("s", [x, t, p, w], [x + p * t * w, x], ["x", "t", "p", "w"], ["x_next", "y"])
    >>> "lanes_fwd" in tangent_source(f, 3, Selection((("x", 0),)), LaneConfig(4, "scalar", ISAS["avx2"]))
    True
    """
    if step.name_in() != [STATE, TIME, "p", "w"]:
        raise UnsupportedStep(f"step inputs {step.name_in()}: the lane tangent takes (x, t, p, w)")
    sizes = [
        f"#define WB_NX {step.nnz_out(0)}",
        f"#define WB_NY {step.nnz_out(1)}",
        f"#define WB_NP {step.nnz_in(2)}",
        f"#define WB_NW {step.nnz_in(3)}",
    ]
    sel_src = [0 if kind == "x" else 1 for kind, _ in rows.rows] + [0]
    sel_idx = [i for _, i in rows.rows] + [0]
    return (
        lane_prelude(config)
        + "\n".join(sizes)
        + "\n"
        + lane_step_source(step)
        + lane_step_source(step.forward(1), "wb_lane_fwd")
        + _TANGENT.format(
            version=LANES_VERSION,
            n=n_steps,
            nsel=len(rows.rows),
            sel_src=", ".join(map(str, sel_src)),
            sel_idx=", ".join(map(str, sel_idx)),
        )
    )


@dataclass(frozen=True)
class LaneTangent:
    """K tangent (forward-mode) sweeps per call: the scalar kernel's ``fwd1_sim`` on K lanes,
    returning the selected rows' tangents.  ``chunk`` through ctypes, like :class:`LaneKernel`."""

    path: Path
    lanes: int
    selection: Selection
    library: ctypes.CDLL = field(repr=False, compare=False)

    def chunk(self, x0: np.ndarray, T: np.ndarray, P: np.ndarray, W: np.ndarray, seeds: tuple[np.ndarray | None, ...]) -> np.ndarray:
        """Lane-major inputs (K, n) and seeds (d x0, d p, d w), each (K, n) or None (zero):
        the tangents of the selected rows, (K, rows, N+1)."""
        ins = [np.ascontiguousarray(a, dtype=float) for a in (x0, T, P, W)]
        sd = [None if s is None else np.ascontiguousarray(s, dtype=float) for s in seeds]
        out = np.empty((self.lanes, len(self.selection.rows), ins[1].size))
        arg = (ctypes.c_void_p * 7)(*[a.ctypes.data for a in ins], *[None if s is None else s.ctypes.data for s in sd])
        res = (ctypes.c_void_p * 1)(out.ctypes.data)
        if self.library.lanes_fwd(arg, res, None, None, 0) != 0:
            raise RuntimeError("the lane tangent failed")
        return out


def lane_tangent(
    step: ca.Function, n_steps: int, rows: Selection, config: JitConfig | None = None, lanes: LaneConfig | None = None
) -> LaneTangent | None:
    """The lane tangent of ``step`` from the cache or compiled now; None as for :func:`lane_kernel`."""
    config = JitConfig.from_env() if config is None else config
    lanes = LaneConfig.from_env() if lanes is None else lanes
    loaded = _load_sweep(lambda: tangent_source(step, n_steps, rows, lanes), "fwd", config, lanes)
    if loaded is None:
        return None
    path, library = loaded
    return LaneTangent(path, lanes.lanes, rows, library)


# What each sweep is called in warnings (the scalar sweep is its fallback)
_SWEEP_NAMES = {"adj": "adjoint", "fwd": "tangent"}


def _load_sweep(source: Callable[[], str], kind: str, config: JitConfig, lanes: LaneConfig) -> tuple[Path, ctypes.CDLL] | None:
    """The sweep library ``lanes_<kind>`` of the C ``source()`` from the cache or compiled now, its entry
    point set up for ctypes; None when compilation is off or fails (one warning line: the caller uses
    the scalar sweep, which gives the same results)."""
    if not config.enabled or config.compiler is None or lanes.lanes < 2 or not runs_here(lanes):
        return None
    name = _SWEEP_NAMES[kind]
    try:
        text = source()
        path = config.cache_dir / f"lanes-{kind}-{lane_key(text, config, lanes)}.so"
        build = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
        library, _ = load_cached(path, lambda: text, build, lambda p: load_lanes(p, lanes), lanes.link)
    except Exception as exc:  # noqa: BLE001 -- any failure: the scalar sweep gives the same results
        warn(f"compiling the lane {name} failed ({brief(exc)}); using the scalar {name}")
        return None
    entry = getattr(library, f"lanes_{kind}")
    entry.restype = ctypes.c_int
    entry.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    return path, library
