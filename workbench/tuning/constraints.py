"""Requirements as hard constraints: the trial attributes, the penalty for samplers without
constraint support, and the constrained gradient refinement.

Refinement under constraints is SLSQP on the smoothed surrogate's gradients of the cost and of the
differentiable constrained requirements, normalised by ``max(1, |bound|)``: one constraint per draw for a
worst-draw bound, one on the mean of the worst draws (empirical CVaR, :mod:`workbench.analysis.chance`)
for a chance constraint;
the requirements without a CasADi definition (rise and settling times, saturation fractions) are
checked at every point SLSQP evaluates.  The result is the best feasible unsmoothed point.  Why: docs/tuning.md.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import optuna
from optuna.trial import TrialState
from scipy.optimize import minimize

from workbench.analysis.chance import tail
from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.analysis.requirement_graphs import is_symbolic, symbolic_requirement
from workbench.analysis.requirements import signals_needed
from workbench.model.plant import TRACKED
from workbench.study.tuning_spec import Constraint, TuningSpec
from workbench.tuning.gradient_model import gradient_model
from workbench.tuning.objective import CostModel, Evaluation, draw_map
from workbench.tuning.refine import params_of
from workbench.tuning.space import SearchSpace

Progress = Callable[[int, int, str], None]  # (done, budget, note), as the search's

STAGE = "stage"
FAIL_REASON = "fail_reason"
REQUIREMENTS = "requirements"
VIOLATION = "constraint_violation"
FEASIBLE = "feasible"
COST = "cost"
VIOLATION_CAP = 1e30  # an undefined requirement (inf) as a finite number for optuna's storage
NONFINITE_COST = 1e30  # what SLSQP is told at a point whose surrogate value or gradient is not finite
# Infeasible trials told to a sampler without constraint support rank after the worst feasible
# one by this much per unit of normalised violation (relative to that cost).
PENALTY_SLOPE = 1.0


def scale(c: Constraint) -> float:
    """The normalisation of ``c``'s violation: ``max(1, |bound|)`` in the requirement's unit."""
    bound = c.max if c.max is not None else c.min
    if bound is None:
        raise ValueError(f"constraint {c.name!r} has no bound")
    return max(1.0, abs(bound))


def normalised_violation(ev: Evaluation, spec: TuningSpec) -> float:
    """Sum over the constraints of violation / scale (0: feasible).

    >>> from workbench.study.tuning_spec import GainRange
    >>> spec = TuningSpec(gains=(GainRange("eps", 0.1, 1.0),), constraints=(Constraint("peak.uF", max=20.0),))
    >>> normalised_violation(Evaluation(1.0, 0.0, violations=(5.0,)), spec)
    0.25
    """
    return float(sum(min(v, VIOLATION_CAP) / scale(c) for c, v in zip(spec.constraints, ev.violations)))


def penalised(ev: Evaluation, spec: TuningSpec, worst_feasible: float | None) -> float:
    """The value told to CMA-ES / random for a trial: its cost if feasible, else Deb's rule as a
    number: ``max(cost, worst feasible cost) * (1 + PENALTY_SLOPE * (1 + normalised violation))``,
    which ranks it after every feasible trial seen so far and orders infeasible ones by violation.

    >>> from workbench.study.tuning_spec import GainRange
    >>> spec = TuningSpec(gains=(GainRange("eps", 0.1, 1.0),), constraints=(Constraint("peak.uF", max=20.0),))
    >>> penalised(Evaluation(1.0, 0.0, violations=(5.0,)), spec, 3.0)
    6.75
    """
    if ev.value is None:
        raise ValueError("a failed evaluation has no value to penalise")
    if ev.feasible:
        return float(ev.value)
    base = max(float(ev.value), worst_feasible if worst_feasible is not None else float(ev.value))
    return base * (1.0 + PENALTY_SLOPE * (1.0 + min(normalised_violation(ev, spec), 1e6)))


def constraint_attrs(ev: Evaluation) -> dict:
    """The user attributes of an evaluation under constraints (empty without constraints)."""
    if not ev.violations:
        return {}
    return {REQUIREMENTS: ev.requirements, VIOLATION: [min(v, VIOLATION_CAP) for v in ev.violations], FEASIBLE: ev.feasible, COST: ev.value}


def stored_violations(trial: optuna.trial.FrozenTrial) -> list[float]:
    """The violations stored on the trial (<= 0 met), in the order of the constraints."""
    return [min(float(v), VIOLATION_CAP) for v in trial.user_attrs.get(VIOLATION, [])]


def trial_cost(t: optuna.trial.FrozenTrial) -> float:
    """The trial's tracking cost (the told value may be penalised)."""
    return float(t.user_attrs.get(COST, t.values[0]))


def best_feasible(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    """The feasible COMPLETE trial of least cost (a trial without constraint attributes is feasible)."""
    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.values and t.user_attrs.get(FEASIBLE, True)]
    return min(done, key=trial_cost) if done else None


def _least_violating(study: optuna.Study) -> optuna.trial.FrozenTrial | None:
    done = [t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)) if t.values]
    return min(done, key=lambda t: (sum(stored_violations(t)), trial_cost(t))) if done else None


@dataclass(frozen=True)
class ConstraintGradients:
    """``(theta, w) -> (cost, d cost, g, d g)``: g the differentiable constrained requirements."""

    constraints: tuple[Constraint, ...]
    function: ca.Function
    kind: str = "exact"  # the gradient model (tuning/gradient_model.py): smoothed | linearised | exact
    widths: tuple[float, ...] = ()  # the continuation's widths (the ``delta`` input of a smoothed function)
    # (draws, threads) -> threaded map of ``function`` (draw_map)
    _maps: dict[tuple[int, int], ca.Function] = field(default_factory=dict, repr=False, compare=False)

    def per_draw(self, theta: np.ndarray, draws: np.ndarray, *extra: float, threads: int | None = None) -> list[tuple[np.ndarray, ...]]:
        """``(cost, gradient, g, jacobian)`` on each draw column (K of them), one threaded map over the
        columns: ``cost`` (1,), ``gradient`` (n,), ``g`` (len(constraints),), ``jacobian`` (len(constraints), n).
        ``extra``: the smoothing width of a smoothed function (the same for every draw)."""
        K, n = draws.shape[1], theta.size
        f = draw_map(self.function, K, threads, self._maps)
        c, d, g, j = (np.asarray(x, dtype=float) for x in f(theta, draws, *extra))
        return [(c[:, k], d[:, k], g[:, k], j[:, k * n : (k + 1) * n]) for k in range(K)]


def constraint_gradients(cost: CostModel, space: SearchSpace, spec: TuningSpec, smoothed: bool = True) -> ConstraintGradients:
    """The cost and the symbolic constrained requirements with their Jacobians (reverse mode):
    ``(theta, w, delta)`` of the gradient model of ``spec.refine_gradient`` (``smoothed``: the smoothed loop
    of width ``delta``, or the unmodified loop differentiated as it; tuning/gradient_model.py), else
    ``(theta, w)`` of the unmodified loop (exact derivatives of the discrete map)."""
    model = gradient_model(cost) if smoothed else None
    model_cost = cost if model is None else model.cost
    exp = model_cost.experiment
    sym = tuple(c for c in spec.constraints if is_symbolic(c.name))
    theta = ca.MX.sym("theta", len(space.dims))
    w = ca.MX.sym("w", cost.draws.shape[0])
    delta = ca.MX.sym("delta")
    p = space.symbolic()(theta) if model is None else model.p(space.symbolic()(theta), delta)
    terms = model_cost.terms(ca.MX(ca.DM(exp.x0)), p, w)
    value = model_cost.cost_terms(terms)[0]
    rows = model_cost.row_exprs(terms, signals_needed(tuple(c.name for c in sym)))
    e0 = _initial_errors(cost)
    t = exp.simulation.horizon.grid
    g = ca.vertcat(
        *(symbolic_requirement(c.name, t, rows, cost.hover_thrust, e0.get(c.name.partition(".")[2]), spec.requirements) for c in sym)
    )
    # one reverse sweep per constraint (ca.jacobian over the native loop's External runs out of memory)
    jac = ca.horzcat(*(ca.gradient(g[i], theta) for i in range(g.numel()))).T if g.numel() else ca.MX(0, theta.numel())
    ins, names = ([theta, w, delta], ["theta", "w", "delta"]) if smoothed else ([theta, w], ["theta", "w"])
    fn = ca.Function("constrained", ins, [value, ca.gradient(value, theta), g, jac], names, ["cost", "gradient", "g", "jacobian"])
    if model is None:
        return ConstraintGradients(sym, fn)
    return ConstraintGradients(sym, fn, model.kind, model.widths)


def _initial_errors(cost: CostModel) -> dict[str, float]:
    """``err_c(0)`` in display units: fixed by the initial state and the reference, not by the gains."""
    exp = cost.experiment
    tr = exp.simulation.run(exp.x0, exp.p, exp.w)
    return {c: DISPLAY_SCALE[c] * float(tr[f"err_{c}"][0]) for c in TRACKED}


def constrained_refine(
    study: optuna.Study, cost: CostModel, space: SearchSpace, spec: TuningSpec, progress: Progress | None = None, own: bool = False
) -> dict | None:
    """SLSQP from the best feasible trial (or the least violating one; with ``own``, or without any trial,
    the study's own gains, recorded first); every point recorded.

    Returns the refinement record of :func:`workbench.tuning.optimize.refine` plus ``method``;
    ``progress(done, budget, note)`` after every point (budget: ``refine_iterations`` per width).
    """
    start = None if own else best_feasible(study) or _least_violating(study)
    if start is None:
        params = params_of(space, space.p0)
        _record(study, params, space.distributions(), cost.evaluate(space.to_p(params)[:, None])[0], spec)
        start = study.get_trials(deepcopy=False)[-1]
        if not start.values:
            return None  # the study's own gains fail: no point to refine from
    grads = constraint_gradients(cost, space, spec)
    dists = space.distributions()
    draws = cost.draws
    cache: dict[tuple[float, ...], tuple[float, np.ndarray, np.ndarray, np.ndarray]] = {}
    recorded: set[tuple[float, ...]] = set()

    def evaluate(theta: np.ndarray, delta: float) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        key = (*np.round(theta, 15), delta)
        if key in cache:
            return cache[key]
        params = space.from_internal(theta)
        outs = grads.per_draw(theta, draws, delta)
        values = np.array([float(o[0][0]) for o in outs])
        if key[:-1] not in recorded:  # the unsmoothed cost and requirements, once per point
            recorded.add(key[:-1])
            ev = cost.evaluate(space.to_p(params)[:, None])[0]
            _record(study, params, dists, ev, spec)
            if progress is not None:
                best = best_feasible(study)
                violation = "failed" if ev.value is None else f"violation {normalised_violation(ev, spec):.3g}"
                note = f"width {delta:g}, point {len(recorded)}: {violation}, best feasible {_cost_text(best)}"
                progress(min(len(recorded), budget), budget, note)
        g, jac = _margins(grads.constraints, outs)
        df = np.mean([np.asarray(o[1]).ravel() for o in outs], axis=0)
        if not (np.all(np.isfinite(values)) and np.all(np.isfinite(df)) and np.all(np.isfinite(jac))):
            result = (NONFINITE_COST, np.zeros_like(theta), -np.ones(g.size), np.zeros((g.size, theta.size)))
        else:
            idx = cost.selected(values)
            result = (float(values[idx].mean()), np.mean([np.asarray(outs[i][1]).ravel() for i in idx], axis=0), g, jac)
        cache[key] = result
        return result

    theta = space.to_internal(start.params)
    iterations, messages = 0, []
    budget = max(1, spec.refine_iterations * len(grads.widths))
    for delta in grads.widths:  # wide, then narrow: the refinement's continuation (linearised: one stage)
        res = minimize(
            lambda th, d=delta: evaluate(th, d)[0],
            theta,
            jac=lambda th, d=delta: evaluate(th, d)[1],
            method="SLSQP",
            bounds=space.internal_bounds(),
            constraints=[{"type": "ineq", "fun": lambda th, d=delta: evaluate(th, d)[2], "jac": lambda th, d=delta: evaluate(th, d)[3]}]
            if grads.constraints
            else [],
            options={"maxiter": spec.refine_iterations},
        )
        theta, iterations = res.x, iterations + int(res.nit)
        messages.append(f"width {delta:g}: {res.message}")
    after = best_feasible(study)
    if progress is not None:
        progress(budget, budget, "done")
    return {
        "start_value": trial_cost(start),
        "start_feasible": bool(start.user_attrs.get(FEASIBLE, True)),
        "end_value": trial_cost(after) if after else None,
        "iterations": iterations,
        "evaluations": len(recorded),
        "message": "; ".join(messages),
        "method": "SLSQP",
        "surrogate": grads.kind,
        "widths": list(grads.widths),
        "gradient_constraints": [c.name for c in grads.constraints],
    }


def _margins(constraints: tuple[Constraint, ...], outs: list) -> tuple[np.ndarray, np.ndarray]:
    """SLSQP's ``g >= 0`` form of the constraints, normalised, and its Jacobian: a worst-draw bound on
    every draw, a chance constraint on the mean of its worst draws (:func:`~workbench.analysis.chance.tail`)."""
    values = np.array([np.asarray(o[2]).ravel() for o in outs])  # (draws, constraints)
    d = np.array([np.asarray(o[3]) for o in outs])  # (draws, constraints, n)
    g, jac = [], []
    for i, c in enumerate(constraints):
        for bound, sign in ((c.max, -1.0), (c.min, 1.0)):
            if bound is None:
                continue
            if c.probability is None:
                g += list(sign * (values[:, i] - bound) / scale(c))
                jac += list(sign * d[:, i] / scale(c))
            else:  # the tail of this side: the draws nearest to breaking it
                side = Constraint(c.name, max=c.max if sign < 0 else None, min=c.min if sign > 0 else None, probability=c.probability)
                worst = tail(side, list(values[:, i]))
                g.append(sign * (values[worst, i].mean() - bound) / scale(c))
                jac.append(sign * d[worst, i].mean(axis=0) / scale(c))
    return np.array(g), (np.vstack(jac) if jac else np.zeros((0, 0)))


def _cost_text(trial: optuna.trial.FrozenTrial | None) -> str:
    return "none yet" if trial is None else f"{trial_cost(trial):.5g}"


def _record(study: optuna.Study, params: dict, dists: dict, ev: Evaluation, spec: TuningSpec) -> None:
    attrs = {STAGE: "refine", **constraint_attrs(ev)}
    if ev.value is None:
        state, value, attrs[FAIL_REASON] = TrialState.FAIL, None, ev.reason or "failed"
    else:
        state, value = TrialState.COMPLETE, ev.value
    constraints = {c.name: min(v, VIOLATION_CAP) for c, v in zip(spec.constraints, ev.violations)} or None
    study.add_trial(
        optuna.trial.create_trial(params=params, distributions=dists, state=state, value=value, user_attrs=attrs, constraints=constraints)
    )
