"""Figures of ``workbench sensitivity`` (PNG): tornado charts of elasticities and
forward-mode time-series sensitivities, in the style of :mod:`workbench.reports.plots`."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes

from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.model.plant import TRACKED
from workbench.reports.canvas import save_figure, subplots
from workbench.reports.plots import FIGSIZE, SYMBOL
from workbench.sensitivity.results import COST, COST_KEYS, MetricSensitivities
from workbench.sensitivity.trajectory import TrajectorySensitivities

TORNADO_COST = "tornado_cost.png"
TORNADO_RMSE = "tornado_rmse.png"
TIME_SERIES = "time_sensitivities.png"
POSITIVE, NEGATIVE = "tab:red", "tab:blue"  # increasing the gain raises / lowers the metric

NEGLIGIBLE = 1e-9  # a curve below this fraction of its panel's largest is round-off of a structural zero
# A curve p·∂y/∂p above this multiple of max |y| is not a slope at the gain's scale but a tangent amplified
# at a kink (1e61 on the set-point study); a 1 % gain change moving y by 100x its size is implausible.
IMPLAUSIBLE = 1e4

Bars = Sequence[tuple[str, float]]  # (gain, elasticity), largest |elasticity| first


def draw_tornado(ax: Axes, bars: Bars, title: str, fontsize: float = 9) -> None:
    """Horizontal bars, the largest |elasticity| on top, red raises / blue lowers the metric."""
    if not bars:
        ax.text(0.5, 0.5, "no nonzero sensitivity", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title, fontsize=10)
        ax.set_yticks([])
        return
    names = [n for n, _ in bars][::-1]
    values = np.array([e for _, e in bars][::-1])
    y = np.arange(len(values))
    ax.barh(y, values, color=[POSITIVE if v > 0 else NEGATIVE for v in values], height=0.7)
    ax.set_yticks(y, names, fontsize=fontsize)
    ax.axvline(0.0, color="k", lw=0.8)
    span = float(np.max(np.abs(values))) or 1.0
    ax.set_xlim(-1.35 * span, 1.35 * span)
    for yi, v in zip(y, values):
        ax.text(
            v + (0.03 if v >= 0 else -0.03) * span,
            float(yi),
            f"{v:+.3g}",
            va="center",
            ha="left" if v >= 0 else "right",
            fontsize=fontsize - 1,
        )
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("elasticity ∂ln J/∂ln p", fontsize=9)
    ax.grid(True, axis="x", alpha=0.3)


def _bars(ms: MetricSensitivities, key: str, top: int) -> Bars:
    e = ms.elasticities[key]
    return [(s, float(e[ms.slots.index(s)])) for s in ms.top(top, key, nonzero=True)]


def plot_cost_tornado(ms: MetricSensitivities, top: int, path: Path) -> Path:
    """Top ``top`` elasticities of the tuning cost."""
    fig, ax = subplots(figsize=(8, 1.2 + 0.38 * max(top, 3)))
    draw_tornado(ax, _bars(ms, COST, top), f"Elasticities of the cost J = Σ RMSE (z m; φ, θ, ψ deg) = {ms.metrics[COST]:.4g}, top {top}")
    fig.text(0.99, 0.005, "red: raising the gain raises J; blue: lowers J", ha="right", va="bottom", fontsize=8)
    return save_figure(fig, path)


def plot_rmse_tornados(ms: MetricSensitivities, top: int, path: Path) -> Path:
    """One tornado per tracked channel's RMSE (2 x 2)."""
    fig, axes = subplots(2, 2, figsize=(FIGSIZE[0] + 1, 1.6 + 0.55 * max(top, 3)))
    fig.suptitle(f"Elasticities of the RMSE per channel, top {top}")
    for ax, key, ch in zip(axes.ravel(), COST_KEYS, TRACKED):
        draw_tornado(ax, _bars(ms, key, top), f"RMSE {SYMBOL[ch]} = {ms.metrics[key]:.4g} {DISPLAY_UNIT[ch]}", fontsize=8)
    return save_figure(fig, path)


def plot_time_series(ts: TrajectorySensitivities, path: Path) -> Path:
    """``p · ∂y/∂p`` of z, φ, θ, ψ over time, one curve per seeded gain (forward mode).

    A gain's curve is left out of a panel where it is zero up to round-off (per-axis gains act
    on their own axis only) or not trustworthy (not finite, or larger than ``IMPLAUSIBLE`` times the
    signal itself: the tangent amplified at a kink); each gain keeps its colour across panels.  A
    panel with nothing to draw says so, without a legend."""
    fig, axes = subplots(2, 2, figsize=FIGSIZE, sharex=True)
    fig.suptitle("Trajectory sensitivities p·∂y/∂p (change of y per relative change of the gain; forward AD)")
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, (c, ch) in zip(axes.ravel(), enumerate(TRACKED)):
        scaled = ts.scaled[:, c, :]
        signal = max(float(np.max(np.abs(ts.nominal[c]))), 1e-12)
        trusted = [j for j in range(len(ts.slots)) if np.all(np.isfinite(scaled[j])) and np.max(np.abs(scaled[j])) <= IMPLAUSIBLE * signal]
        peaks = {j: float(np.max(np.abs(scaled[j]))) for j in trusted}
        top = max(peaks.values(), default=0.0)
        shown = [j for j in trusted if peaks[j] > NEGLIGIBLE * max(top, 1e-300)]
        source = dict(zip(ts.slots, ts.sources or ("exact",) * len(ts.slots)))
        for j in shown:
            ax.plot(
                ts.t,
                scaled[j],
                lw=1.0,
                color=colours[j % len(colours)],
                label=f"{ts.slots[j]} = {ts.values[j]:.3g} ({source[ts.slots[j]]})",
            )
        untrusted, zero = len(ts.slots) - len(trusted), len(trusted) - len(shown)
        notes = ([f"{zero} gain(s) ≡ 0 here"] if zero else []) + ([f"{untrusted} not trustworthy"] if untrusted else [])
        if notes:  # above the panel, where no legend can cover it
            ax.set_title(", ".join(notes) + ", not drawn", loc="left", fontsize=7, color="0.4")
        if shown:
            ax.legend(loc="best", fontsize=7)
        else:
            empty = "nothing trustworthy to plot" if untrusted else "no seeded gain moves this channel"
            ax.text(0.5, 0.5, empty, ha="center", va="center", transform=ax.transAxes, fontsize=9, color="0.3")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_ylabel(f"p·∂{SYMBOL[ch]}/∂p [{DISPLAY_UNIT[ch]}]")
        ax.grid(True, alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    return save_figure(fig, path)


def sensitivity_figures(ms: MetricSensitivities, ts: TrajectorySensitivities | None, top: int, folder: Path) -> list[Path]:
    """Every figure of the command into ``folder``."""
    paths = [plot_cost_tornado(ms, top, folder / TORNADO_COST), plot_rmse_tornados(ms, top, folder / TORNADO_RMSE)]
    if ts is not None:
        paths.append(plot_time_series(ts, folder / TIME_SERIES))
    return paths
