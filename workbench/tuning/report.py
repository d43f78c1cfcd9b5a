"""After tuning: the tuned-gains fragment, before/after metrics, importances and figures."""

from __future__ import annotations

import math
import warnings
from collections.abc import Collection, Mapping, Sequence
from pathlib import Path

import numpy as np
import optuna
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from optuna.trial import FrozenTrial

from workbench.analysis.metrics import DISPLAY_SCALE, metrics_from_errors
from workbench.analysis.montecarlo import ERRORS, run_draws, run_seeds
from workbench.analysis.requirements import requirements, unit, with_rotor_limits
from workbench.model.plant import TRACKED
from workbench.reports.canvas import save_figure, subplots
from workbench.simulation.batch import Batch
from workbench.study.build import Experiment
from workbench.study.tuning_spec import TuningSpec
from workbench.tuning.constraints import FAIL_REASON, FEASIBLE, trial_cost
from workbench.tuning.objective import CostModel
from workbench.tuning.optimize import STAGE
from workbench.tuning.space import Dimension, SearchSpace

HOLDOUT_SEED_OFFSET = 1_000_003  # held-out draws never coincide with the robust-mode draws


def gains_fragment(space: SearchSpace, p: np.ndarray, comment: str) -> str:
    """A ``[controller.gains]`` TOML fragment for ``--gains`` or pasting into a study."""
    values = space.layout.values(p)
    names = []
    for d in space.dims:
        base = d.param.split("/")[0].partition("[")[0]
        if base not in names:
            names.append(base)
    lines = [f"# {line}" for line in comment.splitlines()] + ["[controller.gains]"]
    for n in names:
        v = values[n]
        lines.append(f"{n} = [{', '.join(repr(float(x)) for x in v)}]" if isinstance(v, tuple) else f"{n} = {float(v)!r}")
    return "\n".join(lines) + "\n"


def metrics_of(exp: Experiment, p: np.ndarray, W: np.ndarray, V: np.ndarray | None = None) -> list[dict]:
    """Table-1 metrics of ``p`` (one column, or one per run) on each column of ``W`` (one batched
    evaluation); ``V``: the runs' per-step inputs (default the nominal ones)."""
    S = Batch(exp.simulation, ERRORS).evaluate(exp.x0, p, W, V=V)
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
    return [metrics_from_errors(scale * s) for s in S]


def holdout_metrics(exp_mc: Experiment, p: np.ndarray, seed: int, n: int) -> list[dict]:
    """Table-1 metrics of ``p`` on the ``n`` held-out runs: their disturbances and, under flight
    conditions, their plant deviations and sensor noise (:func:`workbench.analysis.montecarlo.run_draws`)."""
    d = run_draws(exp_mc, run_seeds(seed + HOLDOUT_SEED_OFFSET, n), p)
    return metrics_of(exp_mc, d.P, d.W, d.V)


def mean_metrics(rows: list[dict]) -> dict[str, dict[str, float]]:
    return {m: {c: float(np.nanmean([r[m][c] for r in rows])) for c in TRACKED} for m in ("rmse", "mae")}


def history_figure(trials: Sequence[FrozenTrial], path: Path) -> Path:
    """Every trial's cost by number, search and refinement, feasible or not, and the best feasible so far."""
    fig, ax = subplots(figsize=(8, 4.5))
    trials = [t for t in trials if t.values]
    for stage, marker in (("search", "o"), ("refine", "x")):
        for feasible in (True, False):
            pts = [
                (t.number, trial_cost(t))
                for t in trials
                if t.user_attrs.get(STAGE, "search") == stage and t.user_attrs.get(FEASIBLE, True) == feasible
            ]
            if pts:
                ax.plot(
                    *zip(*pts),
                    marker,
                    ms=4,
                    alpha=0.7 if feasible else 0.3,
                    color=None if feasible else "grey",
                    label=f"{stage} trials" + ("" if feasible else " (infeasible)"),
                )
    ok = sorted((t for t in trials if t.user_attrs.get(FEASIBLE, True)), key=lambda t: t.number)
    if ok:
        ax.plot([t.number for t in ok], np.minimum.accumulate([trial_cost(t) for t in ok]), "k-", label="best feasible so far")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost")
    ax.set_title("Optimisation history (search, then gradient refinement)")
    return _finish(fig, ax, path)


def pareto_figure(trials: Sequence[FrozenTrial], front: Collection[int], path: Path) -> Path:
    """Tracking cost against effort of every trial, the Pareto front (trial numbers ``front``) joined."""
    fig, ax = subplots(figsize=(7, 5))
    done = [t for t in trials if t.values and len(t.values) == 2]
    ax.plot([t.values[1] for t in done], [t.values[0] for t in done], "o", ms=3, alpha=0.4, label="trials")
    pts = sorted((t.values[1], t.values[0]) for t in done if t.number in front)
    if pts:
        ax.plot(*zip(*pts), "r.-", label="Pareto front")
    ax.set_xlabel("control effort (sum of RMS controls about hover)")
    ax.set_ylabel("tracking cost")
    return _finish(fig, ax, path)


def _finish(fig: Figure, ax: Axes, path: Path) -> Path:
    ax.grid(True, alpha=0.3)
    ax.legend()
    return save_figure(fig, path)


def importances(study: optuna.Study) -> dict[str, float]:
    """PED-ANOVA importances (optuna's default from 5.0; stated, so that 4.x, whose default needs
    scikit-learn, gives the same); ``{}`` for several objectives or too few trials."""
    try:
        if len(study.directions) != 1:
            return {}
        with warnings.catch_warnings():  # experimental in optuna 4.x
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            evaluator = optuna.importance.PedAnovaImportanceEvaluator()
        return optuna.importance.get_param_importances(study, evaluator=evaluator)
    except (RuntimeError, ValueError, ZeroDivisionError):
        return {}


def requirements_before_after(exp: Experiment, cost: CostModel, spec: TuningSpec, gains: dict[str, np.ndarray]) -> dict[str, dict]:
    """Every requirement of each labelled ``p`` on the nominal scenario, with the bound and pass/fail
    of the constrained ones (on the tuning's draws, worst draw: the definition the tuning used).

    Returns ``{name: {"unit", "bound": {"max", "min"} | None, label: value, f"{label}_pass": bool | None}}``.
    """
    hover = cost.hover_thrust
    nominal = {}
    for label, p in gains.items():
        tr = exp.simulation.run(exp.x0, p, exp.w)
        nominal[label] = requirements(tr.t, tr, hover, with_rotor_limits(spec.requirements, exp.model.layout, p))
    bounds = {c.name: c for c in spec.constraints}
    checked = {label: cost.evaluate(p[:, None])[0] for label, p in gains.items()} if bounds else {}
    out: dict[str, dict] = {}
    for name in next(iter(nominal.values())):
        c = bounds.get(name)
        row: dict = {"unit": unit(name), "bound": None if c is None else {"max": c.max, "min": c.min}}
        for label, reqs in nominal.items():
            row[label] = reqs[name].value
            if reqs[name].value is None:
                row[f"{label}_note"] = reqs[name].reason
            if c is not None:
                ev = checked[label]
                row[label] = ev.requirements.get(name, row[label]) if ev.value is not None else row[label]
                row[f"{label}_pass"] = bool(ev.value is not None and c.violation(row[label]) == 0.0)
            else:
                row[f"{label}_pass"] = None
        out[name] = row
    return out


def failure_counts(trials: Sequence[FrozenTrial]) -> dict[str, int]:
    """Failed trials by reason (the recorded reason up to its first colon: the numbers after it vary).

    >>> from optuna.trial import create_trial, TrialState
    >>> t = create_trial(state=TrialState.FAIL, user_attrs={"fail_reason": "left the domain: max = 1.6"})
    >>> failure_counts([t, t])
    {'left the domain': 2}
    """
    out: dict[str, int] = {}
    for t in trials:
        if t.state == optuna.trial.TrialState.FAIL:
            reason = str(t.user_attrs.get(FAIL_REASON, "no reason recorded")).split(":")[0].strip()
            out[reason] = out.get(reason, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


BOUND_MARGIN = 0.01  # a tuned gain this close to a bound of its range (fraction of the range) is flagged


def bound_warnings(space: SearchSpace, params: Mapping[str, float] | None) -> list[str]:
    """One sentence per tuned dimension within 1 % of a bound of its range (log ranges: in log).

    >>> from workbench.tuning.space import Dimension
    >>> class S: dims = (Dimension("l1", 0.2, 5.0, True, (0,)),)
    >>> bound_warnings(S(), {"l1": 4.99})[0][:36]
    'l1 = 4.99 is within 1 % of the upper'
    """
    out = []
    for d in space.dims:
        if params is None or d.param not in params:
            continue
        v = float(params[d.param])
        f = (math.log(v) - math.log(d.low)) / (math.log(d.high) - math.log(d.low)) if d.log else (v - d.low) / (d.high - d.low)
        if min(f, 1 - f) <= BOUND_MARGIN:
            side, bound = ("upper", d.high) if f > 0.5 else ("lower", d.low)
            out.append(
                f"{d.param} = {v:.4g} is within 1 % of the {side} bound {bound:g} of its range "
                f"[{d.low:g}, {d.high:g}]{' (log scale)' if d.log else ''}: the optimum may lie beyond it; "
                "widen the range, or bound the effort it buys with [tuning.constraints]."
            )
    return out


def dimension_value(d: Dimension, p: np.ndarray) -> float | tuple[float, ...]:
    """The value of a tuned dimension in ``p``: the gain, or for a ratio dimension 4 L2 / L1^2."""
    v = tuple(4 * p[s] / p[q] ** 2 for s, q in zip(d.slots, d.partners)) if d.ratio else tuple(p[s] for s in d.slots)
    return v if len(v) > 1 else v[0]


def fmt_gain(v: float | tuple[float, ...]) -> str:
    """A gain for reading: 4 significant digits; a per-axis gain equal on every axis once.

    >>> fmt_gain((18.994762694906484,) * 3), fmt_gain((2.0, 5.0, 1.0)), fmt_gain(0.75034)
    ('18.99 (every axis)', '[2, 5, 1]', '0.7503')
    """
    if isinstance(v, tuple):
        return f"{v[0]:.4g} (every axis)" if len(set(v)) == 1 else "[" + ", ".join(f"{x:.4g}" for x in v) + "]"
    return f"{float(v):.4g}"
