"""The JSON records of a reproduction: ``results.json`` (every number) and ``timings.json`` (wall times, machine).

``results.json`` is committed: its numbers are rounded to :data:`~workbench.paper.digits.RESULTS_DIGITS`
significant digits and it names no machine, so a rerun elsewhere rewrites the same file; what differs from one
run or machine to the next goes to ``timings.json`` (not committed).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from workbench.analysis.comparison import compare_record
from workbench.paper.digits import RESULTS_DIGITS, rounded
from workbench.paper.flight_conditions import reproduce_conditions
from workbench.paper.numbers import TABLE1
from workbench.paper.reproduction import SWEEP_TOLERANCE, GainSet, Reproduction, requirement_values
from workbench.provenance import machine, portable_provenance
from workbench.study.flight import conditions_toml


def _gain_set(s: GainSet) -> dict[str, Any]:
    record = {k: v for k, v in compare_record(s.study, s.runs, TABLE1).items() if k != "timing"}
    record["provenance"] = None  # in place, after the rounding: the command line stays as typed
    record = rounded(
        {
            **record,
            "residual_after_transient": s.residuals,
            "requirements": requirement_values(s),
            "discretisation": {k: e.record() for k, e in s.discretisation.items()},
        },
        RESULTS_DIGITS,
    )
    record["provenance"] = portable_provenance(s.study.sha256, gains_file=s.study.gains_file)
    return record


def results_record(rep: Reproduction) -> dict[str, Any]:
    """Every number of the report, for results.json; wall times go to :func:`timings_record` instead, so
    that running the reproduction again rewrites results.json only if a result changed.
    """
    gain_sets = {s.label: _gain_set(s) for s in rep.gain_sets}  # rounded already
    record = {
        "montecarlo": {
            label: {
                "runs": len(r.per_run),
                "seed": rep.seed,
                "metrics": r.summary(),
                "failed": r.failed,
                **({"discretisation": rep.montecarlo_discretisation[label].record()} if label in rep.montecarlo_discretisation else {}),
            }
            for label, r in rep.montecarlo.items()
        },
        "filter_sweep": None
        if rep.sweep is None
        else {
            "lambda1": rep.sweep.lambda1.tolist(),
            "lambda2": rep.sweep.lambda2.tolist(),
            "residual_m": np.where(np.isfinite(rep.sweep.residual), rep.sweep.residual, np.array(None)).tolist(),
            "routh_stable": rep.sweep.stable_linear().tolist(),
            "agreement": rep.sweep.agreement(SWEEP_TOLERANCE),
            "tolerance_m": SWEEP_TOLERANCE,
        },
        "flight_conditions": {
            "conditions": conditions_toml(reproduce_conditions(rep.gain_sets[0].study)),
            "seed": rep.seed,
            "notes": list(rep.flight_notes),
            "gain_sets": {g.label: g.record() for g in rep.flight},
        },
    }
    return {
        "gain_sets": gain_sets,
        **rounded(record, RESULTS_DIGITS),
        "provenance": portable_provenance(rep.gain_sets[0].study.sha256, seed=rep.seed, gains_file=rep.gains_file),
    }


def timings_record(rep: Reproduction, **stages_s: float) -> dict[str, Any]:
    """Wall times of every stage (``stages_s``: more stages, e.g. the report's rendering), of each
    controller's build and warm run, and the machine they were measured on (``timings.json``).
    """
    return {
        "stages_s": {**rep.timings, **stages_s},
        "runs": {s.label: {k: {"build_s": r.build_s, "simulate_s": r.simulate_s} for k, r in s.runs.items()} for s in rep.gain_sets},
        "machine": machine(),
    }
