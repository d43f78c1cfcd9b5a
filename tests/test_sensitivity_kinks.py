"""Reported gradients where the finite-time terms sit at their kinks, checked against central secants of
the *unmodified* loop (plain simulations, independent of any derivative code, from the sensitivity audit of
tools/sensitivity_audit/), and refinement on a set-point study of its corpus.

Horizons are short (4 s: the set-point transients are over and the ESO / filter errors sit at
round-off by 2-3 s, which is where the exact derivative overflows)."""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
from conftest import ROOT, shortened

from workbench.control.base import shared_gains
from workbench.sensitivity.analysis import SensitivityAnalysis
from workbench.sensitivity.results import COST, reported_slots
from workbench.sensitivity.verdict import channels_of, faithful_channels, judge, judge_linearised
from workbench.study.build import build_experiment
from workbench.study.schema import load_study
from workbench.study.sensitivity_spec import EXACT, LINEARISED, SMOOTHED, SensitivitySpecError, parse_sensitivity
from workbench.tuning.objective import CostModel
from workbench.tuning.refine import SurrogateCost, params_of, refine_from
from workbench.tuning.space import SearchSpace

AUDIT = ROOT / "tools" / "sensitivity_audit"  # a script folder of the checkout, not part of the package
sys.path.insert(0, str(AUDIT))
from audit import CORPUS_DIR, FLOOR_TOLERANCE, SECANTS_AGREE, central_secants, relative  # noqa: E402
from continuation import continuation_judge  # noqa: E402

KINK_DURATION = 4.0  # s
SETPOINT_CASES = ("setpoint.toml", "setpoint-damped.toml")
FLIGHT_CASES = ("setpoint-flight.toml",)  # the corpus's set-point study under flight conditions
# at least this share of the gains whose two secants agree must be reported (the rest null with a reason)
MIN_REPORTED_OF_AGREEING = 0.5


def _analysis(name: str, duration: float = KINK_DURATION, method: str = LINEARISED) -> SensitivityAnalysis:
    return SensitivityAnalysis(build_experiment(shortened(load_study(CORPUS_DIR / name), duration)), method=method)


def _case(name: str, method: str):
    analysis = _analysis(name, method=method)
    slots = reported_slots(analysis.experiment)
    ms = analysis.metric_sensitivities(slots, cost_only=True)
    return name, analysis, ms, central_secants(analysis, slots)


def _params(cases: list) -> list:
    """``cases``, those of the damped set-point study marked slow (the default run keeps the undamped one)."""
    return [pytest.param(c, marks=pytest.mark.slow) if "damped" in str(c) else c for c in cases]


@pytest.fixture(
    scope="module", params=_params([(c, m) for c in SETPOINT_CASES for m in (LINEARISED, SMOOTHED)]), ids=lambda cm: f"{cm[0]}-{cm[1]}"
)
def kink_case(request):
    """Both reporting methods on each set-point study: the default (linearised) and the smoothed surrogate."""
    return _case(*request.param)


@pytest.fixture(scope="module", params=_params(list(SETPOINT_CASES)))
def smoothed_case(request):
    """The smoothed surrogate's rules (fidelity, continuation) on each set-point study."""
    return _case(request.param, SMOOTHED)


@pytest.mark.slow
def test_exact_derivative_overflows_on_the_set_point_study(kink_case):
    """The premise: some exact derivative is not finite or absurdly large where the errors sit at round-off."""
    _, _, ms, secants = kink_case
    exact = ms.estimates[COST][EXACT]
    absurd = ~np.isfinite(exact) | (np.abs(exact) > 1e6 * np.max(np.abs(secants)))
    assert absurd.any(), "expected the exact derivative to blow up at the kinks"


def test_reported_gradients_match_secants_or_are_null_with_a_reason(kink_case):
    name, _, ms, secants = kink_case
    g = ms.gradients[COST]
    wrong = []
    for j, slot in enumerate(ms.slots):
        verdict = ms.verdicts[COST][j]
        if math.isfinite(g[j]):
            assert verdict.ok and verdict.source in (EXACT, ms.method["method"])
            err = min(relative(g[j : j + 1], secants[j : j + 1, 0])[0], relative(g[j : j + 1], secants[j : j + 1, 1])[0])
            if err > FLOOR_TOLERANCE:
                wrong.append(f"{slot}: reported {g[j]:.4g}, secants {secants[j, 0]:.4g} / {secants[j, 1]:.4g}")
        else:
            assert not verdict.ok and verdict.reason and "J = 0" not in verdict.reason
    assert not wrong, f"{name}: finite numbers off the secants by > {FLOOR_TOLERANCE:.0%}: {wrong}"
    agree = relative(secants[:, 0], secants[:, 1]) <= SECANTS_AGREE
    reported = np.isfinite(g) & agree
    assert reported.sum() >= MIN_REPORTED_OF_AGREEING * agree.sum(), (
        f"{name}: only {reported.sum()} of {agree.sum()} gains with agreeing secants reported"
    )


@pytest.mark.slow
def test_the_fidelity_test_removes_only_wrong_surrogate_numbers(smoothed_case):
    """Where the verdict says the surrogate is no model of a gain's channel, its number is far off the
    secants of the unmodified loop (the set-point studies' phi channel sits at round-off)."""
    name, analysis, ms, secants = smoothed_case
    smoothed = ms.estimates[COST][f"{SMOOTHED}@{analysis.width:g}"]
    unfaithful = [j for j, v in enumerate(ms.verdicts[COST]) if "no model of the gain's channel" in v.reason]
    assert unfaithful, f"{name}: expected the phi channel at round-off to be flagged"
    for j in unfaithful:
        err = min(relative(smoothed[j : j + 1], secants[j : j + 1, 0])[0], relative(smoothed[j : j + 1], secants[j : j + 1, 1])[0])
        assert err > FLOOR_TOLERANCE, (ms.slots[j], smoothed[j], secants[j])


# the narrower width of the continuation check measured in the test below (the next width of the audit's scan)
CONTINUATION_NARROWER = 3e-4


def test_the_continuation_check_alone_passes_width_stable_numbers_off_the_secants(smoothed_case):
    """Why the verdict keeps its size test rather than the continuation check in the width: a surrogate
    number that agrees with itself at a 3x narrower width (within CONTINUATION_AGREEMENT) can still be
    > 25 % off the secants of the unmodified loop (lambda4[theta]: -0.00117 / -0.00123 against -0.00169,
    n1 on the set-point study), and the reported verdict nulls every such number."""
    name, analysis, ms, secants = smoothed_case
    exp = analysis.experiment
    idx = analysis.slot_indices(ms.slots)
    shared = shared_gains(exp.model.controller)
    _, rmse, _ = analysis.cost_sweep(analysis.cost_sweeps[0], exp.p)
    g1, rmse1, _ = analysis.cost_sweep(analysis.cost_sweeps[1], analysis.surrogate_p(analysis.width))
    g2, rmse2, _ = analysis.cost_sweep(analysis.cost_sweeps[1], analysis.surrogate_p(CONTINUATION_NARROWER))
    fa, fb = faithful_channels(rmse1, rmse), faithful_channels(rmse2, rmse)
    exact = ms.estimates[COST][EXACT]
    passed_off = []
    for j, slot in enumerate(ms.slots):
        faithful = all(fa[c] and fb[c] for c in channels_of(slot, ms.slots, shared))
        value, verdict = continuation_judge(float(exact[j]), float(g1[idx][j]), float(g2[idx][j]), faithful)
        if verdict.source == SMOOTHED:
            err = min(relative(np.array([value]), secants[j : j + 1, 0])[0], relative(np.array([value]), secants[j : j + 1, 1])[0])
            if err > FLOOR_TOLERANCE:
                passed_off.append(slot)
                assert not math.isfinite(ms.gradients[COST][j]), f"{name}: the verdict reports {slot}"
    assert "lambda4[theta]" in passed_off, f"{name}: expected the width-stable, biased lambda4[theta]: {passed_off}"


def test_elasticity_of_a_null_gradient_gives_the_verdict_as_reason(kink_case):
    _, _, ms, _ = kink_case
    reasons = {(k, s): r for k, s, r in ms.undefined()}
    for j, slot in enumerate(ms.slots):
        if not math.isfinite(ms.gradients[COST][j]):
            assert reasons[(COST, slot)].startswith("gradient unreliable: ")


def test_judge_rules():
    assert judge(0.5, 0.51, 1.0, 1.0)[1].source == EXACT  # confirmed within 5 %
    value, verdict = judge(math.inf, 1.02, 1.0, 1.0)
    assert verdict.source == SMOOTHED and value == 1.02
    assert not judge(math.inf, 1.02, 1.0, 1.0, faithful=False)[1].ok  # the surrogate is no model of the channel
    assert not judge(math.nan, 1e-3, 1.0, 1.0)[1].ok  # |elasticity| 1e-3: of the size of the smoothing bias
    assert not judge(0.3, 1.0, 1.0, 1.0, check=1.2)[1].ok  # check width 17 % apart
    assert judge(0.3, 1.0, 1.0, 1.0, check=1.02)[1].source == SMOOTHED
    assert "J = 0" not in judge(math.nan, math.nan, 1.0, 1.0)[1].reason


def test_judge_linearised_rules():
    assert judge_linearised(0.5, 0.54, 1.0, 1.0)[1].source == EXACT  # confirmed within 10 %
    assert judge_linearised(0.5, 0.6, 1.0, 1.0)[1].source == LINEARISED  # 17 % apart: the linearised number
    value, verdict = judge_linearised(math.inf, 1.02, 1.0, 1.0)
    assert verdict.source == LINEARISED and value == 1.02
    assert not judge_linearised(math.nan, 5e-4, 1.0, 1.0)[1].ok  # |elasticity| 5e-4: negligible
    assert not judge_linearised(0.3, 1.0, 1.0, 1.0, check=1.2)[1].ok  # check width 17 % apart
    assert judge_linearised(0.3, 1.0, 1.0, 1.0, check=1.02)[1].source == LINEARISED
    assert "J = 0" not in judge_linearised(math.nan, math.nan, 1.0, 1.0)[1].reason


def test_every_null_verdict_says_why_in_one_word():
    """The kind of each null verdict follows the rule that nulled it; a reported number has none."""
    from workbench.sensitivity.verdict import (
        FLIGHT,
        NEGLIGIBLE,
        OVERFLOW,
        UNCONFIRMED,
        exact_verdict,
        judge_flight_linearised,
        null_counts,
    )

    assert judge_linearised(0.5, 0.54, 1.0, 1.0)[1].kind is None
    assert judge_linearised(math.nan, 5e-4, 1.0, 1.0)[1].kind == NEGLIGIBLE  # |elasticity| 5e-4
    assert judge_linearised(math.nan, math.nan, 1.0, 1.0)[1].kind == UNCONFIRMED  # the estimate is not finite
    assert judge_linearised(0.3, 1.0, 1.0, 1.0, check=1.2)[1].kind == UNCONFIRMED  # the check width disagrees
    assert judge(0.3, 1.0, 1.0, 1.0, faithful=False)[1].kind == UNCONFIRMED  # no model of the channel
    assert judge(0.3, 1.0, 1.0, 1.0, flight=True)[1].kind == FLIGHT
    assert judge_flight_linearised(1.0, 0.8, 1.0, 1.0)[1].kind == FLIGHT  # the check width disagrees
    assert judge_flight_linearised(1e-3, 1e-3, 1.0, 1.0)[1].kind == FLIGHT  # |elasticity| 1e-3 < 3e-3
    assert exact_verdict(math.inf)[1].kind == OVERFLOW and exact_verdict(1.0)[1].kind is None
    verdicts = [judge_linearised(math.nan, 5e-4, 1.0, 1.0)[1]] * 3 + [exact_verdict(math.nan)[1], judge_linearised(0.5, 0.54, 1.0, 1.0)[1]]
    assert null_counts(verdicts) == {NEGLIGIBLE: 3, OVERFLOW: 1}
    assert judge_linearised(math.nan, 5e-4, 1.0, 1.0)[1].record()["kind"] == NEGLIGIBLE


def test_sensitivity_section_is_validated():
    assert parse_sensitivity({}).method == LINEARISED and parse_sensitivity({}).widths == (3e-4,)
    assert parse_sensitivity({"method": "smoothed"}).widths == (1e-3,)
    assert parse_sensitivity({"widths": [3e-3, 1e-3]}).widths == (3e-3, 1e-3)
    assert parse_sensitivity({"widths": [1e-4, 1e-3]}).widths == (1e-4, 1e-3)  # linearised: check != width
    assert parse_sensitivity({"widths": [1e-3]}).widths == (1e-3,)
    for table, field in (
        ({"method": "smoothed", "widths": [1e-4, 1e-3]}, "sensitivity.widths"),
        ({"widths": [1e-3, 1e-3]}, "sensitivity.widths"),
        ({"method": "smooth"}, "sensitivity.method"),
        ({"widths": []}, "sensitivity.widths"),
        ({"widths": [3e-3, 2e-3, 1e-3]}, "sensitivity.widths"),
        ({"width": 1e-3}, "sensitivity.width"),
    ):
        with pytest.raises(SensitivitySpecError) as info:
            parse_sensitivity(table)
        assert info.value.field == field


def _refinement_setup(duration: float, refine_gradient: str = "smoothed"):
    study = shortened(load_study(CORPUS_DIR / "setpoint.toml"), duration)
    exp = build_experiment(study)
    spec = dataclasses.replace(study.tuning, refine_gradient=refine_gradient)
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))
    cost = CostModel(exp, spec, exp.w[:, None])
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return spec, space, cost, optuna.create_study()


def test_refinement_from_the_study_gains_lowers_the_unsmoothed_cost():
    spec, space, cost, ostudy = _refinement_setup(3.0)
    start = params_of(space, space.p0)
    assert np.allclose(space.to_p(start), space.p0)  # per-axis space: the study's own gains are a point of it
    result = refine_from(start, ostudy, cost, SurrogateCost(cost, space), space, spec)
    before = cost.evaluate(space.p0[:, None])[0].value
    after = cost.evaluate(space.to_p(result["params"])[:, None])[0].value  # independent re-evaluation
    assert after < before, result["stop_reason"]
    assert result["end_value"] == pytest.approx(after, rel=1e-12)
    assert result["stop_reason"] and result["nonfinite_penalties"] == 0


def test_linearised_refinement_descends_the_true_cost_and_lowers_it():
    """``refine_gradient = "linearised"``: the value L-BFGS-B sees is the unsmoothed cost itself (independently
    re-evaluated), one stage at the linearised width, and the refinement lowers it."""
    spec, space, cost, ostudy = _refinement_setup(3.0, "linearised")
    surrogate = SurrogateCost(cost, space)
    assert surrogate.model.kind == "linearised" and surrogate.model.widths == (3e-4,)
    theta = space.to_internal(params_of(space, space.p0))
    value, grad, _ = surrogate.value_and_gradient(theta, 3e-4)
    before = cost.evaluate(space.p0[:, None])[0].value
    assert value == pytest.approx(before, rel=1e-12) and np.all(np.isfinite(grad))
    result = refine_from(params_of(space, space.p0), ostudy, cost, surrogate, space, spec)
    after = cost.evaluate(space.to_p(result["params"])[:, None])[0].value
    assert after < before and len(result["stages"]) == 1, result["stop_reason"]


class _NanSurrogate:
    """A surrogate whose gradient is NaN on every other call: refinement must not pass it on."""

    def __init__(self, inner: SurrogateCost) -> None:
        self.inner, self.calls, self.model = inner, 0, inner.model

    def value_and_gradient(self, theta: np.ndarray, delta: float) -> tuple[float, np.ndarray, bool]:
        self.calls += 1
        value, grad, fallback = self.inner.value_and_gradient(theta, delta)
        return (math.nan, grad * math.nan, fallback) if self.calls % 2 == 0 else (value, grad, fallback)


def test_no_nan_reaches_the_optimizer(monkeypatch):
    spec, space, cost, ostudy = _refinement_setup(1.0)
    seen = []
    import workbench.tuning.refine as refine_module

    original = refine_module.minimize

    def spy(fun, x0, **kwargs):
        def checked(theta):
            value, grad = fun(theta)
            seen.append(math.isfinite(value) and bool(np.all(np.isfinite(grad))))
            return value, grad

        return original(checked, x0, **kwargs)

    monkeypatch.setattr(refine_module, "minimize", spy)
    surrogate = _NanSurrogate(SurrogateCost(cost, space))
    result = refine_from(params_of(space, space.p0), ostudy, cost, surrogate, space, spec)
    assert seen and all(seen) and result["nonfinite_penalties"] > 0


def test_corpus_files_exist():
    names = {p.name for p in Path(CORPUS_DIR).glob("*.toml")}
    assert set(SETPOINT_CASES + FLIGHT_CASES) <= names and len(names) >= 4


def test_smoothed_primitives_approach_the_nominal_ones_and_have_finite_slopes():
    import casadi as ca

    from workbench.control.primitives import magnitude, sig, sign

    x, d = ca.SX.sym("x"), ca.SX.sym("d")
    width = 1e-3
    xs = np.concatenate([-np.logspace(-2, 0, 7), np.logspace(-2, 0, 7)])
    for b in (0.2, 0.8):
        f = ca.Function("f", [x, d], [sig(x, b, d), sig(x, b), ca.jacobian(sig(x, b, d), x)])
        for v in xs:
            smooth, nominal, _ = (float(o) for o in f(v, width))
            assert abs(smooth - nominal) <= (1 - b) * width**2 / (2 * v**2) * abs(nominal) * 1.01 + 1e-15
        assert math.isfinite(float(f(0.0, width)[2])) and float(f(0.0, width)[0]) == 0.0
    g = ca.Function("g", [x, d], [sign(x, d), magnitude(x, d)])
    assert [float(v) for v in g(0.0, width)] == [0.0, width]


def test_the_numerics_group_exists_only_in_the_smoothed_loop():
    from workbench.sensitivity.smoothed import smoothed_experiment

    exp = build_experiment(shortened(load_study(CORPUS_DIR / "setpoint.toml"), 0.01))
    names = exp.model.layout.slot_names()
    assert "delta" not in names
    smoothed = smoothed_experiment(exp, 3e-4)
    assert smoothed.model.layout.slot_names() == (*names, "delta") and smoothed.p[-1] == 3e-4


def test_tune_refine_only_and_multistart(tmp_path):
    """``trials = 0``: no search, refinement from the study's own gains; two starts; tune --json keys kept."""
    import dataclasses

    from workbench.tuning.optimize import tune

    spec, space, cost, ostudy = _refinement_setup(1.0)
    spec = dataclasses.replace(spec, trials=0, refine_starts=2, refine_iterations=3)
    outcome = tune(ostudy, cost, space, spec, workers=1)
    r = outcome.refine
    assert r is not None and r["from"] == "study gains" and len(r["starts"]) == 2 and not r["start_projected"]
    assert {"start_value", "end_value", "iterations", "evaluations", "message"} <= set(r)
    assert r["end_value"] <= r["start_value"] == pytest.approx(cost.evaluate(space.p0[:, None])[0].value)
    assert outcome.best_value == pytest.approx(r["end_value"])


def test_tune_cli_rejects_bad_refinement_flags(tmp_path):
    from workbench.cli.main import main

    assert main(["tune", str(CORPUS_DIR / "setpoint.toml"), "--multistart", "0", "--out", str(tmp_path)]) == 2
    assert main(["tune", str(CORPUS_DIR / "setpoint.toml"), "--trials", "-1", "--out", str(tmp_path)]) == 2


def test_audit_page_of_one_short_case():
    from audit import AuditCase, CorpusAudit, audit_case
    from page import markdown

    case = audit_case(AuditCase(CORPUS_DIR / "setpoint.toml", 1.0, why="test"))
    page = markdown(CorpusAudit((case,)))
    assert "| setpoint (1 s) |" in page and "secant 0.5%" in page
    s = case.summary()
    assert s["gains"] == len(case.rows()) and 0.0 <= s["share_reported"] <= 1.0
    assert "| of effect |" in page and s["effect_gains"] <= s["secants_agree"]


def test_the_audit_counts_the_floor_share_among_the_gains_of_effect_apart():
    """Four gains at J = 10, by construction: one of effect reported within 25 %, one of effect null, one of no
    effect (elasticity 1e-4 by the secant) null, one whose secants disagree.  Floor share 1/3, of effect 1/2."""
    from audit import EFFECT_ELASTICITY, AuditCase, CaseAudit

    from workbench.sensitivity.results import MetricSensitivities

    g = np.array([1.1, np.nan, np.nan, 1.5])
    secants = np.array([[1.0, 1.02], [0.5, 0.5], [1e-3, 1e-3], [1.0, 2.0]])
    ms = MetricSensitivities(("a", "b", "c", "d"), np.ones(4), {COST: 10.0}, {COST: g}, 0.0, 0.0, estimates={COST: {EXACT: g}})
    s = CaseAudit(AuditCase(Path("x.toml"), why="synthetic"), 10.0, ms, secants, 1.0).summary()
    assert 1e-3 * 1.0 / 10.0 < EFFECT_ELASTICITY <= 0.5 / 10.0  # gain c is below the threshold, b above it
    assert s["secants_agree"] == 3 and s["floor_share"] == pytest.approx(1 / 3)
    assert s["effect_gains"] == 2 and s["effect_share"] == pytest.approx(0.5)


def test_bad_sensitivity_section_is_one_line_exit_2(tmp_path, capsys):
    from workbench.cli.main import main

    text = (CORPUS_DIR / "setpoint.toml").read_text() + '\n[sensitivity]\nmethod = "smooth"\n'
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["sensitivity", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sensitivity.method" in err and str(path) in err


def test_bad_refine_gradient_is_one_line_exit_2(tmp_path, capsys):
    from workbench.cli.main import main

    text = (CORPUS_DIR / "setpoint.toml").read_text().replace("[tuning]\n", '[tuning]\nrefine_gradient = "smooth"\n', 1)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["tune", str(path), "--refine-only", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "tuning.refine_gradient" in err and "linearised" in err


FLIGHT_DURATION = 4.0  # s: studies/flight.toml (rotor limits, 500 Hz sampling, delay, sensor noise)


@pytest.mark.parametrize("study", [ROOT / "studies" / "flight.toml", CORPUS_DIR / "setpoint-flight.toml"], ids=lambda p: p.stem)
def test_under_flight_conditions_only_width_confirmed_linearised_numbers_are_reported(study):
    """Under flight conditions E and L alone are off the secants (measured: up to 7.6x on 30 s), so the loop
    carries two smoothed copies and no exact one, and only L confirmed at ten times the width is reported;
    those match central secants of the unmodified flight loop, the others are null with the flight reason."""
    from workbench.sensitivity.verdict import (
        FLIGHT,
        FLIGHT_CHECK_FACTOR,
        FLIGHT_LINEARISED_RULE,
        FLIGHT_WIDTHS_AGREEMENT,
    )

    exp = build_experiment(shortened(load_study(study), FLIGHT_DURATION))
    assert exp.model.conditions is not None
    analysis = SensitivityAnalysis(exp, method=LINEARISED)
    assert analysis.linearised is not None and not analysis.linearised.exact_copy
    assert analysis.reported_widths == (3e-3, 3e-4)
    assert analysis.reported_widths[0] == pytest.approx(FLIGHT_CHECK_FACTOR * analysis.width, rel=1e-14)
    slots = reported_slots(exp)
    ms = analysis.metric_sensitivities(slots, cost_only=True)
    secants = central_secants(analysis, slots)
    assert ms.method["flight_conditions"] == FLIGHT_LINEARISED_RULE and ms.method["exact_derivative"] is False
    assert EXACT not in ms.estimates[COST]
    g = ms.gradients[COST]
    L, check = (ms.estimates[COST][f"{LINEARISED}@{w:g}"] for w in (analysis.width, analysis.reported_widths[0]))
    reported = np.isfinite(g)
    assert reported.any() and not reported.all()
    for j in np.nonzero(reported)[0]:
        assert ms.verdicts[COST][j].source == LINEARISED and g[j] == L[j]
        assert abs(L[j] - check[j]) <= FLIGHT_WIDTHS_AGREEMENT * max(abs(L[j]), abs(check[j]))
        nearer = min(relative(g[j : j + 1], secants[j : j + 1, 0])[0], relative(g[j : j + 1], secants[j : j + 1, 1])[0])
        assert nearer <= FLOOR_TOLERANCE, (slots[j], g[j], secants[j])
    assert all(ms.verdicts[COST][j].kind == FLIGHT for j in np.nonzero(~reported)[0])


def test_the_flight_verdict_needs_confirmation_and_a_non_negligible_effect():
    from workbench.sensitivity.verdict import judge_flight_linearised

    value, J = 0.2, 5.59
    lambda1 = judge_flight_linearised(-3.51, -2.14, value, J)  # studies/flight.toml, 30 s: secants -2.0, -2.2
    assert lambda1[1].ok is False and "not confirmed at width 0.003" in lambda1[1].reason
    assert judge_linearised(-5.55, -3.51, value, J)[1].source == LINEARISED  # the idealised rules would report L
    ok = judge_flight_linearised(-0.1708, -0.1660, 0.5, J)  # r4[theta]: secants -0.19, -0.18
    assert ok[0] == -0.1708 and ok[1].source == LINEARISED
    tiny = judge_flight_linearised(-0.05, -0.05, value, J)  # confirmed, |elasticity| 1.8e-3
    assert not tiny[1].ok and "elasticity" in tiny[1].reason
    assert not judge(-5.55, -3.51, value, J, flight=True)[1].ok  # the smoothed method: E confirmed by S only
