"""The whole horizon as one native loop: ``sim(x0, T, p, w[, V]) -> (X, Y)`` and its exact derivatives.

CasADi generates C for one step ``step(x, t, p, w[, v]) -> (x_next, y)`` and for its forward and
reverse derivatives; a small C driver (native_driver.py) loops them over the grid: ``sim``, the tangent
``fwd1_sim`` and the discrete adjoint ``adj1_sim`` (with the hold-step adjoint of hold.py on a sampled
loop's hold steps).  ``V`` (flight conditions) is indexed like ``T``.  The library loads as a
``casadi.external``, a Function like any other; the step code and the driver (horizon length compiled
in) are two cached libraries, so a new horizon recompiles only the small driver.
"""

from __future__ import annotations

import time
from pathlib import Path

import casadi as ca

from workbench.simulation.compile import EVENTS, CompileEvent, JitConfig, brief, cache_key, cached_library, load_cached, warn
from workbench.simulation.hold import HoldAdjoint
from workbench.simulation.native_driver import (
    DRIVER_TEMPLATES,
    DRIVER_VERSION,
    STEP,
    STEP_ADJ,
    STEP_ADJ_HOLD,
    STEP_FWD,
    driver_source,
)


def _renamed(f: ca.Function, name: str, cse: bool = False) -> ca.Function:
    """``f`` under another name, with dense inputs (but those it does not read at all) and dense outputs: the
    driver passes and reads whole columns, and generated code stores only structural nonzeros, so a sparse
    seed or result (the hold-step adjoint's seed of ``y``, its result in ``p``) would be misread.  With ``cse``
    its common subexpressions merged (the adjoint: fewer instructions)."""
    sx_in = [s if f.sparsity_in(i).nnz() == 0 else ca.SX.sym(f.name_in(i), *f.size_in(i)) for i, s in enumerate(f.sx_in())]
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


Derivatives = tuple[ca.Function, ca.Function]  # (forward, reverse) in the signatures of step.forward(1), step.reverse(1)


def _for_library(step: ca.Function, d: ca.Function, ref: ca.Function, name: str) -> ca.Function:
    """A given derivative ``d`` renamed ``name`` for the library, checked to have the signature of ``ref`` (the
    step's own derivative of that kind) and not to read the nominal outputs but the stored next state."""
    if (
        d.n_in() != ref.n_in()
        or d.n_out() != ref.n_out()
        or any(d.sparsity_in(i).shape != ref.sparsity_in(i).shape for i in range(d.n_in()))
    ):
        raise ValueError(f"{name}: the given derivative does not have the signature of the step's")
    return _reads_no_nominal(step, _renamed(d, name, cse=True), next_state=True)


def _checked(step: ca.Function, derivatives: Derivatives) -> tuple[ca.Function, ca.Function]:
    """Given derivative functions renamed for the library, checked to match ``step``'s derivative signatures."""
    fwd, adj = derivatives
    return _for_library(step, fwd, step.forward(1), STEP_FWD), _for_library(step, adj, step.reverse(1), STEP_ADJ)


def _hold_reverse(step: ca.Function, hold: HoldAdjoint) -> ca.Function:
    """``hold``'s reverse renamed for the library, checked to have the signature of the step's reverse."""
    return _for_library(step, hold.reverse, step.reverse(1), STEP_ADJ_HOLD)


def step_source(step: ca.Function, derivatives: Derivatives | None = None, hold: HoldAdjoint | None = None) -> tuple[str, ...]:
    """C of the step library: the generated step and its exact forward and reverse derivatives,
    one translation unit each (compiled in parallel, faster than one file).

    ``derivatives`` (forward, reverse) replace the exact ones: a loop whose derivatives are not those of
    its step (workbench/sensitivity/linearised.py: the exact step, differentiated as the smoothed loop).
    ``hold``: the hold-step adjoint (workbench/simulation/hold.py), a fourth function."""
    step = _renamed(step, STEP)
    sources = []
    derivs = _derivatives(step) if derivatives is None else _checked(step, derivatives)
    for f in (step, *derivs, *(() if hold is None else (_hold_reverse(step, hold),))):
        cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
        cg.add(f)
        sources.append(cg.dump())
    return tuple(sources)


def step_key_source(step: ca.Function, derivatives: Derivatives | None = None, hold: HoldAdjoint | None = None) -> str:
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


def _work(path: Path, hold: bool = False) -> dict[str, int]:
    """Largest work sizes of the step library's functions, read from the library itself."""
    fs = [ca.external(n, str(path)) for n in (STEP, STEP_FWD, STEP_ADJ, *((STEP_ADJ_HOLD,) if hold else ()))]
    return {
        "sz_arg": max(int(f.sz_arg()) for f in fs),
        "sz_res": max(int(f.sz_res()) for f in fs),
        "sz_iw": max(int(f.sz_iw()) for f in fs),
        "sz_w": max(int(f.sz_w()) for f in fs),
    }


def horizon_kernel(
    step: ca.Function, n_steps: int, config: JitConfig, derivatives: Derivatives | None = None, hold: HoldAdjoint | None = None
) -> ca.Function | None:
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


def native_horizon(
    step: ca.Function, n_steps: int, config: JitConfig, derivatives: Derivatives | None = None, hold: HoldAdjoint | None = None
) -> ca.Function | None:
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
        soname = ("-Wl,-soname," + step_path.name,)
        step_outcome = cached_library(step_path, lambda: step_source(step, derivatives, hold), config, soname)
        shape = f"/* step {step_key} N={n_steps} */"
        path = config.cache_dir / f"horizon-{cache_key(shape + DRIVER_TEMPLATES, config)}.so"
        link = (f"-L{config.cache_dir}", f"-l:{step_path.name}", "-Wl,-rpath,$ORIGIN")

        def driver() -> str:
            return driver_source(step, n_steps, _work(step_path, hold is not None), None if hold is None else hold.rows)

        f, driver_outcome = load_cached(path, driver, config, lambda p: ca.external(name, str(p)), link)
    except Exception as exc:  # noqa: BLE001 -- any failure: the VM still gives the same results
        warn(f"compiling the horizon loop failed ({brief(exc)}); using the CasADi VM (slower)")
        EVENTS.append(CompileEvent(name, "fallback", time.perf_counter() - t0))
        return None
    outcome = step_outcome if step_outcome == "compiled" else "linked" if driver_outcome == "compiled" else "cached"
    EVENTS.append(CompileEvent(name, outcome, time.perf_counter() - t0, path, int(step.n_instructions())))
    return f
