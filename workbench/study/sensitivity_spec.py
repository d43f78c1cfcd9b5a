"""The ``[sensitivity]`` section of a study: method and smoothing of the reported gradients (issue 11).

```toml
[sensitivity]
method = "smoothed"          # smoothed (default): exact derivative + surrogate, verdict per entry | exact
widths = [1e-3, 3e-4]        # smoothing widths of the surrogate, wide then narrow (reported: the narrow one)
```
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from workbench.model.parameters import suggest

EXACT, SMOOTHED = "exact", "smoothed"
METHODS: tuple[str, ...] = (SMOOTHED, EXACT)
FIELDS = ("method", "widths")
# Smoothing widths of the surrogate (units of each smoothed argument: m, rad, and their rates),
# measured over the corpus of reports/sensitivity/audit.md: wider than 3e-3 the surrogate's bias
# against the 0.5 % / 2 % secants exceeds 25 % on theta gains of the set-point study; narrower than
# 1e-4 it chatters in the altitude limit cycle (c1, lambda1, m1 drift by 30-90 %).
SMOOTHING_WIDTHS: tuple[float, float] = (1e-3, 3e-4)


class SensitivitySpecError(ValueError):
    def __init__(self, field: str, rule: str) -> None:
        super().__init__(rule)
        self.field, self.rule = field, rule


@dataclass(frozen=True)
class SensitivitySpec:
    method: str = SMOOTHED
    widths: tuple[float, float] = SMOOTHING_WIDTHS


def parse_sensitivity(table: Mapping[str, Any]) -> SensitivitySpec:
    """Validate a ``[sensitivity]`` table.

    >>> parse_sensitivity({"method": "exact"}).method
    'exact'
    """
    for key in table:
        if key not in FIELDS:
            raise SensitivitySpecError(f"sensitivity.{key}", f"unknown field{suggest(key, FIELDS)}; allowed: "
                                                             f"{', '.join(FIELDS)}")
    method = table.get("method", SMOOTHED)
    if method not in METHODS:
        raise SensitivitySpecError("sensitivity.method", f"must be one of {', '.join(METHODS)}"
                                                         f"{suggest(str(method), METHODS)}, got {method!r}")
    widths = table.get("widths", list(SMOOTHING_WIDTHS))
    if (not isinstance(widths, list) or len(widths) != 2
            or any(isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0
                   for w in widths) or not widths[0] > widths[1]):
        raise SensitivitySpecError("sensitivity.widths", f"must be [wide, narrow] with wide > narrow > 0, got {widths!r}")
    return SensitivitySpec(method=method, widths=(float(widths[0]), float(widths[1])))
