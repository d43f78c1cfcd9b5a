"""The ``[sensitivity]`` section of a study: method and smoothing of the reported gradients (issue 11).

```toml
[sensitivity]
method = "linearised"        # linearised (default): the exact derivative and the unmodified loop
                             # differentiated as the smoothed one, one sweep, verdict per entry |
                             # smoothed: exact derivative + the smoothed surrogate, two sweeps | exact
widths = [3e-4]              # the smoothing width (linearised default 3e-4, smoothed 1e-3); [check, width]:
                             # also the check width (smoothed: check > width, a third sweep; linearised:
                             # check != width, one more copy in the same sweep), numbers must agree across widths
```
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
# The width of the reported surrogate gradient.  Measured over the corpus of reports/sensitivity/audit.md
# (the cost gradient at widths 1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, each against the secants of the unmodified
# loop): 1e-3 is the only one at which the two-sweep verdict of analysis/sensitivity.py reports no number
# > 25 % off (at 3e-4 it would report 3 such numbers, at 1e-4 10, at 3e-3 8: narrower widths chatter in the
# altitude limit cycle, wider ones bias the theta gains of the set-point studies).
REPORTED_WIDTHS: tuple[float, ...] = (1e-3,)
# The width of the linearised estimate (analysis/sensitivity.py), measured over the same corpus (the audit's
# width scan, 1e-5 .. 1e-2): 3e-4 is the only width at which its verdict reports no number > 25 % off the
# secants (1e-4: 16 such numbers over the corpus, 1e-3: 8, 3e-3: 13), worst-study floor share 80 %.
LINEARISED_WIDTHS: tuple[float, ...] = (3e-4,)
DEFAULT_WIDTHS: dict[str, tuple[float, ...]] = {LINEARISED: LINEARISED_WIDTHS, SMOOTHED: REPORTED_WIDTHS,
                                                EXACT: REPORTED_WIDTHS}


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
            raise SensitivitySpecError(f"sensitivity.{key}", f"unknown field{suggest(key, FIELDS)}; allowed: "
                                                             f"{', '.join(FIELDS)}")
    method = table.get("method", LINEARISED)
    if method not in METHODS:
        raise SensitivitySpecError("sensitivity.method", f"must be one of {', '.join(METHODS)}"
                                                         f"{suggest(str(method), METHODS)}, got {method!r}")
    widths = table.get("widths", list(DEFAULT_WIDTHS[method]))
    order = "check != width" if method == LINEARISED else "check > width"
    if (not isinstance(widths, list) or len(widths) not in (1, 2)
            or any(isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) or w <= 0
                   for w in widths)
            or (len(widths) == 2 and not (widths[0] != widths[1] if method == LINEARISED else widths[0] > widths[1]))):
        raise SensitivitySpecError("sensitivity.widths", f"must be [width] or [check, width] with {order}, both > 0, "
                                                         f"got {widths!r}")
    return SensitivitySpec(method=method, widths=tuple(float(w) for w in widths))
