"""The smoothed loop as an experiment (the surrogate of method ``smoothed`` and of the tuning refinement), and the
one-sweep cost gradient of a loop: ``(x0, p, w) -> (dJ/dp, rmse, J)``.
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from workbench.analysis.metrics import METRICS, TrackingMetrics
from workbench.loop.closed_loop import ClosedLoop, Smoothed
from workbench.sensitivity.gradients import METRIC_KEYS
from workbench.simulation.rk4 import Simulation
from workbench.study.build import Experiment


def smoothed_model(experiment: Experiment) -> ClosedLoop:
    """The experiment's loop, :class:`~workbench.loop.closed_loop.Smoothed` (its ``p`` ends with the width), under
    its flight conditions, if any."""
    return ClosedLoop(experiment.model.controller, experiment.model.scenario, experiment.model.conditions, variant=Smoothed())


def smoothed_experiment(experiment: Experiment, width: float) -> Experiment:
    """The same experiment on the smoothed loop (:func:`smoothed_model`): ``p`` ends with ``width``."""
    model = smoothed_model(experiment)
    n = experiment.p.size
    assert model.layout.slot_names()[:n] == experiment.model.layout.slot_names(), "numerics must follow p"
    simulation = Simulation(model, experiment.simulation.horizon, experiment.simulation.inputs)
    return dataclasses.replace(experiment, model=model, simulation=simulation, p=np.append(experiment.p, width))


def cost_sweep_function(metrics: TrackingMetrics, v: np.ndarray) -> ca.Function:
    """``(x0, p, w) -> (dJ/dp, rmse, J)``: the cost ``J = v · metrics`` (``v`` over METRIC_KEYS,
    :func:`~workbench.sensitivity.gradients.cost_weights`), its gradient (one adjoint sweep) and, from the same
    forward pass, the RMSE of each channel (the verdict's fidelity test)."""
    f = metrics.function
    x0, p, w = (ca.MX.sym(n, f.size_in(n)) for n in ("x0", "p", "w"))
    sym = metrics.symbolic(x0, p, w)  # inline: one forward pass for all outputs
    flat = ca.vertcat(*(sym[m] for m in METRICS))  # METRIC_KEYS order
    terms = [float(v[i]) * flat[i] for i in range(len(METRIC_KEYS)) if v[i]]
    J = ca.sum1(ca.vertcat(*terms)) if terms else ca.MX(0.0)
    g = ca.Function("cost_sweep", [x0, p, w], [ca.gradient(J, p), sym["rmse"], J], ["x0", "p", "w"], ["dJ_dp", "rmse", "J"])
    assert not g.has_free()
    return g
