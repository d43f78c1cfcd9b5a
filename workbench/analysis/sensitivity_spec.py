"""Compatibility alias: the ``[sensitivity]`` section moved to :mod:`workbench.study.sensitivity_spec`.

The study schema parses it, so it sits in the study layer, below this package (tests/test_layers.py);
this module keeps the old import path working.
"""

from __future__ import annotations

from workbench.study.sensitivity_spec import (
    EXACT,
    FIELDS,
    LINEARISED,
    LINEARISED_WIDTHS,
    METHODS,
    REPORTED_WIDTHS,
    SMOOTHED,
    SMOOTHING_WIDTHS,
    SensitivitySpec,
    SensitivitySpecError,
    parse_sensitivity,
)

__all__ = [
    "EXACT",
    "FIELDS",
    "LINEARISED",
    "LINEARISED_WIDTHS",
    "METHODS",
    "REPORTED_WIDTHS",
    "SMOOTHED",
    "SMOOTHING_WIDTHS",
    "SensitivitySpec",
    "SensitivitySpecError",
    "parse_sensitivity",
]
