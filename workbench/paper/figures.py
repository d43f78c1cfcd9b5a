"""The figures of the reproduction report, drawn from a finished :class:`~workbench.paper.reproduction.Reproduction`."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.analysis.comparison import LABELS
from workbench.model.parameters import scalar
from workbench.paper.filter_sweep import FilterSweep
from workbench.paper.numbers import is_paper_study
from workbench.paper.reproduction import GainSet, Reproduction
from workbench.reports.canvas import save_figure, subplots
from workbench.reports.plots import PAPER_FIGURES, montecarlo_figures, plot

Figures = dict[str, list[str]]  # section ("printed", "montecarlo[printed]", "sweep") -> paths relative to the page


def _filter_mark(gs: GainSet) -> tuple[str, tuple[float, float]]:
    exp = gs.controller_run.experiment
    values = exp.model.layout.values(exp.p)
    lam = (scalar(values["lambda1"]), scalar(values["lambda2"]))
    return f"{gs.label} ({lam[0]:g}, {lam[1]:g})", lam


def plot_filter_sweep(sweep: FilterSweep, marks: dict[str, tuple[float, float]], path: Path) -> Path:
    """Residual altitude error over (lambda1, lambda2) with the Routh boundary of the linearised loop."""
    fig, ax = subplots(figsize=(7.5, 5.5))
    res = np.clip(sweep.residual, 1e-6, 1e3)
    mesh = ax.pcolormesh(sweep.lambda1, sweep.lambda2, np.log10(res), shading="nearest", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label="log10 max |e_z| over the last third [m]")
    l1 = sweep.l1
    lam1 = np.geomspace(sweep.lambda1.min(), min(sweep.lambda1.max(), 0.999 * l1), 200)
    ax.plot(lam1, l1 * lam1**2 / (l1 - lam1), "w--", lw=2, label="Routh boundary λ1(λ2 + l1 λ1) = l1 λ2")
    for label, (x, y) in marks.items():
        ax.plot(x, y, "o", ms=9, mfc="none", mew=2, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(sweep.lambda1.min(), sweep.lambda1.max())
    ax.set_ylim(sweep.lambda2.min(), sweep.lambda2.max())
    ax.set_xlabel("λ1 (filter (32))")
    ax.set_ylabel("λ2 (filter (32))")
    ax.set_title("Altitude error after the transient vs filter gains")
    ax.legend(loc="lower right", fontsize=8)
    return save_figure(fig, path)


def write_figures(rep: Reproduction) -> Figures:
    """Draw every figure of the report into ``rep.out``: per gain set Figures 2-6, per Monte Carlo
    Figures 7-8, the filter sweep; the paths relative to ``rep.out`` by section.
    """
    out, figures = rep.out, {}
    for gs in rep.gain_sets:
        labelled = {LABELS.get(k, k): r.trajectory for k, r in gs.runs.items()}
        diverged = {LABELS.get(k, k): r.diverged_at for k, r in gs.runs.items()}
        figures[gs.label] = [
            str(plot(spec, labelled, out / gs.label, diverged=diverged, paper=is_paper_study(gs.study)).relative_to(out))
            for spec in PAPER_FIGURES
        ]
    paper = is_paper_study(rep.gain_sets[0].study)
    for label, mc in rep.montecarlo.items():
        figures[f"montecarlo[{label}]"] = [str(p.relative_to(out)) for p in montecarlo_figures(mc, out / label, paper)]
    if rep.sweep is not None:  # the printed gains' mark, then the second gain set's
        marks = dict(_filter_mark(gs) for gs in rep.gain_sets[:2])
        figures["sweep"] = [str(plot_filter_sweep(rep.sweep, marks, out / "filter_sweep.png").relative_to(out))]
    return figures
