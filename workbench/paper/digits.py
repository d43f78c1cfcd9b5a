"""The committed reproduction's numbers written to stated digits, so that another machine writes the same files.

The last digits of a run differ between CPUs (libm, SIMD width), and the sliding-mode loops amplify them to
about 1e-8 relative; ``results.json`` and the checks report keep :data:`RESULTS_DIGITS` significant digits.
"""

from __future__ import annotations

import math
import re
from typing import Any

# Significant digits of results.json and of the checks report's numbers: Table 1 prints at most 5
# (3.8043, 4.2335), so the comparison with the paper keeps every digit it has.
RESULTS_DIGITS = 5
# Significant digits of a point a check prints as text (a counterexample to re-enter by hand).
POINT_DIGITS = 12
_FLOAT_LITERAL = re.compile(r"-?\d+(\.\d*([eE][-+]?\d+)?|[eE][-+]?\d+)")  # with a point or an exponent


def significant(x: float, digits: int) -> float:
    """``x`` rounded to ``digits`` significant digits (non-finite values unchanged).

    >>> significant(0.0002469494138, 5), significant(6.690048576445157, 5), significant(-0.0, 5)
    (0.00024695, 6.69, 0.0)
    """
    if not math.isfinite(x) or x == 0:
        return 0.0 if x == 0 else x
    return float(f"{x:.{digits}g}")


def rounded(obj: Any, digits: int = RESULTS_DIGITS, round_off: float = 0.0) -> Any:
    """A JSON value with every float to ``digits`` significant digits, and those below ``round_off`` in
    magnitude written as 0; a string that is a float literal is reprinted to :data:`POINT_DIGITS`.

    >>> rounded({"a": [1.23456789, 2.5e-15], "b": "9.278843290791738", "c": "0.0", "d": "24"}, 5, 1e-12)
    {'a': [1.2346, 0.0], 'b': '9.27884329079', 'c': '0.0', 'd': '24'}
    """
    if isinstance(obj, dict):
        return {k: rounded(v, digits, round_off) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits, round_off) for v in obj]
    if isinstance(obj, float):
        return 0.0 if abs(obj) < round_off else significant(obj, digits)
    if isinstance(obj, str) and _FLOAT_LITERAL.fullmatch(obj):
        return repr(float(f"{float(obj):.{POINT_DIGITS}g}"))
    return obj
