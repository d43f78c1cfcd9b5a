"""The ``[sensitivity]`` section of a study: the method and smoothing widths of the reported gradients.

``method`` is ``linearised`` (default), ``smoothed`` or ``exact``; ``widths`` the smoothing width, or
``[check, width]``.  Reference: docs/study-files.md and docs/sensitivities.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from workbench.model.parameters import suggest

EXACT, SMOOTHED, LINEARISED = "exact", "smoothed", "linearised"
METHODS: tuple[str, ...] = (LINEARISED, SMOOTHED, EXACT)
FIELDS = ("method", "widths")
# The width continuation of the refinement (tuning/refine.py), wide then narrow (units of each smoothed
# argument: m, rad, and their rates).
SMOOTHING_WIDTHS: tuple[float, float] = (1e-3, 3e-4)
# The width of the reported surrogate gradient: over the sensitivity audit's corpus of studies, the only
# width of the scan 1e-5 .. 3e-3 at which no reported number is > 25 % off the secants of the unmodified
# loop (docs/sensitivities.md).
REPORTED_WIDTHS: tuple[float, ...] = (1e-3,)
# The width of the linearised estimate: the same criterion, over the scan 1e-5 .. 1e-2.
LINEARISED_WIDTHS: tuple[float, ...] = (3e-4,)
DEFAULT_WIDTHS: dict[str, tuple[float, ...]] = {LINEARISED: LINEARISED_WIDTHS, SMOOTHED: REPORTED_WIDTHS, EXACT: REPORTED_WIDTHS}


class SensitivitySpecError(ValueError):
    def __init__(self, field: str, rule: str) -> None:
        super().__init__(rule)
        self.field, self.rule = field, rule


@dataclass(frozen=True)
class SensitivitySpec:
    method: str = LINEARISED
    widths: tuple[float, ...] = LINEARISED_WIDTHS  # (width,) or (check, width)


def parse_sensitivity(table: Mapping[str, Any]) -> SensitivitySpec:
    """Validate a ``[sensitivity]`` table.

    >>> parse_sensitivity({"method": "exact"}).method
    'exact'
    >>> parse_sensitivity({}).widths, parse_sensitivity({"method": "smoothed"}).widths
    ((0.0003,), (0.001,))
    """
    for key in table:
        if key not in FIELDS:
            raise SensitivitySpecError(f"sensitivity.{key}", f"unknown field{suggest(key, FIELDS)}; allowed: {', '.join(FIELDS)}")
    method = table.get("method", LINEARISED)
    if method not in METHODS:
        raise SensitivitySpecError(
            "sensitivity.method", f"must be one of {', '.join(METHODS)}{suggest(str(method), METHODS)}, got {method!r}"
        )
    widths = table.get("widths", list(DEFAULT_WIDTHS[method]))
    order = "check != width" if method == LINEARISED else "check > width"
    if (
        not isinstance(widths, list)
        or len(widths) not in (1, 2)
        or any(isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0 for w in widths)
        or (len(widths) == 2 and not (widths[0] != widths[1] if method == LINEARISED else widths[0] > widths[1]))
    ):
        raise SensitivitySpecError("sensitivity.widths", f"must be [width] or [check, width] with {order}, both > 0, got {widths!r}")
    return SensitivitySpec(method=method, widths=tuple(float(w) for w in widths))
