"""Robust gradients over draws, batched: the threaded map and the lane gradient (lane forward, cut
graph's reverse, lane adjoint) against the per-draw scalar ``ca.gradient`` functions, on short
horizons; a central difference of the batched value; the chain through a draw's plant deviations."""

from __future__ import annotations

import dataclasses
import tomllib

import casadi as ca
import numpy as np
import pytest
from conftest import PAPER_STUDY
from needs import needs_compiler

from workbench.analysis.montecarlo import run_draws, run_seeds
from workbench.simulation import lanes as L
from workbench.simulation.lane_gradient import LANE_GRADIENT_RTOL, lane_gradient, relative_difference
from workbench.study.build import build_experiment
from workbench.study.schema import parse_study
from workbench.study.sensitivity_spec import SMOOTHING_WIDTHS
from workbench.study.tuning_spec import RobustSpec
from workbench.tuning.constraints import constraint_gradients
from workbench.tuning.objective import CostModel
from workbench.tuning.refine import SurrogateCost, params_of
from workbench.tuning.space import SearchSpace

pytestmark = [needs_compiler(jit=True), pytest.mark.skipif(L.LaneConfig.from_env().lanes < 2, reason="no SIMD lanes")]

SHORT = PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 0.5")
FLIGHT_SHORT = (PAPER_STUDY.parent / "flight.toml").read_text().replace("duration = 30.0", "duration = 0.5")
UNCERTAIN = "\n[uncertainty]\nm = { uniform = 10.0 }\nJ1 = { uniform = 10.0 }\nk3 = { normal = 20.0 }\n"
DELTA = 3e-4
# Central differences of the batched value (9 draws, the largest gradient entry): step 1e-5 in the
# tuned (log) coordinates, measured relative error 6e-11 (1e-4: 4e-9 truncation; 1e-6: 1e-9 rounding).
FD_STEP = 1e-5
FD_RTOL = 1e-8
# The gradient with respect to a flight draw column (its noise V included) of the unsmoothed cost,
# lanes (libmvec) against the scalar sweep: measured 9.3e-12 over 0.5 s (the gradient in p: <= 1e-12).
NOISE_GRADIENT_RTOL = 1e-10


def _robust(text: str, draws: int, tuning: bool = False):
    study = parse_study(tomllib.loads(text))
    study = study.for_tuning() if tuning else study
    exp = build_experiment(study, montecarlo=True)
    spec = dataclasses.replace(study.tuning, robust=RobustSpec(draws, "mean"), constraints=study.tuning.constraints if tuning else ())
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))
    return exp, spec, space, CostModel.from_runs(exp, spec, run_draws(exp, run_seeds(spec.seed, draws)))


def _scalar_reference(exp, cost: CostModel) -> list[list[np.ndarray]]:
    """Per draw column: the cost at the study's p and its gradients in p and in the whole column, by
    CasADi's reverse mode of the scalar kernel (``ca.gradient``): the independent reference."""
    p, w = ca.MX.sym("p", exp.p.size), ca.MX.sym("w", cost.draws.shape[0])
    c = cost.symbolic(ca.MX(ca.DM(exp.x0)), p, w)[0]
    f = ca.Function("f", [p, w], [c, ca.gradient(c, p), ca.gradient(c, w)])
    return [[np.asarray(o).ravel() for o in f(exp.p, cost.draws[:, k])] for k in range(cost.draws.shape[1])]


def _lane_against_scalar(exp, cost: CostModel, w_rtol: float) -> tuple[np.ndarray, np.ndarray]:
    """The lane gradient of the cost over the draw columns against :func:`_scalar_reference`: values to
    AGREEMENT_RTOL, gradients in p to LANE_GRADIENT_RTOL, in the whole column to ``w_rtol``."""
    lane = lane_gradient(exp.simulation, lambda x0, p, w: cost.symbolic(x0, p, w)[0], cost.draws.shape[0])
    assert lane is not None
    values, grad_p, grad_w = lane(exp.x0, exp.p, cost.draws, threads=2)
    ref = _scalar_reference(exp, cost)
    assert np.allclose(values, [r[0][0] for r in ref], rtol=L.AGREEMENT_RTOL, atol=0.0)
    assert relative_difference(grad_p, np.array([r[1] for r in ref])) <= LANE_GRADIENT_RTOL
    assert relative_difference(grad_w, np.array([r[2] for r in ref])) <= w_rtol
    return grad_p, grad_w


def _theta(space: SearchSpace) -> np.ndarray:
    """A point off the study's gains (every tuned coordinate moved), inside the box."""
    theta = space.to_internal(params_of(space, space.p0))
    lo, hi = np.array(space.internal_bounds()).T
    return np.clip(theta + 0.1 * np.sin(np.arange(theta.size) + 1.0), lo, hi)


@pytest.mark.parametrize("draws", [8, 11])  # one chunk of K = 8 lanes; 11: a padded second chunk
def test_batched_surrogate_gradient_equals_the_per_draw_scalar_gradients(draws):
    _, _, space, cost = _robust(SHORT, draws)
    surrogate = SurrogateCost(cost, space, threads=2)
    theta = _theta(space)
    scalar = [surrogate.function(theta, cost.draws[:, k], DELTA) for k in range(draws)]  # independent: ca.gradient
    v0 = np.array([float(o[0]) for o in scalar])
    g0 = np.array([np.asarray(o[1]).ravel() for o in scalar])
    values, grads = surrogate.per_draw(theta, DELTA)
    assert surrogate.kernel == "lanes" or L.LaneConfig.from_env().lanes > draws
    assert values.shape == (draws,) and grads.shape == g0.shape
    assert np.all(np.abs(values - v0) <= L.AGREEMENT_RTOL * np.abs(v0))
    assert relative_difference(grads, g0) <= LANE_GRADIENT_RTOL
    # the always-available path: the threaded map is the scalar functions, bit for bit
    mapped = SurrogateCost(cost, space, threads=2, lanes=False)
    mv, mg = mapped.per_draw(theta, DELTA)
    assert mapped.kernel == "scalar" and np.array_equal(mv, v0) and np.array_equal(mg, g0)
    # the statistic over the draws and its gradient
    value, grad, fallback = surrogate.value_and_gradient(theta, DELTA)
    assert not fallback and value == pytest.approx(v0.mean(), rel=1e-14)
    assert relative_difference(grad, g0.mean(axis=0)) <= LANE_GRADIENT_RTOL


def test_batched_gradient_against_central_differences_of_the_batched_value():
    _, _, space, cost = _robust(SHORT, 9)
    surrogate = SurrogateCost(cost, space, threads=2)
    theta = _theta(space)
    _, grad, _ = surrogate.value_and_gradient(theta, DELTA)
    i = int(np.argmax(np.abs(grad)))
    e = np.zeros_like(theta)
    e[i] = FD_STEP
    up, down = (surrogate.value_and_gradient(theta + s * e, DELTA)[0] for s in (1.0, -1.0))
    assert surrogate.kernel == "lanes"
    assert (up - down) / (2 * FD_STEP) == pytest.approx(grad[i], rel=FD_RTOL)


def test_lane_gradient_chains_through_the_plant_deviations_of_a_draw_column():
    """Draw columns carrying plant deviations (placed into ``p`` by the cost graph): the gradients
    with respect to the trial's ``p`` and to the whole column equal the scalar reverse sweep's."""
    exp, _, _, cost = _robust(SHORT + UNCERTAIN, 5)
    assert cost.columns is not None and cost.columns.deviations and exp.model.nv == 0
    grad_p, _ = _lane_against_scalar(exp, cost, LANE_GRADIENT_RTOL)
    index = [exp.model.layout.slice(n).start for n in cost.columns.deviations]
    assert np.all(grad_p[:, index] == 0.0)  # the trial's deviation entries are overridden by the draw's


def test_lane_gradient_with_per_step_inputs_and_the_constrained_map():
    """Sampled control and sensor noise (per-step inputs V) with plant deviations: each draw column's
    noise V travels in its w, goes to the lanes and its adjoint back through the column; the
    gradients with respect to p and to the whole column equal the scalar reverse sweep's.  The
    constrained refinement's map equals its per-draw calls bit for bit."""
    exp, spec, space, cost = _robust(FLIGHT_SHORT, 3, tuning=True)
    assert exp.model.nv > 0 and cost.columns is not None and cost.columns.inputs is not None
    _, grad_w = _lane_against_scalar(exp, cost, NOISE_GRADIENT_RTOL)
    start = cost.columns.disturbances + len(cost.columns.deviations)
    assert np.abs(grad_w[:, start:]).max() > 0  # the noise's own adjoint, not left out
    grads = constraint_gradients(cost, space, spec)  # the smoothed loop's, as refinement uses them
    theta = _theta(space)
    batched = grads.per_draw(theta, cost.draws, SMOOTHING_WIDTHS[0], threads=2)
    for k, outs in enumerate(batched):
        for got, want in zip(outs, grads.function(theta, cost.draws[:, k], SMOOTHING_WIDTHS[0])):
            assert np.array_equal(got, np.asarray(want).reshape(got.shape))
