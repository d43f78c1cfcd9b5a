"""The verdict on each reported gradient entry: whether the exact derivative, an estimate or no number is
reported, and why.  Each threshold was chosen against central secants of the unmodified loop over the
sensitivity corpus (docs/sensitivities.md).

>>> judge_linearised(-0.918, -0.911, 1.0, 7.0)[1].source
'exact'
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from workbench.model.plant import TRACKED
from workbench.study.sensitivity_spec import EXACT, LINEARISED, SMOOTHED

# method smoothed: the surrogate confirms the exact derivative within this (relative)
EXACT_AGREEMENT = 0.05
# method smoothed: the surrogate is a model of a channel where its RMSE there is within this of the unmodified
# loop's (relative); a channel at rest at round-off is moved by the smoothing itself
FIDELITY = 0.05
# method smoothed: a surrogate number is reported only where |p/J dJ/dp| >= this (below, the smoothing bias is
# of the size of the effect)
NEGLIGIBLE_ELASTICITY = 3e-3
# with a check width (``widths = [check, width]``): the estimate agrees with itself there within this (relative)
WIDTHS_AGREEMENT = 0.05
# method linearised: its number is reported only where |p/J dJ/dp| >= this (a 1 % change of the gain moves J
# by at least 1e-5 J)
LINEARISED_NEGLIGIBLE = 1e-3
# method linearised: the linearised estimate confirms the exact derivative within this (relative)
LINEARISED_EXACT_AGREEMENT = 0.10
# Under flight conditions ([actuators], [sampling], [sensors]) the cost is rough at the gain's resolution:
# method smoothed reports only confirmed exact derivatives of non-negligible effect
FLIGHT_RULE = (
    "only an exact derivative confirmed by the surrogate and of non-negligible effect is "
    "reported: with sampling, sensor noise or rotor limits the cost is rough at the gain's resolution "
    "(docs/sensitivities.md)"
)
# method linearised under flight conditions: the loop carries two smoothed copies and no exact one, the second at
# this factor times the reported width (judge_flight_linearised)
FLIGHT_CHECK_FACTOR = 10.0


def flight_check_width(width: float) -> float:
    """The check width under flight conditions: FLIGHT_CHECK_FACTOR times ``width``, to 15 digits.

    >>> flight_check_width(3e-4)
    0.003
    """
    return float(f"{FLIGHT_CHECK_FACTOR * width:.15g}")


# method linearised under flight conditions: the check copy confirms the reported one within this (relative), and
# |p/J dJ/dp| >= FLIGHT_NEGLIGIBLE
FLIGHT_WIDTHS_AGREEMENT = 0.05
FLIGHT_NEGLIGIBLE = 3e-3
FLIGHT_LINEARISED_RULE = (
    "only a linearised number confirmed by the same estimate at the check width (ten times the "
    "width unless [sensitivity] widths gives one) within 5 % and of non-negligible effect "
    "(|elasticity| >= 3e-3) is reported, and no exact derivative: "
    "with sampling, sensor noise or rotor limits the cost is rough at the gain's resolution "
    "(docs/sensitivities.md)"
)
OK, UNRELIABLE = "ok", "unreliable"
# Why a number is null, in one word (the verdict's ``kind``): its effect is below the size test; the estimates
# do not confirm each other (or one is not finite, or no model of the gain's channel); under flight conditions
# only numbers confirmed by a second estimate are reported; method exact: the exact derivative overflowed.
NEGLIGIBLE, UNCONFIRMED, FLIGHT, OVERFLOW = "negligible", "unconfirmed", "flight", "overflow"
NULL_KINDS: tuple[str, ...] = (NEGLIGIBLE, UNCONFIRMED, FLIGHT, OVERFLOW)
ALL_CHANNELS: tuple[str, ...] = TRACKED


@dataclass(frozen=True)
class Verdict:
    """Reliability of one reported gradient entry: ``status`` ok / unreliable, where it came from, why."""

    status: str
    source: str | None  # "exact" | "smoothed" | "linearised" | None (unreliable)
    reason: str
    kind: str | None = None  # of an unreliable verdict: one of NULL_KINDS

    @property
    def ok(self) -> bool:
        return self.status == OK

    def record(self) -> dict[str, str | None]:
        return {"status": self.status, "source": self.source, "reason": self.reason, "kind": self.kind}


def _close(a: float, b: float, tolerance: float) -> bool:
    return math.isfinite(a) and math.isfinite(b) and abs(a - b) <= tolerance * max(abs(a), abs(b))


def _gap(a: float, b: float) -> str:
    if not (math.isfinite(a) and math.isfinite(b)):
        return "not finite"
    return f"{abs(a - b) / max(abs(a), abs(b), 1e-300):.0%} apart"


def channels_of(slot: str, controller_slots: Sequence[str], shared: Sequence[str] = ()) -> tuple[str, ...]:
    """The channels through which a gain acts: its axis for ``name[axis]``; every channel for the
    controller's ``shared`` gains (:func:`workbench.control.base.shared_gains`) and for plant parameters;
    the altitude channel for the other scalar controller gains.

    >>> channels_of("p3[theta]", ("p3[theta]",)), channels_of("c1", ("c1",)), channels_of("zeta", ("zeta",), ("zeta",))
    (('theta',), ('z',), ('z', 'phi', 'theta', 'psi'))
    """
    if slot.endswith("]") and "[" in slot:
        return (slot[slot.index("[") + 1 : -1],)
    if slot in shared or slot not in controller_slots:
        return ALL_CHANNELS
    return ("z",)


@dataclass(frozen=True)
class _Rules:
    """What distinguishes the verdicts of the two estimates besides E: their name, thresholds and words."""

    source: str  # the Verdict source of a reported estimate
    label: str  # how the reasons name the estimate
    agreement: float  # E is reported where the estimate confirms it within this
    negligible: float  # |elasticity| below this: not reported
    bias: str  # what a negligible effect is of the size of
    reported: str  # the reason of a reported estimate, with {width} and {exact}


_SMOOTHED = _Rules(
    SMOOTHED,
    "the surrogate",
    EXACT_AGREEMENT,
    NEGLIGIBLE_ELASTICITY,
    "the smoothing bias",
    "surrogate (width {width:g}), faithful on the gain's channels; the exact derivative ({exact}) is "
    "not the slope at the gain's resolution",
)
_LINEARISED = _Rules(
    LINEARISED,
    "the linearised estimate",
    LINEARISED_EXACT_AGREEMENT,
    LINEARISED_NEGLIGIBLE,
    "its bias against the secants",
    "the unmodified loop differentiated as a smoothed one (width {width:g}, per site at least its "
    "argument's change over a step); the exact derivative ({exact}) is not the slope at the gain's "
    "resolution",
)


def _verdict(
    rules: _Rules,
    exact: float,
    estimate: float,
    value: float,
    J: float,
    faithful: bool,
    width: float,
    check: float | None,
    flight: bool = False,
) -> tuple[float, Verdict]:
    """The shared rules of :func:`judge` and :func:`judge_linearised` (their docstrings)."""
    confirmed = _close(exact, estimate, rules.agreement)
    if flight:
        return _flight_verdict(rules, exact, estimate, value, J, width, confirmed)
    if confirmed:
        return exact, Verdict(OK, EXACT, f"exact derivative, confirmed by {rules.label} (width {width:g}) within {rules.agreement:.0%}")
    what = "not finite" if not math.isfinite(exact) else f"{exact:.3g}"
    unconfirmed = f"the exact derivative ({what}) is not confirmed by {rules.label} ({estimate:.3g})"
    if not math.isfinite(estimate):
        return math.nan, Verdict(UNRELIABLE, None, f"{unconfirmed}, which is not finite", UNCONFIRMED)
    if not faithful:
        return math.nan, Verdict(
            UNRELIABLE,
            None,
            f"{unconfirmed}, and the surrogate is no model of the gain's "
            f"channel (its RMSE there moves by more than {FIDELITY:.0%}: "
            "the channel sits at round-off, below the width)",
            UNCONFIRMED,
        )
    elasticity_ = abs(value * estimate / J) if J != 0.0 else math.inf
    if elasticity_ < rules.negligible:
        return math.nan, Verdict(
            UNRELIABLE,
            None,
            f"negligible: {unconfirmed}, and its |elasticity| {elasticity_:.1e} < {rules.negligible:g} is of the size of {rules.bias}",
            NEGLIGIBLE,
        )
    if check is not None and not _close(estimate, check, WIDTHS_AGREEMENT):
        return math.nan, Verdict(
            UNRELIABLE,
            None,
            f"{unconfirmed}, and {rules.label} disagrees with itself at the check width ({_gap(estimate, check)})",
            UNCONFIRMED,
        )
    return estimate, Verdict(OK, rules.source, rules.reported.format(width=width, exact=what))


def _flight_verdict(
    rules: _Rules, exact: float, estimate: float, value: float, J: float, width: float, confirmed: bool
) -> tuple[float, Verdict]:
    """Under flight conditions (FLIGHT_RULE): E where the estimate confirms it and its effect is not negligible."""
    elasticity_ = abs(value * exact / J) if J != 0.0 and math.isfinite(exact) else 0.0
    if confirmed and elasticity_ >= rules.negligible:
        return exact, Verdict(
            OK,
            EXACT,
            f"exact derivative, confirmed by {rules.label} (width {width:g}) within "
            f"{rules.agreement:.0%} (under flight conditions only such numbers are "
            "reported)",
        )
    what = "not finite" if not math.isfinite(exact) else f"{exact:.3g}"
    why = (
        f"its |elasticity| {elasticity_:.1e} < {rules.negligible:g}"
        if confirmed
        else f"the exact derivative ({what}) is not confirmed by {rules.label} ({estimate:.3g})"
    )
    return math.nan, Verdict(UNRELIABLE, None, f"under flight conditions: {why}; {FLIGHT_RULE}", FLIGHT)


def judge(
    exact: float,
    smoothed: float,
    value: float,
    J: float,
    faithful: bool = True,
    width: float = 1e-3,
    check: float | None = None,
    flight: bool = False,
) -> tuple[float, Verdict]:
    """The reported value and its verdict for one entry of method ``smoothed``: ``exact`` the derivative of the
    unmodified loop, ``smoothed`` the surrogate's at ``width``, ``value`` the gain, ``J`` the metric,
    ``faithful`` whether the surrogate's RMSE is within FIDELITY of the unmodified loop's on the gain's
    channels, ``check`` the surrogate's derivative at the check width (None: two sweeps).

    >>> judge(-1.8e55, 1.365, 0.9, 7.0)[1].source
    'smoothed'
    >>> judge(0.267, 0.137, 0.6, 22.0)[1].source
    'smoothed'
    >>> judge(0.0123, 0.0127, 0.1, 22.0)[1].source
    'exact'
    >>> judge(math.nan, 0.0146, 0.6, 7.0)[1].status
    'unreliable'
    """
    return _verdict(_SMOOTHED, exact, smoothed, value, J, faithful, width, check, flight)


def judge_linearised(
    exact: float, linearised: float, value: float, J: float, width: float = 3e-4, check: float | None = None
) -> tuple[float, Verdict]:
    """The reported value and its verdict for one entry of method ``linearised``: ``exact`` the derivative of
    the unmodified loop, ``linearised`` the unmodified loop differentiated as a smoothed one at ``width``
    (per site at least its argument's change over a step, :mod:`workbench.sensitivity.linearised`), ``check``
    the same at the check width (None: no check).

    E where the linearised number confirms it within LINEARISED_EXACT_AGREEMENT; else the linearised number where
    its effect is not negligible (|p/J dJ/dp| >= LINEARISED_NEGLIGIBLE) and it agrees with the check width within
    WIDTHS_AGREEMENT; else null with the reason.  The trajectory is the unmodified loop's, so no fidelity test.
    Under flight conditions: :func:`judge_flight_linearised`.

    >>> judge_linearised(-1.8e55, 0.0241, 0.6, 7.0)[1].source  # p3[theta], 10 s set-point study
    'linearised'
    >>> judge_linearised(-0.918, -0.911, 1.0, 7.0)[1].source
    'exact'
    >>> judge_linearised(1.1e54, -0.000415, 2.0, 7.0)[1].ok  # lambda3[theta]: |elasticity| 1.2e-4
    False
    """
    return _verdict(_LINEARISED, exact, linearised, value, J, True, width, check)


def judge_flight_linearised(
    linearised: float, check: float, value: float, J: float, width: float = 3e-4, check_width: float = 3e-3
) -> tuple[float, Verdict]:
    """Method ``linearised`` under flight conditions (FLIGHT_LINEARISED_RULE): ``linearised`` the estimate at
    ``width``, reported where the estimate at ``check_width`` (``check``) confirms it within FLIGHT_WIDTHS_AGREEMENT
    and ``|value / J linearised| >= FLIGHT_NEGLIGIBLE``; else null, of kind ``flight``.

    >>> judge_flight_linearised(-0.1708, -0.1660, 0.5, 5.59)[1].source  # r4[theta], studies/flight.toml: secants -0.19
    'linearised'
    >>> judge_flight_linearised(-3.51, -2.14, 0.2, 5.59)[1].kind  # lambda1: secants -2.0, -2.2
    'flight'
    """
    label = f"the linearised estimate ({_number(linearised)}) at width {width:g}"
    if not _close(linearised, check, FLIGHT_WIDTHS_AGREEMENT):
        return math.nan, Verdict(
            UNRELIABLE,
            None,
            f"under flight conditions: {label} is not confirmed at width "
            f"{check_width:g} ({_number(check)}, {_gap(linearised, check)}); "
            f"{FLIGHT_LINEARISED_RULE}",
            FLIGHT,
        )
    elasticity_ = abs(value * linearised / J) if J != 0.0 else math.inf
    if elasticity_ < FLIGHT_NEGLIGIBLE:
        return math.nan, Verdict(
            UNRELIABLE,
            None,
            f"under flight conditions: {label} has |elasticity| {elasticity_:.1e} < {FLIGHT_NEGLIGIBLE:g}; {FLIGHT_LINEARISED_RULE}",
            FLIGHT,
        )
    return linearised, Verdict(
        OK,
        LINEARISED,
        f"{label}, confirmed at width {check_width:g} within "
        f"{FLIGHT_WIDTHS_AGREEMENT:.0%} (under flight conditions only such "
        "numbers are reported)",
    )


def _number(x: float) -> str:
    return f"{x:.3g}" if math.isfinite(x) else "not finite"


def exact_verdict(exact: float) -> tuple[float, Verdict]:
    """``method = "exact"``: the derivative of the discrete map, reported where finite (not cross-checked)."""
    if math.isfinite(exact):
        return exact, Verdict(OK, EXACT, "exact derivative of the discrete map (not cross-checked)")
    return math.nan, Verdict(
        UNRELIABLE,
        None,
        "exact derivative not finite: the tangent overflowed where an ESO or filter error sits at a kink of |x|^b (b < 1)",
        OVERFLOW,
    )


def faithful_channels(surrogate_rmse: np.ndarray, rmse: np.ndarray) -> dict[str, bool]:
    """Per channel: the surrogate's RMSE within FIDELITY of the unmodified loop's.

    >>> faithful_channels(np.array([0.5, 0.017, 0.24, 6.2]), np.array([0.5, 5.5e-5, 0.24, 6.2]))["phi"]
    False
    """
    return {c: bool(abs(a - b) <= FIDELITY * abs(b)) for c, a, b in zip(TRACKED, surrogate_rmse, rmse)}


def null_counts(verdicts: Sequence[Verdict]) -> dict[str, int]:
    """How many of ``verdicts`` are null, per kind (NULL_KINDS order; kinds with none left out).

    >>> null_counts([judge_linearised(1.1e54, -0.000415, 2.0, 7.0)[1], judge_linearised(-0.918, -0.911, 1.0, 7.0)[1]])
    {'negligible': 1}
    """
    kinds = [v.kind or UNCONFIRMED for v in verdicts if not v.ok]
    return {k: kinds.count(k) for k in NULL_KINDS if k in kinds}
