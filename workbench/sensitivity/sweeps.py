"""The adjoint sweeps of the linearised estimate: one sweep of a
:class:`~workbench.sensitivity.linearised.LinearisedSimulation` gives, block by block of ``P``, the exact
gradient and the linearised gradient at each width, of the cost or of any weighted sum of the metrics.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from workbench.analysis.metrics import METRICS, metric_expressions
from workbench.sensitivity.gradients import METRIC_KEYS
from workbench.sensitivity.linearised import LinearisedSimulation


def weighted_metrics(lin: LinearisedSimulation, x0: ca.MX, P: ca.MX, w: ca.MX, v: ca.MX | np.ndarray) -> tuple[ca.MX, ca.MX, ca.MX]:
    """``(sum over copies of v . metrics_i, v . metrics_0, rmse_0)``: the metrics of each copy at its block's ``p``
    (the gradient of the sum over ``P`` is, block by block, each copy's gradient)."""
    sim, n = lin.exact, lin.exact.model.layout.size
    total, first, rmse = ca.MX(0.0), ca.MX(0.0), ca.MX()
    for i, (X, Y) in enumerate(lin.symbolic(x0, P, w)):
        out = metric_expressions(sim.model, sim.horizon.duration, X, Y, P[i * lin.block : i * lin.block + n])
        flat = ca.vertcat(*(out[m] for m in METRICS))  # METRIC_KEYS order
        if isinstance(v, np.ndarray):
            terms = [float(v[j]) * flat[j] for j in range(len(METRIC_KEYS)) if v[j]]
            J = ca.sum1(ca.vertcat(*terms)) if terms else ca.MX(0.0)
        else:
            J = ca.dot(v, flat)
        total = total + J
        if i == 0:
            first, rmse = J, out["rmse"]
    return total, first, rmse


def linearised_cost_function(lin: LinearisedSimulation, v: np.ndarray) -> ca.Function:
    """``(x0, P, w) -> (G, rmse, J)``: ``G`` (block x copies) the cost's exact and linearised gradients over
    ``P``'s blocks, the RMSE per channel and the cost ``J = v . metrics`` of the unmodified loop."""
    x0, P, w = (
        ca.MX.sym("x0", lin.exact.model.nx),
        ca.MX.sym("P", lin.block * (lin.blocks)),
        ca.MX.sym("w", lin.exact.function.size_in("w")),
    )
    total, J, rmse = weighted_metrics(lin, x0, P, w, v)
    G = ca.reshape(ca.gradient(total, P), lin.block, lin.blocks)
    f = ca.Function("linearised_cost", [x0, P, w], [G, rmse, J], ["x0", "P", "w"], ["G", "rmse", "J"])
    assert not f.has_free()
    return f


def linearised_metric_function(lin: LinearisedSimulation) -> ca.Function:
    """``(x0, P, w, v) -> G``: as :func:`linearised_cost_function` for the weights ``v`` over METRIC_KEYS."""
    x0, P, w = (
        ca.MX.sym("x0", lin.exact.model.nx),
        ca.MX.sym("P", lin.block * (lin.blocks)),
        ca.MX.sym("w", lin.exact.function.size_in("w")),
    )
    v = ca.MX.sym("v", len(METRIC_KEYS))
    total, _, _ = weighted_metrics(lin, x0, P, w, v)
    f = ca.Function(
        "linearised_metrics", [x0, P, w, v], [ca.reshape(ca.gradient(total, P), lin.block, lin.blocks)], ["x0", "P", "w", "v"], ["G"]
    )
    assert not f.has_free()
    return f
