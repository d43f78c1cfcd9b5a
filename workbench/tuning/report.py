"""After tuning: the tuned-gains fragment, before/after metrics, and the report section."""

from __future__ import annotations

import warnings
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import optuna

from workbench.analysis.metrics import DISPLAY_SCALE, metrics_from_errors
from workbench.analysis.montecarlo import ERRORS, draws, run_seeds
from workbench.io import atomic_savefig
from workbench.model.plant import TRACKED
from workbench.reports.document import Document, Image, Para, Section, Table
from workbench.simulation.batch import Batch
from workbench.study.build import Experiment
from workbench.tuning.optimize import STAGE, TuneOutcome
from workbench.tuning.space import SearchSpace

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


def metrics_of(exp: Experiment, p: np.ndarray, W: np.ndarray) -> list[dict]:
    """Table-1 metrics of ``p`` on each column of ``W`` (one batched evaluation)."""
    S = Batch(exp.simulation, ERRORS).evaluate(exp.x0, p, W)
    scale = np.array([DISPLAY_SCALE[c] for c in TRACKED])[:, None]
    return [metrics_from_errors(scale * s) for s in S]


def holdout_draws(exp_mc: Experiment, seed: int, n: int) -> np.ndarray:
    k = exp_mc.model.scenario.w.numel()
    return np.column_stack([draws(s, k) for s in run_seeds(seed + HOLDOUT_SEED_OFFSET, n)])


def mean_metrics(rows: list[dict]) -> dict[str, dict[str, float]]:
    return {m: {c: float(np.nanmean([r[m][c] for r in rows])) for c in TRACKED} for m in ("rmse", "mae")}


def history_figure(study: optuna.Study, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.5))
    trials = [t for t in study.get_trials(deepcopy=False) if t.values]
    for stage, marker in (("search", "o"), ("refine", "x")):
        pts = [(t.number, t.values[0]) for t in trials if t.user_attrs.get(STAGE, "search") == stage]
        if pts:
            ax.plot(*zip(*pts), marker, ms=4, alpha=0.7, label=f"{stage} trials")
    if trials:
        order = sorted(trials, key=lambda t: t.number)
        ax.plot([t.number for t in order], np.minimum.accumulate([t.values[0] for t in order]), "k-", label="best so far")
    ax.set_yscale("log")
    ax.set_xlabel("trial")
    ax.set_ylabel("cost")
    ax.set_title("Optimisation history (search, then gradient refinement)")
    return _finish(fig, ax, path)


def pareto_figure(study: optuna.Study, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7, 5))
    done = [t for t in study.get_trials(deepcopy=False) if t.values and len(t.values) == 2]
    front = {t.number for t in study.best_trials}
    ax.plot([t.values[1] for t in done], [t.values[0] for t in done], "o", ms=3, alpha=0.4, label="trials")
    pts = sorted((t.values[1], t.values[0]) for t in done if t.number in front)
    if pts:
        ax.plot(*zip(*pts), "r.-", label="Pareto front")
    ax.set_xlabel("control effort (sum of RMS controls about hover)")
    ax.set_ylabel("tracking cost")
    return _finish(fig, ax, path)


def _finish(fig, ax, path: Path) -> Path:
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=130)
    plt.close(fig)
    return path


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


def build_tune_document(name: str, outcome: TuneOutcome, space: SearchSpace, p_best: np.ndarray | None,
                        before_after: dict[str, dict], figures: list[str], imp: dict[str, float]) -> Document:
    start = space.layout.values(space.p0)
    best = space.layout.values(p_best) if p_best is not None else {}
    gain_rows = []
    for d in space.dims:
        base = d.param.split("/")[0].partition("[")[0]
        gain_rows.append((d.param, str(start[base]), str(best.get(base, "-")), f"[{d.low:g}, {d.high:g}]"
                          + (" log" if d.log else "")))
    metric_rows = []
    for scenario, rows in before_after.items():
        for label, m in rows.items():
            metric_rows.append((scenario, label) + tuple(f"{m['rmse'][c]:.4f} / {m['mae'][c]:.4f}" for c in TRACKED))
    counts = outcome.counts()
    sections = [
        Section("Result", (
            Para(f"Cost of the starting gains: {outcome.start_value}; best: {outcome.best_value}; "
                 f"wall time {outcome.wall_s:.1f} s; trials by state: {counts}."),
            Para(f"Gradient refinement: {outcome.refine}"),
            Table(("dimension", "start", "tuned", "range"), tuple(gain_rows), caption="Tuned gains against the starting ones"),
            Table(("scenario", "gains") + tuple(f"{c}: RMSE / MAE" for c in TRACKED), tuple(metric_rows),
                  caption="Table-1 metrics before and after (held-out draws were not used in tuning)"),
            Table(("parameter", "importance"), tuple((k, f"{v:.3f}") for k, v in imp.items()) or (("-", "-"),),
                  caption="optuna parameter importances (fANOVA)"),
        )),
        Section("Figures", tuple(Image(f, f.removesuffix(".png").replace("_", " ")) for f in figures)),
    ]
    return Document(f"Tuning: {name}", tuple(sections))
