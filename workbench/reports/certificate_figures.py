"""The figures of a certificate, drawn from its held-out runs (PNG).

``certificate_response.png``: each channel's nominal response and the min-max envelope over the draws
against its reference; ``certificate_inputs.png``: the inputs and the rotor thrusts against their
bounds and limits; ``certificate_requirements.png``: per constrained requirement the distribution over
the draws with its bound.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes

from workbench.analysis.certificate import Certificate, RequirementCertificate
from workbench.analysis.metrics import DISPLAY_SCALE
from workbench.analysis.montecarlo import MonteCarloRuns
from workbench.analysis.requirements import ROTORS, unit
from workbench.model.plant import TRACKED
from workbench.reports.canvas import save_figure, subplots
from workbench.reports.plots import CONTROL, SYMBOL
from workbench.simulation.result import Trajectory

FILES = ("certificate_response.png", "certificate_inputs.png", "certificate_requirements.png")
ENVELOPE: dict[str, Any] = {"facecolor": "tab:orange", "alpha": 0.3, "edgecolor": "tab:orange", "linewidth": 1.0}
BINS = 30


def certificate_figures(
    runs: MonteCarloRuns, nominal: Trajectory, certificate: Certificate, folder: Path, rotor_limits: tuple[float, float] | None = None
) -> list[Path]:
    """The three figures of :data:`FILES` in ``folder``; ``rotor_limits`` (T_min, T_max) in N, drawn when given."""
    folder.mkdir(parents=True, exist_ok=True)
    return [
        _responses(runs, nominal, folder / FILES[0]),
        _inputs(runs, nominal, certificate, rotor_limits, folder / FILES[1]),
        _distributions(runs, certificate, folder / FILES[2]),
    ]


def _band(ax: Axes, runs: MonteCarloRuns, row: str, scale: float, offset: np.ndarray | float = 0.0) -> None:
    i = runs.rows.index(row)
    if runs.envelope_runs[i]:
        low, high = scale * runs.envelope_low[i] + offset, scale * runs.envelope_high[i] + offset
        ax.fill_between(runs.t, low, high, label=f"envelope of {int(runs.envelope_runs[i])} draws", **ENVELOPE)


def _responses(runs: MonteCarloRuns, nominal: Trajectory, path: Path) -> Path:
    fig, axes = subplots(2, 2, figsize=(10, 6.5), sharex=True)
    fig.suptitle("Responses on the held-out draws: nominal, and the envelope over the draws")
    for ax, ch in zip(axes.ravel(), TRACKED):
        k = DISPLAY_SCALE[ch]
        ref = k * np.asarray(nominal[f"ref_{ch}"])
        _band(ax, runs, f"err_{ch}", k, ref)  # err = x - ref: the response envelope is ref + the error envelope
        ax.plot(nominal.t, k * np.asarray(nominal[ch]), color="tab:blue", lw=1.0, label="nominal run (the study's disturbances)")
        ax.plot(nominal.t, ref, "k--", lw=0.9, label="reference")
        ax.set_ylabel(f"{SYMBOL[ch]} [{'m' if ch == 'z' else 'deg'}]")
        _finish(ax)
    for ax in axes[1]:
        ax.set_xlabel("t [s]")
    return save_figure(fig, path)


def _bounds_of(certificate: Certificate, names: tuple[str, ...]) -> list[tuple[float, str]]:
    """Horizontal lines for the constrained peaks and minima of ``names``: (value, label)."""
    out = []
    for r in certificate.requirements:
        fam, _, ch = r.constraint.name.partition(".")
        if ch in names and fam in ("peak", "min"):
            for v in (r.constraint.max, r.constraint.min):
                if v is not None:
                    out.append((v, f"{r.constraint.name} {r.constraint.describe()}"))
                    if fam == "peak" and ch != "uF" and ch != "rotor":
                        out.append((-v, ""))  # peak |u| of a torque bounds both signs
    return out


def _inputs(runs: MonteCarloRuns, nominal: Trajectory, certificate: Certificate, limits: tuple[float, float] | None, path: Path) -> Path:
    fig, axes = subplots(3, 2, figsize=(11, 9), sharex=True)
    fig.suptitle("Inputs and rotor thrusts on the held-out draws, against their bounds and limits")
    panels = [CONTROL[c] for c in TRACKED]
    for ax, u in zip(axes.ravel(), panels):
        if u in runs.rows:
            _band(ax, runs, u, 1.0)
        if u in nominal.names:
            ax.plot(nominal.t, nominal[u], color="tab:blue", lw=0.8, label="nominal run")
        for v, label in _bounds_of(certificate, (u,)):
            ax.axhline(v, color="tab:red", lw=1.0, ls="--", label=label or None)
        ax.set_ylabel(f"{u} [{unit('peak.' + u)}]")
        _finish(ax)
    ax = axes.ravel()[4]
    present = [r for r in ROTORS if r in runs.rows]
    if present:
        idx = [runs.rows.index(r) for r in present]
        low, high = runs.envelope_low[idx].min(axis=0), runs.envelope_high[idx].max(axis=0)
        ax.fill_between(runs.t, low, high, label=f"envelope of {', '.join(present)} over the draws", **ENVELOPE)
        for r in present:
            ax.plot(nominal.t, nominal[r], lw=0.6, label=f"{r}, nominal")
    if limits is not None:
        for v, label in zip(limits, ("T_min", "T_max")):
            ax.axhline(v, color="k", lw=1.0, ls="-.", label=f"{label} = {v:.3g} N")
    for v, label in _bounds_of(certificate, ("rotor",)):
        ax.axhline(v, color="tab:red", lw=1.0, ls="--", label=label)
    ax.set_ylabel("rotor thrust [N]")
    _finish(ax)
    axes.ravel()[5].axis("off")
    for ax in axes[2]:
        ax.set_xlabel("t [s]")
    return save_figure(fig, path)


def _histogram(ax: Axes, r: RequirementCertificate, values: list[float]) -> None:
    c = r.constraint
    if values:
        ends = [*values, *(v for v in (c.max, c.min) if v is not None)]
        lo, hi = min(ends), max(ends)
        pad = 0.02 * (hi - lo) if hi > lo else max(1e-3, 0.05 * abs(hi))
        ax.hist(values, bins=np.linspace(lo - pad, hi + pad, BINS + 1).tolist(), color="tab:blue", alpha=0.7, label="draws")
    for v in (c.max, c.min):
        if v is not None:
            ax.axvline(v, color="tab:red", lw=1.5, ls="--", label=f"bound {v:g}")
    verdict = "certified" if r.certified else "NOT certified"
    ax.set_title(f"{c.name}: {r.passes}/{r.draws} pass, lower bound {r.lower_bound:.3f} vs {r.probability:g} ({verdict})", fontsize=8)
    ax.set_xlabel(f"{c.name} [{unit(c.name)}]")
    ax.set_ylabel("draws")
    _finish(ax)


def _distributions(runs: MonteCarloRuns, certificate: Certificate, path: Path) -> Path:
    reqs = certificate.requirements
    cols = 2 if len(reqs) > 1 else 1
    rows = max(1, math.ceil(len(reqs) / cols))
    fig, axes = subplots(rows, cols, figsize=(11, 2.8 * rows + 0.6), squeeze=False)
    fig.suptitle(f"Constrained requirements over {certificate.draws} held-out draws (confidence {certificate.confidence:g})")
    flat = axes.ravel()
    for ax, r in zip(flat, reqs):
        values = [
            float(v)
            for run in runs.per_run
            if run.get("requirements") is not None
            for v in (run["requirements"].get(r.constraint.name),)
            if v is not None and math.isfinite(v)
        ]
        _histogram(ax, r, values)
    for ax in flat[len(reqs) :]:
        ax.axis("off")
    return save_figure(fig, path)


def _finish(ax: Axes) -> None:
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=7)
