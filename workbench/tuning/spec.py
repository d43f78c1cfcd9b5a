"""Compatibility alias: the ``[tuning]`` section moved to :mod:`workbench.study.tuning_spec`.

The study schema parses it, so it sits in the study layer, below this package (tests/test_layers.py);
this module keeps the old import path working.
"""

from __future__ import annotations

from workbench.study.tuning_spec import (
    BOUND_FIELDS,
    FIELDS,
    MAX_REFINE_STARTS,
    MAX_TRIALS,
    OBJECTIVES,
    RANGE_FIELDS,
    RATIO_FIELDS,
    ROBUST_FIELDS,
    SAMPLERS,
    SETTINGS_FIELDS,
    Constraint,
    GainRange,
    RobustSpec,
    TuningSpec,
    TuningSpecError,
    parse_tuning,
)

__all__ = [
    "BOUND_FIELDS",
    "FIELDS",
    "MAX_REFINE_STARTS",
    "MAX_TRIALS",
    "OBJECTIVES",
    "RANGE_FIELDS",
    "RATIO_FIELDS",
    "ROBUST_FIELDS",
    "SAMPLERS",
    "SETTINGS_FIELDS",
    "Constraint",
    "GainRange",
    "RobustSpec",
    "TuningSpec",
    "TuningSpecError",
    "parse_tuning",
]
