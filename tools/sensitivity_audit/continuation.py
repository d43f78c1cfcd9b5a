"""The continuation check in the width: a candidate verdict of method ``smoothed``, measured against the secants
and not adopted (docs/sensitivities.md, "The smoothed method").

>>> continuation_judge(math.nan, -0.00117, -0.00123, width=1e-3)[1].source  # lambda4[theta], 4 s set-point
'smoothed'
"""

from __future__ import annotations

import math

from workbench.sensitivity.verdict import EXACT_AGREEMENT, OK, UNCONFIRMED, UNRELIABLE, Verdict
from workbench.study.sensitivity_spec import EXACT, SMOOTHED

# relative: the surrogate's number at a width and at the next narrower width of the scan (a factor 3-3.3) agree
# within this.  Measured on the corpus (21 widths 1e-6 .. 1e-2): at 10 %, replacing the size test, the worst
# set-point study's floor share is 81 % but 11 numbers up to 930 % off get through; at 5 % 70 % with 8.
CONTINUATION_AGREEMENT = 0.10


def _close(a: float, b: float, tolerance: float) -> bool:
    return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= tolerance * max(abs(a), abs(b))


def continuation_judge(
    exact: float, smoothed: float, narrower: float, faithful: bool = True, width: float = 1e-3, tolerance: float = CONTINUATION_AGREEMENT
) -> tuple[float, Verdict]:
    """As :func:`workbench.sensitivity.verdict.judge`, with the size test replaced by "the surrogate at ``width``
    and at a narrower width agree within ``tolerance``" (``faithful``: on the gain's channels at both widths).
    A number stable under the smoothing is not yet the unmodified loop's slope: where the smoothing bias does not
    vanish between the widths it passes numbers 30 %-900 % off the secants.

    >>> continuation_judge(math.nan, 0.0103, 0.0156)[1].ok  # p3[theta], 10 s: 34 % apart at 1e-3 and 3.3e-4
    False
    """
    if _close(exact, smoothed, EXACT_AGREEMENT):
        return exact, Verdict(OK, EXACT, f"exact derivative, confirmed by the surrogate (width {width:g}) within {EXACT_AGREEMENT:.0%}")
    if not (math.isfinite(smoothed) and faithful):
        return math.nan, Verdict(UNRELIABLE, None, "the surrogate is not finite or no model of the gain's channel", UNCONFIRMED)
    if not _close(smoothed, narrower, tolerance):
        gap = (
            f"{abs(smoothed - narrower) / max(abs(smoothed), abs(narrower), 1e-300):.0%} apart" if math.isfinite(narrower) else "not finite"
        )
        return math.nan, Verdict(UNRELIABLE, None, f"the surrogate moves with the width ({gap})", UNCONFIRMED)
    return smoothed, Verdict(OK, SMOOTHED, f"surrogate (width {width:g}), stable within {tolerance:.0%} at a narrower width")
