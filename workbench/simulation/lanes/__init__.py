"""Batches in SIMD lanes: K runs advanced together by one generated C step over K lanes.

``lanes(x0[nx x K], T[1 x (N+1)], p[np x K], w[nw x K][, V[nv x K(N+1)]]) -> S[(N+1) x K rows]``
returns the requested rows of ``X`` and ``Y``; a lane whose state turns non-finite reads NaN from
then on, the others are unaffected.  Modules: ``config`` (lane count, ISA, vector math, cache key),
``codegen`` (C of one step over K lanes), ``kernel`` (the horizon driver and batches of runs),
``graphs`` (graphs over a run on the kernel's rows), ``sweeps`` (adjoint and tangent sweeps).
Lanes agree with the scalar kernel to ``AGREEMENT_RTOL``, bit for bit with ``vector_math="scalar"``.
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
from workbench.simulation.lanes.kernel import (
    LaneBatch,
    LaneKernel,
    Selection,
    driver_source,
    lane_batch,
    lane_kernel,
    lane_major,
    selection,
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
    "AGREEMENT_RTOL",
    "DEFAULT_VECTOR_MATH",
    "ENV_LANES",
    "ENV_VECTOR_MATH",
    "GENERIC_LANES",
    "ISA_LEVELS",
    "LANES_VERSION",
    "LANE_FLAGS",
    "LIBM_BINARY",
    "LIBM_UNARY",
    "PER_STEP",
    "STATE",
    "TIME",
    "VECTOR_FUNCTIONS",
    "VECTOR_MATH",
    "CompiledGraph",
    "CutGraph",
    "LaneAdjoint",
    "LaneBatch",
    "LaneConfig",
    "LaneKernel",
    "LaneReduction",
    "LaneTangent",
    "Selection",
    "UnsupportedStep",
    "adjoint_source",
    "compile_graph",
    "cut_graph",
    "driver_source",
    "lane_adjoint",
    "lane_batch",
    "lane_kernel",
    "lane_key",
    "lane_major",
    "lane_reduction",
    "lane_step_source",
    "lane_tangent",
    "machine_lanes",
    "selection",
    "tangent_source",
    "worth_lanes",
]
