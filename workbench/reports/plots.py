"""Figures of simulated runs (PNG), one function per figure.

Every function takes labelled trajectories, so one scheme or a comparison of
several plot the same way.  Angles are shown in degrees, z in metres.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)

from workbench.analysis.metrics import DISPLAY_SCALE, DISPLAY_UNIT  # noqa: E402
from workbench.model.plant import TRACKED  # noqa: E402
from workbench.simulation.result import Trajectory  # noqa: E402

LABELS = {"z": "z", "phi": "φ", "theta": "θ", "psi": "ψ"}
FIGSIZE = (10, 6.5)
DPI = 130


def _panels(title: str):
    fig, axes = plt.subplots(2, 2, figsize=FIGSIZE, sharex=True)
    fig.suptitle(title)
    return fig, axes.ravel()


def _save(fig, path: Path) -> Path:
    for ax in fig.axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def plot_tracking(runs: Mapping[str, Trajectory], path: Path) -> Path:
    """Tracked channels against their references (Figure 2)."""
    fig, axes = _panels("Trajectory / attitude tracking")
    first = next(iter(runs.values()))
    for ax, ch in zip(axes, TRACKED):
        k = DISPLAY_SCALE[ch]
        ax.plot(first.t, k * first[f"ref_{ch}"], "k--", lw=1.2, label="reference")
        for label, tr in runs.items():
            ax.plot(tr.t, k * tr[ch], lw=1.0, label=label)
        ax.set_ylabel(f"{LABELS[ch]} [{DISPLAY_UNIT[ch]}]")
        ax.legend(loc="best", fontsize=8)
    for ax in axes[2:]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)


def plot_errors(runs: Mapping[str, Trajectory], path: Path) -> Path:
    """Tracking errors state - reference (Figure 3)."""
    fig, axes = _panels("Tracking errors (state − reference)")
    for ax, ch in zip(axes, TRACKED):
        k = DISPLAY_SCALE[ch]
        for label, tr in runs.items():
            ax.plot(tr.t, k * tr[f"err_{ch}"], lw=1.0, label=label)
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"e_{LABELS[ch]} [{DISPLAY_UNIT[ch]}]")
        ax.legend(loc="best", fontsize=8)
    for ax in axes[2:]:
        ax.set_xlabel("t [s]")
    return _save(fig, path)
