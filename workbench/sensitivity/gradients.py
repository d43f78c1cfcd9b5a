"""Exact gradients of the tracking metrics with respect to ``p`` (reverse-mode AD through the whole
simulation): one compiled function, not one run per gain; and the tuning cost as a weight vector."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.analysis.metrics import METRICS, TrackingMetrics
from workbench.model.plant import TRACKED
from workbench.study.tuning_spec import DEFAULT_COST, TuningSpec

METRIC_KEYS: tuple[str, ...] = tuple(f"{m}.{c}" for m in METRICS for c in TRACKED)


def cost_weights(spec: TuningSpec | None) -> np.ndarray:
    """The tuning cost of ``spec`` (a study's ``[tuning]``; None: the default cost) as a weight vector
    ``v`` over METRIC_KEYS: ``v · metrics`` is the cost, so one adjoint sweep with ``v`` is its gradient.

    Example::

        >>> v = cost_weights(None)
        >>> [k for k, w in zip(METRIC_KEYS, v) if w]
        ['rmse.z', 'rmse.phi', 'rmse.theta', 'rmse.psi']
    """
    weights = (DEFAULT_COST if spec is None else spec).metric_weights()
    return np.array([weights.get(k, 0.0) for k in METRIC_KEYS])


@dataclass(frozen=True)
class MetricGradients:
    """``gradient(x0, p, w, v) -> d(v . metrics)/dp``; one adjoint sweep per weight vector ``v``.

    ``v`` weighs the entries of METRIC_KEYS (``rmse.z`` … ``chatter.psi``); a unit
    vector gives one metric's gradient, a weight vector a weighted cost's.
    """

    metrics: TrackingMetrics
    function: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        f = self.metrics.function
        x0, p, w = (ca.MX.sym(n, f.size_in(n)) for n in ("x0", "p", "w"))
        v = ca.MX.sym("v", len(METRIC_KEYS))
        out = self.metrics.symbolic(x0, p, w)  # inline: no second forward run inside the adjoint
        scalar = ca.dot(v, ca.vertcat(*(out[m] for m in METRICS)))
        g = ca.Function("metric_gradient", [x0, p, w, v], [ca.gradient(scalar, p)], ["x0", "p", "w", "v"], ["dJ_dp"])
        assert not g.has_free()
        object.__setattr__(self, "function", g)

    def jacobian(
        self, x0: np.ndarray, p: np.ndarray, w: np.ndarray | None = None, keys: tuple[str, ...] = METRIC_KEYS, threads: int = 1
    ) -> np.ndarray:
        """Gradients of the metrics ``keys``: one row each, columns the slots of ``p``."""
        V = np.zeros((len(METRIC_KEYS), len(keys)))
        for j, key in enumerate(keys):
            V[METRIC_KEYS.index(key), j] = 1.0
        batched = self.function.map(len(keys), "thread", threads) if threads > 1 else self.function.map(len(keys))
        w = np.zeros(0) if w is None else w
        return np.asarray(batched(x0, p, w, V)).T
