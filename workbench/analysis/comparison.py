"""Both controllers of a study on the same scenario, and the record of the comparison against a printed table."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from workbench.analysis.run import RunResult, run_study
from workbench.control.registry import Labels
from workbench.model.plant import TRACKED
from workbench.provenance import provenance
from workbench.study.schema import Study

# metric -> channel -> value
Metrics = Mapping[str, Mapping[str, float]]

# kind -> display label, read from each controller class (its ``label``) when looked up
LABELS = Labels()


def ratios(ours: Mapping[str, Metrics], paper: Mapping[str, Metrics]) -> dict[str, dict[str, dict[str, float]]]:
    """ours / paper per scheme, metric and channel (schemes present in both).

    Example::

        >>> one = {"mae": dict.fromkeys(TRACKED, 2.0), "rmse": dict.fromkeys(TRACKED, 4.0)}
        >>> two = {"mae": dict.fromkeys(TRACKED, 1.0), "rmse": dict.fromkeys(TRACKED, 2.0)}
        >>> ratios({"a": one}, {"a": two})["a"]["rmse"]["z"]
        2.0
    """
    return {
        kind: {m: {c: ours[kind][m][c] / paper[kind][m][c] for c in TRACKED} for m in ("mae", "rmse")} for kind in ours if kind in paper
    }


BASELINE_SUFFIX = " (baseline)"  # the baseline's key when it is the controller's own kind (other gains)


def run_keys(study: Study) -> tuple[str, str]:
    """The keys of :func:`compare`'s result: the two kinds, the baseline's suffixed when they are equal.

    >>> from workbench.study.schema import load_study
    >>> run_keys(load_study("paper"))
    ('ntsm-dsc', 'ftdsc')
    """
    ours, base = study.controller.kind, study.role("baseline").kind
    return ours, base + BASELINE_SUFFIX if base == ours else base


def compare(study: Study) -> dict[str, RunResult]:
    """Both controllers of ``study`` on the same scenario, keyed by :func:`run_keys` (a controller can be
    compared with itself under other gains: both runs are kept)."""
    keys = run_keys(study)
    return dict(zip(keys, (run_study(study, "controller"), run_study(study, "baseline"))))


def compare_record(study: Study, runs: Mapping[str, RunResult], paper: Mapping[str, Metrics]) -> dict[str, Any]:
    """The JSON record of a comparison: our metrics, the printed ones (``paper``, by kind) and our ratios to them."""
    ours = {k: r.metrics for k, r in runs.items()}
    return {
        "study": study.name,
        "controllers": list(runs),
        "metrics": ours,
        "paper": dict(paper),
        "ratio": ratios(ours, paper),
        "timing": {k: {"build_s": r.build_s, "simulate_s": r.simulate_s} for k, r in runs.items()},
        "diverged": {k: r.summary()["diverged"] for k, r in runs.items()},
        "provenance": provenance(study.sha256, gains_file=study.gains_file),
    }
