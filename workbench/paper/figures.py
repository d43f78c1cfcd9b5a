"""The figures of the reproduction report, drawn from a finished :class:`~workbench.paper.reproduction.Reproduction`."""

from __future__ import annotations

from workbench.analysis.comparison import LABELS
from workbench.model.parameters import scalar
from workbench.paper.numbers import is_paper_study
from workbench.paper.reproduction import GainSet, Reproduction
from workbench.reports.plots import PAPER_FIGURES, montecarlo_figures, plot, plot_filter_sweep

Figures = dict[str, list[str]]  # section ("printed", "montecarlo[printed]", "sweep") -> paths relative to the page


def _filter_mark(gs: GainSet) -> tuple[str, tuple[float, float]]:
    exp = gs.controller_run.experiment
    values = exp.model.layout.values(exp.p)
    lam = (scalar(values["lambda1"]), scalar(values["lambda2"]))
    return f"{gs.label} ({lam[0]:g}, {lam[1]:g})", lam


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
