"""The horizon driver over K lanes (its C and the compiled kernel) and batches of runs on it:
threads x lanes, chunk by chunk, with the lane batches already made kept per process."""

from __future__ import annotations

import ctypes
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from workbench.simulation.compile import EVENTS, CompileEvent, JitConfig, brief, load_cached, warn
from workbench.simulation.lanes.codegen import PER_STEP, STATE, TIME, UnsupportedStep, lane_prelude, lane_step_source, recorded_isa
from workbench.simulation.lanes.config import LANES_VERSION, LaneConfig, cpu_model, host_isas, lane_key
from workbench.simulation.rk4 import Simulation, step_function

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


@dataclass(frozen=True)
class Selection:
    """Rows of the lane kernel's output: ("x", i) a state row of X, ("y", i) a signal row of Y."""

    rows: tuple[tuple[str, int], ...]


def driver_source(step: ca.Function, n_steps: int, rows: Selection, config: LaneConfig) -> str:
    """C of the lane library for ``step`` over ``n_steps`` steps on the lanes of ``config``.

    >>> import casadi as ca
    >>> from workbench.simulation.lanes.config import ISAS
    >>> x, t, p = ca.SX.sym("x"), ca.SX.sym("t"), ca.SX.sym("p")
    >>> f = ca.Function("s", [x, t, p], [x + p * t, x], ["x", "t", "p"], ["x_next", "y"])
    >>> "wb_lane_step" in driver_source(f, 3, Selection((("x", 0),)), LaneConfig(4, "scalar", ISAS["avx2"]))
    True
    """
    names = step.name_in()
    if names[0] != STATE or names[1] != TIME:
        raise UnsupportedStep(f"step inputs {names}: expected (x, t, ...)")
    nx, ny = step.nnz_out(0), step.nnz_out(1)
    sizes = [f"#define WB_NX {nx}", f"#define WB_NY {ny}"]
    run_decls, run_packs, step_packs, run_sp, sp_in, nm_in = [], [], [], [], ["wb_sp_x0", "wb_sp_T"], ['"x0"', '"T"']
    step_args = ["(const double (*)[WB_K])x[cur]", "(const double (*)[WB_K])tk"]
    for i in range(2, step.n_in()):
        nm, nz = names[i], step.nnz_in(i)
        sz = max(nz, 1)
        run_decls.append(f"  double in{i}[{sz}][WB_K];")
        step_args.append(f"(const double (*)[WB_K])in{i}")
        if nm == PER_STEP:  # V: nv x K(N+1), run l's column k at (l (N+1) + k) nv
            run_sp.append(f"static const casadi_int wb_sp_{nm}[3] = {{{nz}, WB_K * (WB_N + 1), 1}};")
            step_packs.append(
                f"    for (l = 0; l < WB_K; ++l) for (i = 0; i < {nz}; ++i) "
                f"in{i}[i][l] = arg[{i}] ? arg[{i}][((casadi_int)l * (WB_N + 1) + k) * {nz} + i] : 0;"
            )
            sp_in.append(f"wb_sp_{nm}")
        else:
            run_sp.append(f"static const casadi_int wb_sp_{nm}[3] = {{{nz}, WB_K, 1}};")
            run_packs.append(
                f"  for (l = 0; l < WB_K; ++l) for (i = 0; i < {nz}; ++i) in{i}[i][l] = arg[{i}] ? arg[{i}][l * {nz} + i] : 0;"
            )
            sp_in.append(f"wb_sp_{nm}")
        nm_in.append(f'"{nm}"')
    sel_src = [0 if kind == "x" else 1 for kind, _ in rows.rows] + [0]
    sel_idx = [i for _, i in rows.rows] + [0]
    return (
        lane_prelude(config)
        + "\n".join(sizes)
        + "\n"
        + lane_step_source(step)
        + _DRIVER.format(
            version=LANES_VERSION,
            n=n_steps,
            nsel=len(rows.rows),
            sel_src=", ".join(map(str, sel_src)),
            sel_idx=", ".join(map(str, sel_idx)),
            run_decls="\n".join(run_decls),
            run_packs="\n".join(run_packs),
            step_packs="\n".join(step_packs),
            step_args=", ".join(step_args),
        )
        + _META.format(run_sp="\n".join(run_sp), n_in=len(sp_in), sp_in=", ".join(sp_in), nm_in=", ".join(nm_in))
    )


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


def lane_kernel(
    step: ca.Function, n_steps: int, rows: Selection, config: JitConfig | None = None, lanes: LaneConfig | None = None
) -> LaneKernel | None:
    """The lane kernel from the cache or compiled now; None when compilation is off, the lane
    count is below 2, the step has an operation without a lane form, or the build fails (one
    warning line): the caller then uses the scalar kernel."""
    config = JitConfig.from_env() if config is None else config
    lanes = LaneConfig.from_env() if lanes is None else lanes
    if not config.enabled or config.compiler is None or lanes.lanes < 2 or not runs_here(lanes):
        return None
    t0 = time.perf_counter()
    try:
        source = driver_source(step, n_steps, rows, lanes)
        path = config.cache_dir / f"lanes-{lane_key(source, config, lanes)}.so"
        build = JitConfig(config.enabled, config.cache_dir, config.compiler, lanes.flags)
        library, outcome = load_cached(path, lambda: source, build, lambda p: load_lanes(p, lanes), lanes.link)
        library.lanes.restype = ctypes.c_int
        library.lanes.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
    except UnsupportedStep as exc:
        warn(f"no lane kernel ({exc}); batches use the scalar kernel")
        return None
    except Exception as exc:  # noqa: BLE001 -- any failure: the scalar kernel gives the same results
        warn(f"compiling the lane kernel failed ({brief(exc)}); batches use the scalar kernel")
        EVENTS.append(CompileEvent("lanes", "fallback", time.perf_counter() - t0))
        return None
    EVENTS.append(CompileEvent("lanes", outcome, time.perf_counter() - t0, path, int(step.n_instructions())))
    return LaneKernel(path, lanes.lanes, rows, lanes, int(step.n_in()), library)


def runs_here(config: LaneConfig) -> bool:
    """Whether this CPU runs ``config``'s ISA (else one warning line: the caller uses the scalar kernel)."""
    if config.isa.name in host_isas():
        return True
    warn(f"this CPU ({cpu_model()}) cannot run lanes built for {config.isa.name}; batches use the scalar kernel")
    return False


class IsaMismatch(RuntimeError):
    """A lane library built for another ISA than the one this process runs (it is not loaded)."""


def load_lanes(path: Path, config: LaneConfig) -> ctypes.CDLL:
    """The lane library ``path``, loaded only when the ISA recorded in it is ``config``'s and this CPU
    runs it: a library built for one ISA is never loaded on another (:class:`IsaMismatch` instead,
    which makes the cache rebuild the entry)."""
    isa = recorded_isa(path.read_bytes())
    if isa != config.isa.name or isa not in host_isas():
        raise IsaMismatch(f"built for ISA {isa or 'unrecorded'}, this process runs {config.isa.name} on {'/'.join(host_isas())}")
    return ctypes.CDLL(str(path))


@dataclass(frozen=True)
class LaneBatch:
    """Threads x lanes: runs in chunks of K lanes, a pool of ``threads`` threads taking chunks
    in turn (ctypes releases the GIL), results as ``(runs, rows, N+1)``.

    The last chunk, short of K runs, is padded with copies of its last run (computed, then
    dropped), so any number of runs works."""

    kernel: LaneKernel
    grid: np.ndarray

    def __call__(
        self,
        x0: np.ndarray,
        P: np.ndarray,
        W: np.ndarray,
        threads: int = 1,
        progress: Callable[[int, int], None] | None = None,
        after: Callable[[slice, np.ndarray, list[np.ndarray]], None] | None = None,
        V: np.ndarray | None = None,
    ) -> np.ndarray:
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
    """Whether ``runs`` on ``threads`` are faster in lanes: a chunk of K lanes takes little more than
    one scalar run, so while every run can have a core of its own the scalar kernel is as fast.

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
    caller then uses the scalar kernel's threaded map."""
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
