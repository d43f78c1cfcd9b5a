"""Figures of simulated runs (PNG): Figures 2-6 of the paper, one 2x2 panel each.

Every figure takes labelled trajectories, so one scheme or a comparison of
several plot the same way.  Angles and rates are shown in degrees, z in metres.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.analysis.montecarlo import MonteCarloRuns
from workbench.model.plant import TRACKED
from workbench.reports.canvas import save_figure, subplots
from workbench.simulation.result import Trajectory

SYMBOL = {"z": "z", "phi": "φ", "theta": "θ", "psi": "ψ"}
FIGSIZE = (10, 6.5)
Panel = Callable[[str], str]  # channel -> signal name


@dataclass(frozen=True)
class Figure:
    """One 2x2 figure over the tracked channels."""

    file: str
    title: str  # without the paper's figure number
    signal: Panel
    ylabel: Callable[[str], str]
    scale: Callable[[str], float]
    reference: Panel | None = None  # drawn once, black dashed
    reference_label: str = "reference"
    zero_line: bool = False
    paper_figure: str = ""  # "Fig. 2": appended to the title for the paper's own scenario only

    def heading(self, paper: bool) -> str:
        return f"{self.title} ({self.paper_figure})" if paper and self.paper_figure else self.title


def _deg(ch: str) -> float:
    return DISPLAY_SCALE[ch]


def _unit(ch: str, lin: str, ang: str) -> str:
    return lin if ch == "z" else ang


CONTROL = {"z": "uF", "phi": "u1", "theta": "u2", "psi": "u3"}
RATE = {"z": "zdot", "phi": "phidot", "theta": "thetadot", "psi": "psidot"}

TRACKING = Figure(
    "tracking.png",
    "Trajectory / attitude tracking",
    lambda c: c,
    lambda c: f"{SYMBOL[c]} [{_unit(c, 'm', 'deg')}]",
    _deg,
    reference=lambda c: f"ref_{c}",
    paper_figure="Fig. 2",
)
ERRORS = Figure(
    "errors.png",
    "Tracking errors, state − reference",
    lambda c: f"err_{c}",
    lambda c: f"e_{SYMBOL[c]} [{_unit(c, 'm', 'deg')}]",
    _deg,
    zero_line=True,
    paper_figure="Fig. 3",
)
VELOCITIES = Figure(
    "velocities.png",
    "Linear / angular velocity",
    lambda c: RATE[c],
    lambda c: f"d{SYMBOL[c]}/dt [{_unit(c, 'm/s', 'deg/s')}]",
    _deg,
    reference=lambda c: f"dref_{c}",
    reference_label="reference rate",
    paper_figure="Fig. 4",
)
CONTROLS = Figure(
    "controls.png",
    "Control inputs",
    lambda c: CONTROL[c],
    lambda c: f"{CONTROL[c]} [{_unit(c, 'N', 'N·m')}]",
    lambda c: 1.0,
    paper_figure="Fig. 5",
)
ESTIMATES = Figure(
    "estimates.png",
    "ESO estimates against the true lumped disturbance",
    lambda c: f"est_{c}",
    lambda c: f"{SYMBOL[c]} channel [{_unit(c, 'm/s²', 'rad/s²')}]",
    lambda c: 1.0,
    reference=lambda c: f"dist_{c}",
    reference_label="true disturbance",
)
OBSERVATION = Figure(
    "observation_errors.png",
    "ESO observation errors, estimate − true",
    lambda c: f"obs_err_{c}",
    lambda c: f"{SYMBOL[c]} channel [{_unit(c, 'm/s²', 'rad/s²')}]",
    lambda c: 1.0,
    zero_line=True,
    paper_figure="Fig. 6",
)
PAPER_FIGURES = (TRACKING, ERRORS, VELOCITIES, CONTROLS, ESTIMATES, OBSERVATION)


def plot(
    fig_spec: Figure, runs: Mapping[str, Trajectory], folder: Path, diverged: Mapping[str, float | None] | None = None, paper: bool = False
) -> Path:
    """Draw ``fig_spec`` for every labelled run into ``folder``.

    ``diverged``: label -> the time that run left the domain; it is drawn up to that time, with a
    vertical line there.  ``paper``: the paper's own scenario (titles cite its figure numbers).
    Example: ``plot(TRACKING, {"ntsm-dsc": tr}, Path("plots"), diverged={"ntsm-dsc": 4.2})``.
    """
    fig, axes = subplots(2, 2, figsize=FIGSIZE, sharex=True)
    fig.suptitle(fig_spec.heading(paper))
    first = next(iter(runs.values()))
    ends = {label: (diverged or {}).get(label) for label in runs}
    for ax, ch in zip(axes.ravel(), TRACKED):
        k = fig_spec.scale(ch)
        if fig_spec.reference is not None:
            ax.plot(first.t, k * first[fig_spec.reference(ch)], "k--", lw=1.2, label=fig_spec.reference_label)
        for label, tr in runs.items():
            shown = slice(None) if ends[label] is None else tr.t <= ends[label]
            (line,) = ax.plot(tr.t[shown], k * tr[fig_spec.signal(ch)][shown], lw=1.0, label=label)
            if ends[label] is not None:
                ax.axvline(ends[label], color=line.get_color(), ls=":", lw=1.5, label=f"{label}: diverged at t = {ends[label]:g} s")
        if fig_spec.zero_line:
            ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlim(first.t[0], first.t[-1])  # the whole horizon, also when a run stops early
        ax.set_ylabel(fig_spec.ylabel(ch))
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    return save_figure(fig, folder / fig_spec.file)


def plot_envelope(
    signal: Callable[[str], str], res: MonteCarloRuns, title: str, ylabel: Callable[[str], str], scale: Callable[[str], float], path: Path
) -> Path:
    """Monte Carlo: the kept runs thin, and the min-max envelope over every run shaded and outlined."""
    fig, axes = subplots(2, 2, figsize=FIGSIZE, sharex=True)
    fig.suptitle(title)
    t = res.t
    for ax, ch in zip(axes.ravel(), TRACKED):
        row = res.rows.index(signal(ch))
        k = scale(ch)
        y = k * res.signals[:, row, :]
        finite = np.all(np.isfinite(y), axis=1)
        for i, line in enumerate(y[finite]):
            ax.plot(t, line, lw=0.4, alpha=0.35, color="tab:blue", label=f"{int(finite.sum())} runs drawn" if i == 0 else None)
        if res.envelope_runs[row]:
            ax.fill_between(
                t,
                k * res.envelope_low[row],
                k * res.envelope_high[row],
                facecolor="tab:orange",
                alpha=0.3,
                edgecolor="tab:orange",
                linewidth=1.0,
                label=f"envelope (min-max) of {int(res.envelope_runs[row])} runs",
            )
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(ylabel(ch))
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="best", fontsize=8)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    return save_figure(fig, path)


def montecarlo_figures(res: MonteCarloRuns, folder: Path, paper: bool = False) -> list[Path]:
    """Figures 7 and 8: tracking and observation errors of every run, with their envelope (``paper``: the
    titles cite the paper's figure numbers)."""
    cite = {n: f" (Fig. {n})" if paper else "" for n in (7, 8)}
    return [
        plot_envelope(
            lambda c: f"err_{c}",
            res,
            f"Monte Carlo tracking errors{cite[7]}",
            lambda c: f"e_{c} [{'m' if c == 'z' else 'deg'}]",
            _deg,
            folder / "mc_tracking_errors.png",
        ),
        plot_envelope(
            lambda c: f"obs_err_{c}",
            res,
            f"Monte Carlo observation errors{cite[8]}",
            OBSERVATION.ylabel,
            lambda c: 1.0,
            folder / "mc_observation_errors.png",
        ),
    ]
