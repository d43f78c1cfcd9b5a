"""Every gradient of every metric w.r.t. every entry of p is finite (paper study, full horizon)."""

from __future__ import annotations

import numpy as np
from conftest import PAPER_STUDY, shortened

from workbench.analysis.metrics import TrackingMetrics
from workbench.sensitivity.gradients import METRIC_KEYS, MetricGradients
from workbench.study.build import build_experiment
from workbench.study.schema import load_study


def test_all_metric_gradients_finite_on_the_paper_study():
    exp = build_experiment(load_study(PAPER_STUDY))
    keys = tuple(k for k in METRIC_KEYS if k.startswith(("rmse.", "mae.")))
    J = MetricGradients(TrackingMetrics(exp.simulation)).jacobian(exp.x0, exp.p, keys=keys, threads=2)
    assert J.shape == (len(keys), exp.model.layout.size)
    bad = [(keys[i], exp.model.layout.slot_names()[j]) for i, j in zip(*np.nonzero(~np.isfinite(J)))]
    assert not bad, f"non-finite gradients: {bad[:5]}"
    # structure, an invariant of (1): the attitude axes are decoupled from each other and
    # from the altitude gains; z sees the angles only through f1, which the thrust law divides out
    slots = exp.model.layout.slot_names()
    axes = ("phi", "theta", "psi")
    for metric in ("rmse", "mae"):
        z_row = J[keys.index(f"{metric}.z")]
        assert abs(z_row[slots.index("l1")]) > 1e-3 and abs(z_row[slots.index("lambda1")]) > 1e-3
        for axis in axes:
            row = J[keys.index(f"{metric}.{axis}")]
            assert abs(row[slots.index(f"eps2[{axis}]")]) > 0
            assert abs(row[slots.index(f"lambda3[{axis}]")]) > 0
            assert row[slots.index("l1")] == 0.0 and row[slots.index("lambda1")] == 0.0
            for other in axes:
                if other != axis:
                    assert row[slots.index(f"eps2[{other}]")] == 0.0
            assert abs(z_row[slots.index(f"eps2[{axis}]")]) < 1e-12 * np.abs(z_row).max()


def test_gradient_matches_central_difference_on_a_smooth_direction():
    """Exact gradient against central finite differences for a gain whose effect is smooth."""
    exp = build_experiment(shortened(load_study(PAPER_STUDY), 2.0))
    metrics = TrackingMetrics(exp.simulation)
    J = MetricGradients(metrics).jacobian(exp.x0, exp.p, keys=("rmse.z",))
    slots = exp.model.layout.slot_names()
    k = 0
    for name in ("l1", "m"):
        j = slots.index(name)
        h = 1e-6 * max(1.0, abs(exp.p[j]))
        plus, minus = exp.p.copy(), exp.p.copy()
        plus[j] += h
        minus[j] -= h
        fd = (float(metrics.function(exp.x0, plus, [])[0][0]) - float(metrics.function(exp.x0, minus, [])[0][0])) / (2 * h)
        assert abs(J[k, j] - fd) <= 1e-4 * max(1.0, abs(fd)), (name, J[k, j], fd)
