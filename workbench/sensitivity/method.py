"""The ``method`` record of ``workbench sensitivity --json``: which estimates were computed, at which widths,
and the rules and thresholds of the verdicts (:mod:`workbench.sensitivity.verdict`), per method.

>>> linearised_record((3e-4,), check=False, flight=False, exact_copy=True, copies=2)["smoothing"]["reported_width"]
0.0003
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from workbench.sensitivity.linearised import SITE_WIDTH_GAIN
from workbench.sensitivity.verdict import (
    EXACT_AGREEMENT,
    FIDELITY,
    FLIGHT_LINEARISED_RULE,
    FLIGHT_NEGLIGIBLE,
    FLIGHT_RULE,
    FLIGHT_WIDTHS_AGREEMENT,
    LINEARISED_EXACT_AGREEMENT,
    LINEARISED_NEGLIGIBLE,
    NEGLIGIBLE_ELASTICITY,
    WIDTHS_AGREEMENT,
)
from workbench.study.sensitivity_spec import LINEARISED, SMOOTHED

# the smoothed primitives (workbench/control/primitives.py), as both methods' records state them
SURROGATE = "|x| -> sqrt(x^2+d^2), sign(x) -> x/sqrt(x^2+d^2), sig^b(x) -> x (x^2+d^2)^((b-1)/2)"


def smoothed_record(widths: Sequence[float], faithful: Mapping[str, bool], check: bool, flight: bool, runs: int) -> dict[str, object]:
    """Method ``smoothed``: the surrogate's widths (the last reported), its faithful channels, ``runs`` sweeps.

    >>> smoothed_record((1e-3,), {"z": True}, check=False, flight=False, runs=2)["sweeps"]
    {'cost': 2, 'per_metric': 2}
    """
    return {
        "method": SMOOTHED,
        "smoothing": {
            "widths": list(widths),
            "reported_width": widths[-1],
            "agreement_exact": EXACT_AGREEMENT,
            "fidelity": FIDELITY,
            "faithful_channels": dict(faithful),
            **({"agreement_widths": WIDTHS_AGREEMENT} if check else {}),
            "surrogate": SURROGATE,
        },
        "negligible_elasticity": NEGLIGIBLE_ELASTICITY,
        **({"flight_conditions": FLIGHT_RULE} if flight else {}),
        "sweeps": {"cost": runs, "per_metric": runs},
    }


def linearised_record(widths: Sequence[float], check: bool, flight: bool, exact_copy: bool, copies: int) -> dict[str, object]:
    """Method ``linearised``: the smoothed copies' widths (the last reported), with or without the exact copy,
    one sweep of ``copies`` copies.

    >>> linearised_record((3e-3, 3e-4), check=True, flight=True, exact_copy=False, copies=2)["exact_derivative"]
    False
    """
    return {
        "method": LINEARISED,
        "smoothing": {
            "widths": list(widths),
            "reported_width": widths[-1],
            **(
                {"agreement_widths": FLIGHT_WIDTHS_AGREEMENT}
                if flight
                else {"agreement_exact": LINEARISED_EXACT_AGREEMENT, **({"agreement_widths": WIDTHS_AGREEMENT} if check else {})}
            ),
            "site_width_gain": SITE_WIDTH_GAIN,
            "surrogate": f"the unmodified loop's trajectory; its tangent and adjoint those of the "
            f"smoothed loop ({SURROGATE}) at each step's unmodified state, each primitive "
            f"site at d = sqrt(width^2 + (site_width_gain da)^2), da its argument's change "
            f"over the step",
        },
        "negligible_elasticity": FLIGHT_NEGLIGIBLE if flight else LINEARISED_NEGLIGIBLE,
        **({"flight_conditions": FLIGHT_LINEARISED_RULE} if flight else {}),
        "exact_derivative": exact_copy,
        "sweeps": {"cost": 1, "per_metric": 1, "copies": copies},
    }
