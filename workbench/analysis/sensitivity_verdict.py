"""The verdict on each reported gradient entry: whether the exact derivative, the smoothed
surrogate's or no number is reported, and why (the thresholds and their measurements are in
the docstring of :mod:`workbench.analysis.sensitivity`)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from workbench.control.ntsm_dsc import SHARED
from workbench.model.plant import TRACKED
from workbench.study.sensitivity_spec import EXACT, LINEARISED, SMOOTHED

# The thresholds of the verdict (workbench.analysis.sensitivity's docstring), each measured on the corpus of
# reports/sensitivity/audit.md (its 8 idealised studies, every controller gain against the 0.5 % and 2 % secants of the
# unmodified loop; the scan of widths 1e-5 .. 3e-3 behind REPORTED_WIDTHS in sensitivity_spec.py):
# relative: the surrogate confirms the exact derivative within this.  At 10 % one exact number 61 % off the
# secants gets through (r4[phi] of the 30 s paper study: exact -0.232, secants -0.139, -0.144); at 5 % none,
# at 3 % the worst study's floor share drops from 67 % to 63 %.
EXACT_AGREEMENT = 0.05
# relative: the surrogate's RMSE of a channel is within this of the unmodified loop's, or the surrogate is
# not a model of that channel.  Where a channel is at rest at round-off (phi on the set-point study: RMSE
# 5.5e-5 deg) the smoothing itself moves it (0.017 deg at width 3e-4, 300x): its gains' surrogate numbers
# are 100-1000x the secants (without this test 12 numbers > 25 % off get through).  Every other channel of
# the corpus moves by < 0.2 %: 1 %, 5 % and 10 % give the same floor shares.
FIDELITY = 0.05
# A surrogate number is reported only where |p/J dJ/dp| >= this (a 1 % change of the gain moves J by at
# least 3e-5 J); below it the surrogate's bias is of the size of the effect.  Measured on the corpus: at
# 2e-3 three numbers > 25 % off the secants get through (b3[phi] of the paper's sinusoids, 10 s and 30 s;
# p3[theta] under 5x disturbances), at 3e-3 none (worst error 5.7 %), at 5e-3 the worst study's floor
# share drops from 67 % to 63 %.
NEGLIGIBLE_ELASTICITY = 3e-3
# relative: with a check width (``widths = [check, width]``, a third sweep), a surrogate number must
# also agree with the surrogate at the check width within this.  It can only null more entries: measured
# at [3e-3, 1e-3] the worst study's floor share drops from 67 % to 65 %, with none > 25 % off either way.
WIDTHS_AGREEMENT = 0.05
# relative: the continuation check in the width (measured, not adopted; docs/sensitivity-measurements.md): the surrogate's
# number at a width and at the next narrower width of the scan (a factor 3-3.3) agree within this.  Measured
# on the corpus of reports/sensitivity/audit.md (21 widths 1e-6 .. 1e-2): at 10 %, replacing the size test,
# the worst set-point study's floor share is 81 % but 11 numbers up to 930 % off get through; at 5 % 70 %
# with 8; no tolerance, pair of widths or ladder of up to 6 widths reaches 90 % with none off.
CONTINUATION_AGREEMENT = 0.10
# The size test of the linearised estimate (judge_linearised): its number is reported only where
# |p/J dJ/dp| >= this.  Measured on the corpus of reports/sensitivity/audit.md at width 3e-4: at 7e-4 one
# number 30 % off the secants gets through (lambda3[theta] under 5x disturbances), at 1e-3 none (worst error
# 18 %), at 2e-3 the worst study's floor share drops from 73 % to 67 %.  Where the linearised number is
# below it, the cost moves by less than 1e-5 J for a 1 % change of the gain.
LINEARISED_NEGLIGIBLE = 1e-3
# relative: the linearised estimate confirms the exact derivative within this (judge_linearised).  Measured on the
# same corpus: at 5 % the worst study's floor share is 73 %, at 10 % 80 % with none > 25 % off (the altitude ESO
# gains of the damped set-point study: E 5-6 % from L, both within 6 % of the secants), at 15 % one
# number gets through 30 % off.  Where they agree, the exact derivative is reported (smooth cases keep its
# agreement with small-step finite differences).
LINEARISED_EXACT_AGREEMENT = 0.10
# Under flight conditions ([actuators], [sampling], [sensors]) the estimates alone are not the slope at the gain's
# resolution.  Measured on studies/flight.toml (30 s and 10 s) and on it with one section each
# (docs/sensitivity-measurements.md, "flight conditions"): the rules above report 1-10 numbers per study more
# than 25 % off the secants, up to 7.6x (eps; lambda1 E -5.6, L -3.5, secants -2.0 and -2.2), with every one of
# [actuators], [sampling] or [sensors] alone; E where L confirms it and |elasticity| >= the size test: none off
# (21-48 % of the gains whose secants agree reported).
FLIGHT_RULE = ("only an exact derivative confirmed by the surrogate and of non-negligible effect is "
               "reported: with sampling, sensor noise or rotor limits the cost is rough at the gain's resolution "
               "(docs/sensitivity-measurements.md)")
# Method linearised under flight conditions (judge_flight_linearised): the loop carries two smoothed copies and no
# exact one, the linearised estimate at the reported width and at FLIGHT_CHECK_FACTOR times it; a number is reported
# where the two agree within FLIGHT_WIDTHS_AGREEMENT and |elasticity| >= FLIGHT_NEGLIGIBLE.  Measured on 9 flight
# cases (docs/sensitivity-measurements.md, session 7: studies/flight.toml at 30 s and 10 s, with one section each,
# another noise seed at 30 s and 10 s, and the set-point study under the same conditions with two seeds), against
# the secants: no number more than 25 % off (worst 16 %); 48-71 % of the gains whose secants agree reported, and
# 145 of the 189 gains of effect (E confirmed by L, the rule before: 21-62 %, none off either).  Chosen on 2 of the
# cases and checked on the 7 others, where a tolerance of 20 % with a size test of 2e-3 (none off on the 2) put 5
# numbers 26-137 % off; at 10 % none off (worst 16 %), at 15 % three (only-sensors c1, n1: 0.62, 0.66 of the secants).
FLIGHT_CHECK_FACTOR = 10.0


def flight_check_width(width: float) -> float:
    """The check width under flight conditions: FLIGHT_CHECK_FACTOR times ``width``, to 15 digits.

    >>> flight_check_width(3e-4)
    0.003
    """
    return float(f"{FLIGHT_CHECK_FACTOR * width:.15g}")


FLIGHT_WIDTHS_AGREEMENT = 0.05
FLIGHT_NEGLIGIBLE = 3e-3
FLIGHT_LINEARISED_RULE = ("only a linearised number confirmed by the same estimate at the check width (ten times the "
                          "width unless [sensitivity] widths gives one) within 5 % and of non-negligible effect "
                          "(|elasticity| >= 3e-3) is reported, and no exact derivative: "
                          "with sampling, sensor noise or rotor limits the cost is rough at the gain's resolution "
                          "(docs/sensitivity-measurements.md)")
OK, UNRELIABLE = "ok", "unreliable"
# Why a number is null, in one word (the verdict's ``kind``): its effect is below the size test; the estimates
# do not confirm each other (or one is not finite, or no model of the gain's channel); under flight conditions
# only numbers confirmed by a second estimate are reported; method exact: the exact derivative overflowed.
NEGLIGIBLE, UNCONFIRMED, FLIGHT, OVERFLOW = "negligible", "unconfirmed", "flight", "overflow"
NULL_KINDS: tuple[str, ...] = (NEGLIGIBLE, UNCONFIRMED, FLIGHT, OVERFLOW)
ALL_CHANNELS: tuple[str, ...] = TRACKED
# gains that act on every channel (the NTSM term G(e) of each channel): their surrogate numbers need
# every channel faithful
SHARED_GAINS: tuple[str, ...] = tuple(spec.name for spec in SHARED)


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


def channels_of(slot: str, controller_slots: Sequence[str]) -> tuple[str, ...]:
    """The channels through which a gain acts: its axis for ``name[axis]``; every channel for the shared
    NTSM gains and for plant parameters; the altitude channel for the other scalar controller gains.

    >>> channels_of("p3[theta]", ("p3[theta]",)), channels_of("c1", ("c1",)), channels_of("zeta", ("zeta",))
    (('theta',), ('z',), ('z', 'phi', 'theta', 'psi'))
    """
    if slot.endswith("]") and "[" in slot:
        return (slot[slot.index("[") + 1:-1],)
    if slot in SHARED_GAINS or slot not in controller_slots:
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


_SMOOTHED = _Rules(SMOOTHED, "the surrogate", EXACT_AGREEMENT, NEGLIGIBLE_ELASTICITY, "the smoothing bias",
                   "surrogate (width {width:g}), faithful on the gain's channels; the exact derivative ({exact}) is "
                   "not the slope at the gain's resolution")
_LINEARISED = _Rules(LINEARISED, "the linearised estimate", LINEARISED_EXACT_AGREEMENT, LINEARISED_NEGLIGIBLE,
                     "its bias against the secants",
                     "the unmodified loop differentiated as a smoothed one (width {width:g}, per site at least its "
                     "argument's change over a step); the exact derivative ({exact}) is not the slope at the gain's "
                     "resolution")


def _verdict(rules: _Rules, exact: float, estimate: float, value: float, J: float, faithful: bool, width: float,
             check: float | None, flight: bool = False) -> tuple[float, Verdict]:
    """The shared rules of :func:`judge` and :func:`judge_linearised` (their docstrings)."""
    confirmed = _close(exact, estimate, rules.agreement)
    if flight:
        return _flight_verdict(rules, exact, estimate, value, J, width, confirmed)
    if confirmed:
        return exact, Verdict(OK, EXACT, f"exact derivative, confirmed by {rules.label} (width {width:g}) "
                                         f"within {rules.agreement:.0%}")
    what = "not finite" if not math.isfinite(exact) else f"{exact:.3g}"
    unconfirmed = f"the exact derivative ({what}) is not confirmed by {rules.label} ({estimate:.3g})"
    if not math.isfinite(estimate):
        return math.nan, Verdict(UNRELIABLE, None, f"{unconfirmed}, which is not finite", UNCONFIRMED)
    if not faithful:
        return math.nan, Verdict(UNRELIABLE, None, f"{unconfirmed}, and the surrogate is no model of the gain's "
                                                   f"channel (its RMSE there moves by more than {FIDELITY:.0%}: "
                                                   "the channel sits at round-off, below the width)", UNCONFIRMED)
    elasticity_ = abs(value * estimate / J) if J != 0.0 else math.inf
    if elasticity_ < rules.negligible:
        return math.nan, Verdict(UNRELIABLE, None, f"negligible: {unconfirmed}, and its |elasticity| "
                                                   f"{elasticity_:.1e} < {rules.negligible:g} is of the size "
                                                   f"of {rules.bias}", NEGLIGIBLE)
    if check is not None and not _close(estimate, check, WIDTHS_AGREEMENT):
        return math.nan, Verdict(UNRELIABLE, None, f"{unconfirmed}, and {rules.label} disagrees with itself at the "
                                                   f"check width ({_gap(estimate, check)})", UNCONFIRMED)
    return estimate, Verdict(OK, rules.source, rules.reported.format(width=width, exact=what))


def _flight_verdict(rules: _Rules, exact: float, estimate: float, value: float, J: float, width: float,
                    confirmed: bool) -> tuple[float, Verdict]:
    """Under flight conditions (FLIGHT_RULE): E where the estimate confirms it and its effect is not negligible."""
    elasticity_ = abs(value * exact / J) if J != 0.0 and math.isfinite(exact) else 0.0
    if confirmed and elasticity_ >= rules.negligible:
        return exact, Verdict(OK, EXACT, f"exact derivative, confirmed by {rules.label} (width {width:g}) within "
                                         f"{rules.agreement:.0%} (under flight conditions only such numbers are "
                                         "reported)")
    what = "not finite" if not math.isfinite(exact) else f"{exact:.3g}"
    why = (f"its |elasticity| {elasticity_:.1e} < {rules.negligible:g}" if confirmed else
           f"the exact derivative ({what}) is not confirmed by {rules.label} ({estimate:.3g})")
    return math.nan, Verdict(UNRELIABLE, None, f"under flight conditions: {why}; {FLIGHT_RULE}", FLIGHT)


def judge(exact: float, smoothed: float, value: float, J: float, faithful: bool = True, width: float = 1e-3,
          check: float | None = None, flight: bool = False) -> tuple[float, Verdict]:
    """The reported value and its verdict for one entry (:mod:`workbench.analysis.sensitivity`): ``exact`` the derivative of the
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


def judge_linearised(exact: float, linearised: float, value: float, J: float, width: float = 3e-4,
                     check: float | None = None) -> tuple[float, Verdict]:
    """The reported value and its verdict for one entry of method ``linearised``: ``exact`` the derivative of
    the unmodified loop, ``linearised`` the unmodified loop differentiated as a smoothed one at ``width``
    (per site at least its argument's change over a step, workbench/simulation/linearised.py), ``check``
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


def judge_flight_linearised(linearised: float, check: float, value: float, J: float, width: float = 3e-4,
                            check_width: float = 3e-3) -> tuple[float, Verdict]:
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
        return math.nan, Verdict(UNRELIABLE, None, f"under flight conditions: {label} is not confirmed at width "
                                                   f"{check_width:g} ({_number(check)}, {_gap(linearised, check)}); "
                                                   f"{FLIGHT_LINEARISED_RULE}", FLIGHT)
    elasticity_ = abs(value * linearised / J) if J != 0.0 else math.inf
    if elasticity_ < FLIGHT_NEGLIGIBLE:
        return math.nan, Verdict(UNRELIABLE, None, f"under flight conditions: {label} has |elasticity| "
                                                   f"{elasticity_:.1e} < {FLIGHT_NEGLIGIBLE:g}; {FLIGHT_LINEARISED_RULE}",
                                 FLIGHT)
    return linearised, Verdict(OK, LINEARISED, f"{label}, confirmed at width {check_width:g} within "
                                               f"{FLIGHT_WIDTHS_AGREEMENT:.0%} (under flight conditions only such "
                                               "numbers are reported)")


def _number(x: float) -> str:
    return f"{x:.3g}" if math.isfinite(x) else "not finite"


def continuation_judge(exact: float, smoothed: float, narrower: float, faithful: bool = True, width: float = 1e-3,
                       tolerance: float = CONTINUATION_AGREEMENT) -> tuple[float, Verdict]:
    """The continuation check in the width, measured against the secants and *not* the reported verdict:
    as :func:`judge`, but with the size test replaced by "the surrogate at ``width`` and at a narrower width
    agree within ``tolerance``" (``faithful``: on the gain's channels at both widths).  A number stable under
    the smoothing is not yet the unmodified loop's slope: where the smoothing bias does not vanish between
    the widths (a term such as ``sqrt(rho + |x|)`` with ``rho`` below the width, or an effect of the size of
    the bias) it passes numbers 30 %-900 % off the secants (docs/sensitivity-measurements.md; tests/test_sensitivity_kinks.py).

    >>> continuation_judge(math.nan, -0.00117, -0.00123, width=1e-3)[1].source  # lambda4[theta], 4 s set-point
    'smoothed'
    >>> continuation_judge(math.nan, 0.0103, 0.0156)[1].ok  # p3[theta], 10 s: 34 % apart at 1e-3 and 3.3e-4
    False
    """
    if _close(exact, smoothed, EXACT_AGREEMENT):
        return exact, Verdict(OK, EXACT, f"exact derivative, confirmed by the surrogate (width {width:g}) "
                                         f"within {EXACT_AGREEMENT:.0%}")
    if not (math.isfinite(smoothed) and faithful):
        return math.nan, Verdict(UNRELIABLE, None, "the surrogate is not finite or no model of the gain's channel",
                                 UNCONFIRMED)
    if not _close(smoothed, narrower, tolerance):
        return math.nan, Verdict(UNRELIABLE, None, f"the surrogate moves with the width ({_gap(smoothed, narrower)})",
                                 UNCONFIRMED)
    return smoothed, Verdict(OK, SMOOTHED, f"surrogate (width {width:g}), stable within {tolerance:.0%} at a "
                                           "narrower width")


def exact_verdict(exact: float) -> tuple[float, Verdict]:
    """``method = "exact"``: the derivative of the discrete map, reported where finite (not cross-checked)."""
    if math.isfinite(exact):
        return exact, Verdict(OK, EXACT, "exact derivative of the discrete map (not cross-checked)")
    return math.nan, Verdict(UNRELIABLE, None, "exact derivative not finite: the tangent overflowed where an "
                                               "ESO or filter error sits at a kink of |x|^b (b < 1)", OVERFLOW)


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
