"""Requirements as hard constraints in tuning: feasibility from the storage, never-best, exit 4."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import tomllib

import numpy as np
import optuna
import pytest
from optuna.trial import TrialState

from studies import tuning_parts, tuning_study
from workbench.analysis.requirements import requirements
from workbench.study.build import build_experiment
from workbench.study.schema import parse_study
from workbench.study.tuning_spec import Constraint, TuningSpecError, parse_tuning
from workbench.tuning.constraints import COST, FEASIBLE, penalised
from workbench.tuning.objective import CostModel, Evaluation
from workbench.tuning.optimize import make_sampler, tune

STUDY = tuning_study(
    "constrained",
    """trials = 16
seed = 5
refine_iterations = 3
holdout = 0
""",
    """lambda1 = { low = 0.1, high = 10.0, log = true }
lambda2 = { low = 0.1, high = 10.0, log = true }
l1 = { low = 0.2, high = 5.0, log = true }
L1 = { low = 0.5, high = 3.0 }
""",
)
# The printed gains of this study reach peak |uF| = 12.36 N; the bound is met by some trials, not all.
PEAK_UF = 12.5
HOVER = 1.1 * 9.81  # N: the default plant's m g (rms.uF only; not constrained here)
CONSTRAINTS = f'[tuning.constraints]\n"peak.uF" = {{ max = {PEAK_UF} }}\n"min.uF" = {{ min = 2.0 }}\n'


def _setup(text: str, sampler: str = "tpe"):
    parts = tuning_parts(text.replace("[tuning.gains]", f'sampler = "{sampler}"\n[tuning.gains]') + CONSTRAINTS)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    ostudy = optuna.create_study(sampler=make_sampler(parts.study.tuning))
    return parts.study, parts.exp, parts.space, parts.cost, ostudy


def _independent(exp, space, params) -> dict[str, float]:
    """The constrained requirements re-simulated from the trial's parameters (not from its attributes)."""
    tr = exp.simulation.run(exp.x0, space.to_p(params), exp.w)
    r = requirements(tr.t, tr, HOVER)
    return {n: r[n].value for n in ("peak.uF", "min.uF")}


@pytest.mark.parametrize("sampler", ["tpe", "cmaes"])
def test_feasible_trials_meet_every_constraint_and_best_is_feasible(sampler):
    study, exp, space, cost, ostudy = _setup(STUDY, sampler)
    outcome = tune(ostudy, cost, space, study.tuning, workers=2)
    done = [t for t in ostudy.get_trials() if t.state == TrialState.COMPLETE]
    feasible = [t for t in done if t.user_attrs[FEASIBLE]]
    infeasible = [t for t in done if not t.user_attrs[FEASIBLE]]
    assert feasible and infeasible  # the constraint bites
    for t in feasible:
        got = _independent(exp, space, t.params)
        assert got["peak.uF"] <= PEAK_UF and got["min.uF"] >= 2.0
        assert t.user_attrs["requirements"] == pytest.approx(got, rel=1e-9)  # the values are stored
    for t in infeasible:
        got = _independent(exp, space, t.params)
        assert got["peak.uF"] > PEAK_UF or got["min.uF"] < 2.0
    assert outcome.best_value == pytest.approx(min(t.user_attrs[COST] for t in feasible))
    best = min(feasible, key=lambda t: t.user_attrs[COST])
    assert outcome.best_params == best.params
    for t in done:  # optuna's own record of the constraints, which TPE and optuna's best_trial use
        assert (max(t.constraints.values()) <= 0) == t.user_attrs[FEASIBLE]
    assert ostudy.best_trial.user_attrs[FEASIBLE]


def test_penalty_ranks_infeasible_after_feasible():
    spec = parse_tuning({"gains": {"eps": {"low": 0.1, "high": 1.0}}, "constraints": {"peak.uF": {"max": 20.0}}})
    bad = Evaluation(0.5, 0.0, violations=(1.0,))
    assert penalised(bad, spec, worst_feasible=3.0) > 3.0 > penalised(Evaluation(2.0, 0.0, violations=(0.0,)), spec, 3.0)
    worse = Evaluation(0.5, 0.0, violations=(10.0,))
    assert penalised(worse, spec, 3.0) > penalised(bad, spec, 3.0)


def test_constraint_names_and_bounds_are_validated():
    base = {"gains": {"eps": {"low": 0.1, "high": 1.0}}}
    with pytest.raises(TuningSpecError, match=r"did you mean 'peak\.uF'"):
        parse_tuning({**base, "constraints": {"peak.uf": {"max": 1.0}}})
    with pytest.raises(TuningSpecError, match="max"):
        parse_tuning({**base, "constraints": {"peak.uF": {"maximum": 1.0}}})
    with pytest.raises(TuningSpecError, match="min <= max"):
        parse_tuning({**base, "constraints": {"peak.uF": {"max": 1.0, "min": 2.0}}})
    spec = parse_tuning({**base, "constraints": {"overshoot.z": {"max": 0.05}}, "requirements": {"band": 0.05}})
    assert spec.constraints == (Constraint("overshoot.z", max=0.05),) and spec.requirements.band == 0.05


def test_rotor_constraint_without_actuators_is_refused():
    study = parse_study(tomllib.loads(STUDY + '[tuning.constraints]\n"saturation.rotor" = { max = 0.02 }\n'))
    exp = build_experiment(study)
    with pytest.raises(TuningSpecError, match="rotor1"):
        CostModel(exp, study.tuning, exp.w[:, None])


def test_constrained_refinement_ends_feasible():
    study, exp, space, cost, ostudy = _setup(STUDY)
    spec = dataclasses.replace(study.tuning, trials=8, refine_iterations=4)
    outcome = tune(ostudy, cost, space, spec, workers=2)
    assert outcome.refine is not None and outcome.refine["method"] == "SLSQP"
    assert outcome.refine["end_value"] <= outcome.refine["start_value"]
    got = _independent(exp, space, outcome.best_params)
    assert got["peak.uF"] <= PEAK_UF and got["min.uF"] >= 2.0


def _cli(tmp_path, text: str, *extra: str) -> subprocess.CompletedProcess:
    path = tmp_path / "s.toml"
    path.write_text(text)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench",
            "tune",
            str(path),
            "--out",
            str(tmp_path / "out"),
            "--json",
            str(tmp_path / "r.json"),
            "--trials",
            "4",
            *extra,
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
def test_unmeetable_constraint_exits_4_with_one_line(tmp_path):
    # hover needs m g = 9.81 N: no gains keep |uF| under 1 N
    res = _cli(tmp_path, STUDY + '[tuning.constraints]\n"peak.uF" = { max = 1.0 }\n')
    assert res.returncode == 4, res.stderr
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stdout.splitlines() if ln.startswith("no feasible trial")]
    assert len(lines) == 1 and "peak.uF <= 1" in lines[0]
    record = json.loads((tmp_path / "r.json").read_text())
    assert record["best_value"] is None and record["best_gains"] is None


@pytest.mark.slow
def test_undefined_or_unknown_constraint_is_bad_input(tmp_path):
    res = _cli(tmp_path, STUDY + '[tuning.constraints]\n"overshoot.phi" = { max = 0.1 }\n')
    assert res.returncode == 2 and "not a set-point" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    res = _cli(tmp_path, STUDY + '[tuning.constraints]\n"overshot.z" = { max = 0.1 }\n')
    assert res.returncode == 2 and "did you mean 'overshoot.z'" in res.stderr


@pytest.mark.slow
def test_tuned_gains_meet_the_constraints_in_a_fresh_simulate(tmp_path):
    text = STUDY + CONSTRAINTS
    res = _cli(tmp_path, text, "--workers", "2")
    assert res.returncode == 0, res.stderr
    record = json.loads((tmp_path / "r.json").read_text())
    assert record["requirements"]["peak.uF"]["tuned_pass"] is True
    sim = subprocess.run(
        [
            sys.executable,
            "-m",
            "workbench",
            "simulate",
            str(tmp_path / "s.toml"),
            "--gains",
            str(tmp_path / "out" / "tuned-gains.toml"),
            "--json",
            str(tmp_path / "sim.json"),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert sim.returncode == 0, sim.stderr
    reqs = json.loads((tmp_path / "sim.json").read_text())["requirements"]
    assert reqs["peak.uF"] <= PEAK_UF and reqs["min.uF"] >= 2.0
    assert np.isclose(reqs["peak.uF"], record["requirements"]["peak.uF"]["tuned"], rtol=1e-9)
    report = (tmp_path / "out" / "index.md").read_text()
    assert "Effort and peaks" in report and "{'" not in report
    # the refinement is described as what it ran: SLSQP on the smoothed surrogate, not exact gradients
    assert record["refine"]["method"] == "SLSQP" and record["refine"]["surrogate"] == "smoothed"
    assert "(SLSQP, gradients of the smoothed surrogate" in report and "exact gradients" not in report


@pytest.mark.slow
def test_resuming_under_other_constraints_is_refused(tmp_path):
    assert _cli(tmp_path, STUDY + CONSTRAINTS).returncode == 0
    res = _cli(tmp_path, STUDY + '[tuning.constraints]\n"peak.uF" = { max = 30.0 }\n')
    assert res.returncode == 2 and "other [tuning.constraints] (peak.uF <= 12.5, min.uF >= 2)" in res.stderr


def test_bound_warnings_and_readable_gains():
    from workbench.tuning.report import bound_warnings, fmt_gain
    from workbench.tuning.space import Dimension

    class Space:
        dims = (Dimension("l1", 0.2, 5.0, True, (0,)), Dimension("eps", 0.0, 10.0, False, (1,)))

    # log range: ln(4.99/0.2) / ln(25) = 0.9994 -> flagged; 0.05 of a linear [0, 10] is 0.5 % -> flagged
    got = bound_warnings(Space(), {"l1": 4.99, "eps": 0.05})
    assert len(got) == 2 and "upper bound 5" in got[0] and "lower bound 0" in got[1] and "widen" in got[0]
    assert bound_warnings(Space(), {"l1": 4.5, "eps": 0.2}) == []  # 0.967 and 2 % of the range
    assert fmt_gain((19.999999999999996,) * 3) == "20 (every axis)" and fmt_gain(4.999999999999999) == "5"
