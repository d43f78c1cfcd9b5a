"""``workbench sensitivity`` as a use case: :func:`analyse` a study into a :class:`SensitivityResult`, whose
:meth:`~SensitivityResult.to_json` is the command's ``--json`` record.

>>> Timing(1.0, 0.1, 0.5, 0.4, 0.1, 0.0, 0.0).record()["cost_gradient_forward_runs"]
4.0
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from workbench.analysis.memory import check_horizon, check_sensitivity
from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.control.base import has_kinks
from workbench.model.plant import TRACKED
from workbench.provenance import provenance
from workbench.sensitivity.analysis import SensitivityAnalysis
from workbench.sensitivity.results import (
    COST,
    COST_KEYS,
    KEYS,
    TIME_SERIES_COST_GAINS,
    MetricSensitivities,
    reported_slots,
    time_series_slots,
)
from workbench.sensitivity.trajectory import TrajectorySensitivities
from workbench.simulation.domain import check_domain
from workbench.study.build import build_experiment
from workbench.study.schema import Study
from workbench.study.sensitivity_spec import EXACT, METHODS, SensitivitySpec

DEFAULT_TOP = 10  # gains in the table and the tornado figures; the time series seed at most TIME_SERIES_COST_GAINS
FD_NOTE = (
    "exact gradients are derivatives of the simulated (discrete) map; sign() and |x|^b (b<1) terms make "
    "the cost piecewise smooth with many kinks (the number of sign switches of the ESO/filter errors "
    "changes with a gain), so a central finite difference whose step spans several kinks can disagree"
)
COST_NOTE = (
    "sum over channels of RMSE, z in m, angles in deg (weights 1 on rmse.z, rmse.phi, rmse.theta, rmse.psi); effort = sum of effort.*"
)


def available_threads() -> int:
    """The CPUs this process may run on."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


@dataclass(frozen=True)
class Timing:
    """Wall times (s) of one analysis, each measured once."""

    build_s: float  # the experiment and the compiled metrics and gradient functions
    simulate_s: float  # one simulation (the domain check)
    gradient_s: float  # every gradient, the cost's included
    cost_gradient_s: float  # the cost gradient's sweeps
    metrics_forward_s: float  # one forward run of the metrics, in a kept buffer as the sweeps
    forward_build_s: float  # building the forward-mode time series
    forward_run_s: float  # evaluating them

    @property
    def cost_gradient_forward_runs(self) -> float:
        """The cost gradient's cost in forward runs."""
        return self.cost_gradient_s / self.metrics_forward_s

    def record(self) -> dict[str, float]:
        return {
            "build_s": self.build_s,
            "simulate_s": self.simulate_s,
            "gradient_s": self.gradient_s,
            "cost_gradient_s": self.cost_gradient_s,
            "metrics_forward_s": self.metrics_forward_s,
            "cost_gradient_forward_runs": self.cost_gradient_forward_runs,
            "forward_build_s": self.forward_build_s,
            "forward_run_s": self.forward_run_s,
        }


def _number(x: float) -> float | None:
    """JSON number, ``null`` for NaN / inf (undefined elasticities)."""
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class SensitivityResult:
    """The sensitivities of one study: reported gradients with their verdicts, elasticities, the time series
    of the top gains, the timings and what produced them."""

    study: Study
    controller: str  # its kind
    sensitivities: MetricSensitivities
    time_series: TrajectorySensitivities | None  # None: no gain of nonzero effect to seed
    timing: Timing
    plant: bool  # the plant's parameters are among the slots
    kinks: bool  # the controller has sign() or |x|^b terms (control.base.has_kinks)
    provenance: Mapping[str, Any]

    @property
    def finite_difference_note(self) -> str | None:
        """Why a finite difference may disagree with the exact gradient (None for a smooth controller)."""
        return FD_NOTE if self.kinks else None

    def to_json(self) -> dict[str, Any]:
        """The ``workbench sensitivity --json`` record."""
        ms, ts = self.sensitivities, self.time_series

        def by_slot(table: Mapping[str, np.ndarray]) -> dict[str, dict[str, float | None]]:
            return {k: {s: _number(v) for s, v in zip(ms.slots, table[k])} for k in KEYS}

        peaks = (
            {}
            if ts is None
            else {s: {c: float(np.max(np.abs(ts.scaled[j, i]))) for i, c in enumerate(TRACKED)} for j, s in enumerate(ts.slots)}
        )
        notes: dict[str, Any] = {
            "cost": COST_NOTE,
            "elasticity": "p/J dJ/dp; null where J = 0, p = 0 or the gradient is null (unreliable)",
            "gradients": "null where the verdict is unreliable; verdicts[key][gain] = {status, source, reason}",
            "null_elasticities": [{"metric": k, "gain": s, "reason": r} for k, s, r in ms.undefined()],
        }
        if self.finite_difference_note is not None:
            notes["finite_differences"] = self.finite_difference_note
        return {
            "study": self.study.name,
            "controller": self.controller,
            "duration_s": self.study.simulation.duration,
            "method": dict(ms.method),
            "gradients": by_slot(ms.gradients),
            "verdicts": {k: {s: v.record() for s, v in zip(ms.slots, ms.verdicts[k])} for k in KEYS},
            "trustworthy": {k: float(np.mean(np.isfinite(ms.gradients[k]))) for k in KEYS},
            "elasticities": by_slot(ms.elasticities),
            "metrics": {k: _number(ms.metrics[k]) for k in KEYS},
            "values": {s: float(v) for s, v in zip(ms.slots, ms.values)},
            "ranking": [[s, e] for s, e in ms.ranking(COST)],
            "time_series": {
                "gains": [] if ts is None else list(ts.slots),
                "peak_abs_p_dy_dp": peaks,
                "units": {c: DISPLAY_UNIT[c] for c in TRACKED},
            },
            "timing": self.timing.record(),
            "notes": notes,
            "provenance": dict(self.provenance),
        }


def seed_sources(ms: MetricSensitivities, seeds: tuple[str, ...]) -> tuple[str, ...]:
    """Per seed, the loop its curve comes from: the source of its first trustworthy verdict (cost, then rmse.*)."""
    out = []
    for s in seeds:
        j = ms.slots.index(s)
        sources = [src for k in (COST, *COST_KEYS) if ms.verdicts[k][j].ok and (src := ms.verdicts[k][j].source) is not None]
        out.append(sources[0] if sources else EXACT)
    return tuple(out)


def analyse(
    study: Study, *, plant: bool = False, top: int = DEFAULT_TOP, method: str | None = None, threads: int | None = None
) -> SensitivityResult:
    """The sensitivities of ``study``'s controller gains (and of the plant's parameters with ``plant``): every
    metric's and the tuning cost's reported gradient with its verdict, and the forward-mode time series of the
    top ``min(top, TIME_SERIES_COST_GAINS)`` gains.  ``method``: the study's ``[sensitivity]`` method if None
    (its widths apply to it only); ``threads``: all available CPUs if None.  A diverging run raises
    :class:`~workbench.simulation.domain.DivergenceError`."""
    spec = study.sensitivity or SensitivitySpec()
    chosen = method or spec.method
    if chosen not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {chosen!r}")
    threads = threads or available_threads()
    check_horizon(study, "sensitivity")
    t0 = time.perf_counter()
    exp = build_experiment(study)
    check_sensitivity(exp)
    analysis = SensitivityAnalysis(exp, method=chosen, widths=spec.widths if chosen == spec.method else None)
    build_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    check_domain(exp.simulation.run(exp.x0, exp.p, exp.w))  # gradients of a diverged run mean nothing
    simulate_s = time.perf_counter() - t0
    ms = analysis.metric_sensitivities(reported_slots(exp, plant=plant), threads=threads)
    seeds = time_series_slots(ms, min(top, TIME_SERIES_COST_GAINS))
    ts = analysis.trajectory_sensitivities(seeds, threads=threads, sources=seed_sources(ms, seeds)) if seeds else None
    t0 = time.perf_counter()
    analysis.forward_run()
    forward_s = time.perf_counter() - t0
    timing = Timing(
        build_s,
        simulate_s,
        ms.gradient_s,
        ms.cost_gradient_s,
        forward_s,
        0.0 if ts is None else ts.forward_build_s,
        0.0 if ts is None else ts.forward_run_s,
    )
    return SensitivityResult(
        study, exp.kind, ms, ts, timing, plant, has_kinks(exp.model.controller), provenance(study.sha256, gains_file=study.gains_file)
    )
