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

The package, a module per concern: :mod:`~workbench.simulation.lanes.config` (lane count, ISA,
vector-math library, flags, the cache key), :mod:`~workbench.simulation.lanes.codegen` (C of one step
over K lanes), :mod:`~workbench.simulation.lanes.kernel` (the horizon driver, the compiled kernel,
batches of runs), :mod:`~workbench.simulation.lanes.graphs` (graphs over a run's simulation on the
kernel's rows) and :mod:`~workbench.simulation.lanes.sweeps` (the adjoint and tangent sweeps).  Every
name is importable from here.
"""

from __future__ import annotations

from workbench.simulation.lanes.codegen import (
    LIBM_BINARY,
    LIBM_UNARY,
    PER_STEP,
    STATE,
    TIME,
    UnsupportedStep,
    lane_step_source,
)
from workbench.simulation.lanes.config import (
    AGREEMENT_RTOL,
    DEFAULT_VECTOR_MATH,
    ENV_LANES,
    ENV_VECTOR_MATH,
    GENERIC_LANES,
    ISA_LEVELS,
    LANE_FLAGS,
    LANES_VERSION,
    VECTOR_FUNCTIONS,
    VECTOR_MATH,
    LaneConfig,
    lane_key,
    machine_lanes,
)
from workbench.simulation.lanes.graphs import (
    CompiledGraph,
    CutGraph,
    LaneReduction,
    compile_graph,
    cut_graph,
    lane_reduction,
)
from workbench.simulation.lanes.graphs import _kernel_outputs as _kernel_outputs
from workbench.simulation.lanes.kernel import (
    LaneBatch,
    LaneKernel,
    Selection,
    driver_source,
    lane_batch,
    lane_kernel,
    lane_major,
    selection,
    step_function,
    worth_lanes,
)
from workbench.simulation.lanes.sweeps import (
    LaneAdjoint,
    LaneTangent,
    adjoint_source,
    lane_adjoint,
    lane_tangent,
    tangent_source,
)

__all__ = [
    "AGREEMENT_RTOL", "DEFAULT_VECTOR_MATH", "ENV_LANES", "ENV_VECTOR_MATH", "GENERIC_LANES", "ISA_LEVELS",
    "LANES_VERSION", "LANE_FLAGS", "LIBM_BINARY", "LIBM_UNARY", "PER_STEP", "STATE", "TIME", "VECTOR_FUNCTIONS",
    "VECTOR_MATH", "CompiledGraph", "CutGraph", "LaneAdjoint", "LaneBatch", "LaneConfig", "LaneKernel",
    "LaneReduction", "LaneTangent", "Selection", "UnsupportedStep", "adjoint_source", "compile_graph", "cut_graph",
    "driver_source", "lane_adjoint", "lane_batch", "lane_kernel", "lane_key", "lane_major", "lane_reduction",
    "lane_step_source", "lane_tangent", "machine_lanes", "selection", "step_function", "tangent_source", "worth_lanes",
]
