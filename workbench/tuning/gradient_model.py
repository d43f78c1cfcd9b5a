"""The cost model whose gradients the refinement descends (``[tuning] refine_gradient``).

- ``"smoothed"`` (the default): the smoothed loop's cost, value and gradient of one smooth function, with
  the width continuation ``SMOOTHING_WIDTHS`` (tuning/refine.py explains why).
- ``"linearised"``: the unmodified loop's cost, differentiated as a smoothed loop (per-site widths) at the width
  ``LINEARISED_WIDTHS`` along the unmodified trajectory (:mod:`workbench.sensitivity.linearised`; what
  ``workbench sensitivity`` reports): the value is the true cost, no continuation.  Without a C compiler
  it falls back to ``"smoothed"`` (one warning line).

Both graphs take ``(x0, [p; width], w)``: the linearised one ignores the width entry.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import cast

import casadi as ca

from workbench.sensitivity.linearised import LinearisedSimulation, view
from workbench.sensitivity.smoothed import smoothed_experiment
from workbench.simulation.compile import warn
from workbench.simulation.rk4 import Simulation
from workbench.study.sensitivity_spec import LINEARISED, LINEARISED_WIDTHS, SMOOTHED, SMOOTHING_WIDTHS
from workbench.tuning.objective import CostModel


@dataclass(frozen=True)
class GradientModel:
    """``cost``: the CostModel of the gradients; ``kind``: smoothed | linearised; ``widths``: the stages of the
    continuation (the width entry of ``p``, unused by the linearised model)."""

    cost: CostModel
    kind: str
    widths: tuple[float, ...]

    def p(self, p_theta: ca.MX, width: ca.MX) -> ca.MX:
        """The model's ``p`` for the unmodified loop's ``p_theta`` and a width."""
        return ca.vertcat(p_theta, width) if self.kind == SMOOTHED else p_theta

    @property
    def lanes(self) -> bool:
        """Whether the lane gradient applies (the smoothed loop is a plain simulation; the linearised is not)."""
        return self.kind == SMOOTHED


def gradient_model(cost: CostModel) -> GradientModel:
    """The model of ``cost.spec.refine_gradient`` for ``cost`` (same spec, draws and draw columns)."""
    exp = cost.experiment
    if cost.spec.refine_gradient == LINEARISED:
        # the smoothed copy alone (no exact copy: the refinement reads only the linearised gradient, and the
        # exact block's adjoint would be computed at every step for nothing)
        lin = LinearisedSimulation(exp.simulation, copies=1, exact_copy=False)
        if lin.available:
            # a copy of the linearised loop stands in for the simulation: the graphs use only its interface
            sim = cast(Simulation, view(lin, lin.reported_copy, LINEARISED_WIDTHS))
            model = CostModel(dataclasses.replace(exp, simulation=sim), cost.spec, cost.draws, cost.columns)
            return GradientModel(model, LINEARISED, LINEARISED_WIDTHS[-1:])
        warn("the linearised refinement gradient needs the native loop; using the smoothed surrogate")
    model = CostModel(smoothed_experiment(exp, SMOOTHING_WIDTHS[-1]), cost.spec, cost.draws, cost.columns)
    return GradientModel(model, SMOOTHED, SMOOTHING_WIDTHS)
