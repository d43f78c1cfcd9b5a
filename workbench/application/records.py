"""The JSON records of a reproduction: ``results.json`` (every number) and ``timings.json`` (wall times)."""

from __future__ import annotations

from typing import Any

import numpy as np

from workbench.analysis.comparison import compare_record
from workbench.analysis.flight_check import reproduce_conditions
from workbench.analysis.reproduction import SWEEP_TOLERANCE, Reproduction, requirement_values
from workbench.study.flight import conditions_toml


def results_record(rep: Reproduction) -> dict[str, Any]:
    """Every number of the report, for results.json; wall times go to :func:`timings_record` instead, so
    that running the reproduction again on the same code rewrites results.json only if a result changed.

    >>> sorted(results_record(rep))  # doctest: +SKIP
    ['filter_sweep', 'flight_conditions', 'gain_sets', 'montecarlo']
    """
    return {
        "gain_sets": {
            s.label: {**{k: v for k, v in compare_record(s.study, s.runs).items() if k != "timing"},
                      "residual_after_transient": s.residuals, "requirements": requirement_values(s),
                      "discretisation": {k: e.record() for k, e in s.discretisation.items()}}
            for s in rep.gain_sets
        },
        "montecarlo": {
            label: {"runs": len(r.per_run), "seed": rep.seed, "metrics": r.summary(), "failed": r.failed,
                    **({"discretisation": rep.montecarlo_discretisation[label].record()}
                       if label in rep.montecarlo_discretisation else {})}
            for label, r in rep.montecarlo.items()
        },
        "filter_sweep": None if rep.sweep is None else {
            "lambda1": rep.sweep.lambda1.tolist(), "lambda2": rep.sweep.lambda2.tolist(),
            "residual_m": np.where(np.isfinite(rep.sweep.residual), rep.sweep.residual, np.array(None)).tolist(),
            "routh_stable": rep.sweep.stable_linear().tolist(),
            "agreement": rep.sweep.agreement(SWEEP_TOLERANCE), "tolerance_m": SWEEP_TOLERANCE,
        },
        "flight_conditions": {
            "conditions": conditions_toml(reproduce_conditions(rep.gain_sets[0].study)),
            "seed": rep.seed, "notes": list(rep.flight_notes),
            "gain_sets": {g.label: g.record() for g in rep.flight},
        },
    }


def timings_record(rep: Reproduction, **stages_s: float) -> dict[str, Any]:
    """Wall times of every stage (``stages_s``: more stages, e.g. the report's rendering) and of each
    controller's build and warm run (``timings.json``).

    >>> timings_record(rep, report=1.5)["stages_s"]["report"]  # doctest: +SKIP
    1.5
    """
    return {"stages_s": {**rep.timings, **stages_s},
            "runs": {s.label: {k: {"build_s": r.build_s, "simulate_s": r.simulate_s} for k, r in s.runs.items()}
                     for s in rep.gain_sets}}
