"""A constraint over draws: the worst draw, or a chance constraint held on a share of the draws.

A constraint with ``probability`` P over K draws is met when at least ``k = ceil(P K)`` of them meet
it: its value is the k-th best draw (an empirical quantile), which is the worst draw when P = 1 or P
is absent.  The gradient refinement uses the mean of the ``max(1, K - k)`` worst draws instead (the
empirical CVaR at level k / K): never below the quantile, so a point that meets it meets the chance constraint, and
smooth where the quantile jumps from one draw to another.  Definitions: docs/tuning.md#chance-constraints.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from workbench.study.tuning_spec import Constraint

ROUNDING = 1e-9  # P K within this of an integer counts as that integer (0.95 * 20 = 19.000000000000004)


def required_passes(probability: float | None, draws: int) -> int:
    """How many of ``draws`` draws must meet a constraint held with ``probability`` (None: all of them).

    >>> required_passes(None, 8), required_passes(0.95, 20), required_passes(0.95, 8), required_passes(0.5, 3)
    (8, 19, 8, 2)
    """
    if probability is None:
        return draws
    return min(draws, max(1, math.ceil(probability * draws - ROUNDING)))


def badness(c: Constraint, value: float | None) -> tuple[float, float]:
    """A sort key, worst last: the violation, then the value towards the bound (undefined: worst of all)."""
    if value is None or not math.isfinite(value):
        return (math.inf, math.inf)
    return (c.violation(value), value if c.max is not None else -value)


def ranked(c: Constraint, values: Sequence[float | None]) -> list[int]:
    """Indices of ``values`` from the best draw to the worst for ``c``."""
    return sorted(range(len(values)), key=lambda i: badness(c, values[i]))


def value_over_draws(c: Constraint, values: Sequence[float | None]) -> float | None:
    """``c``'s value over the draws: the ``required_passes``-th best (the worst draw without ``probability``);
    None when that draw's value is undefined.

    >>> value_over_draws(Constraint("peak.uF", max=25.0), [20.0, 27.0, 21.0])
    27.0
    >>> value_over_draws(Constraint("peak.uF", max=25.0, probability=0.6), [20.0, 27.0, 21.0])
    21.0
    """
    if not values:
        return None
    k = required_passes(c.probability, len(values))
    v = values[ranked(c, values)[k - 1]]
    return None if v is None or not math.isfinite(v) else float(v)


def passes(c: Constraint, values: Sequence[float | None]) -> int:
    """How many draws meet ``c`` (an undefined value does not).

    >>> passes(Constraint("peak.uF", max=25.0), [20.0, 27.0, None])
    1
    """
    return sum(1 for v in values if c.violation(v) == 0.0)


def tail(c: Constraint, values: Sequence[float], draws: int | None = None) -> np.ndarray:
    """Indices of the ``max(1, K - k)`` worst draws (k = :func:`required_passes`): the draws the CVaR surrogate averages.

    >>> tail(Constraint("peak.uF", max=25.0, probability=0.5), [20.0, 27.0, 21.0, 22.0]).tolist()
    [3, 1]
    """
    K = len(values) if draws is None else draws
    m = max(1, K - required_passes(c.probability, K))
    return np.array(ranked(c, list(values))[-m:], dtype=int)


def clopper_pearson_lower(successes: int, trials: int, confidence: float) -> float:
    """The one-sided Clopper–Pearson lower bound on a success probability at ``confidence``.

    The exact binomial bound: the p at which ``successes`` or more in ``trials`` has probability
    ``1 - confidence``, i.e. the ``1 - confidence`` quantile of Beta(s, n - s + 1); 0 for no success.

    >>> round(clopper_pearson_lower(200, 200, 0.95), 5), round(clopper_pearson_lower(195, 200, 0.95), 5)
    (0.98513, 0.94816)
    """
    if not 0 <= successes <= trials or trials < 1:
        raise ValueError(f"need 0 <= successes <= trials and trials >= 1, got {successes} of {trials}")
    if successes == 0:
        return 0.0
    from scipy.special import betaincinv  # loads argparse: not at import of the API

    return float(betaincinv(successes, trials - successes + 1, 1.0 - confidence))


def passes_to_certify(probability: float, trials: int, confidence: float) -> int | None:
    """The fewest passes of ``trials`` whose lower bound reaches ``probability`` (None: not even all of them).

    >>> passes_to_certify(0.95, 200, 0.95), passes_to_certify(0.95, 50, 0.95)
    (196, None)
    """
    if clopper_pearson_lower(trials, trials, confidence) < probability:
        return None
    lo, hi = 0, trials  # the bound grows with the passes: bisect for the first that reaches it
    while lo < hi:
        mid = (lo + hi) // 2
        if clopper_pearson_lower(mid, trials, confidence) >= probability:
            hi = mid
        else:
            lo = mid + 1
    return lo
