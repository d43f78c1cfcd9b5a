"""Tuning under flight conditions: ``[tuning.<section>]`` conditions reach
the tuning experiment only, and robust draws carry the plant deviations and the sensor noise
(common random numbers) into the values, the constraints and the gradients.

Each check compares against an independent computation: the study's own experiment, a direct
Monte Carlo of the same seeds, or central finite differences."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from conftest import PAPER_STUDY, ROOT, shortened

from workbench.analysis.montecarlo import run_draws, run_montecarlo, run_seeds
from workbench.model.conditions import Actuators
from workbench.paper.digits import RESULTS_DIGITS, rounded
from workbench.study.build import build_experiment
from workbench.study.schema import StudyError, load_study, parse_study
from workbench.study.sensitivity_spec import SMOOTHING_WIDTHS
from workbench.study.tuning_spec import Constraint, RobustSpec
from workbench.tuning.constraints import constraint_gradients
from workbench.tuning.objective import CostModel
from workbench.tuning.space import SearchSpace

FLIGHT_STUDY = ROOT / "studies" / "flight.toml"
DURATION = 0.5  # s: 500 steps; enough for the noise and the plant draws to move the cost
DRAWS = 3


def test_paper_tuning_actuators_reach_tune_only():
    study = load_study(PAPER_STUDY)
    assert study.conditions is None  # simulate and reproduce: the idealised loop of Table 1
    assert study.tuning is not None and study.tuning.conditions is not None
    tuned = study.for_tuning()
    a = tuned.conditions.actuators
    assert a == Actuators(T_min=0.0, T_max=pytest.approx(2 * 1.1 * 9.81 / 4, rel=0.01))
    assert "saturation.rotor" in {c.name for c in study.tuning.constraints}
    ideal, tuning = build_experiment(shortened(study, DURATION)), build_experiment(shortened(tuned, DURATION))
    assert "T_max" not in ideal.model.layout.names and "rotor1" not in ideal.model.signal_names
    assert "T_max" in tuning.model.layout.names and "rotor1" in tuning.model.signal_names
    # the study the other commands build is bit for bit the one without the [tuning] section
    raw = tomllib.loads(PAPER_STUDY.read_text())
    raw.pop("tuning")
    bare = build_experiment(shortened(parse_study(raw), DURATION))
    a_run, b_run = ideal.simulation.run(ideal.x0, ideal.p), bare.simulation.run(bare.x0, bare.p)
    np.testing.assert_array_equal(a_run.states, b_run.states)


def test_tuning_section_replaces_the_study_section_of_its_name():
    raw = tomllib.loads(FLIGHT_STUDY.read_text())
    raw["tuning"]["actuators"] = {"T_min": 0.5, "T_max": 4.0}
    study = parse_study(raw)
    merged = study.for_tuning().conditions
    assert merged.actuators == Actuators(0.5, 4.0) and study.conditions.actuators.T_max == 6.0
    assert merged.sampling == study.conditions.sampling and merged.sensors == study.conditions.sensors


@pytest.mark.parametrize(
    ("section", "value", "field"),
    [
        ("actuators", {"T_min": 3.0, "T_max": 2.0}, "tuning.actuators.T_max"),
        ("sampling", {"rate": 300.0}, "tuning.sampling.rate"),
        ("uncertainty", {"m": {"uniform": 150}}, "tuning.uncertainty.m.uniform"),
    ],
)
def test_bad_tuning_conditions_name_the_field(section, value, field):
    raw = tomllib.loads(PAPER_STUDY.read_text())
    raw["tuning"][section] = value
    with pytest.raises(StudyError) as exc:
        parse_study(raw)
    assert exc.value.field == field


@pytest.fixture(scope="module")
def robust():
    """The flight study's tuning, robust over DRAWS draws of disturbances, plants and noise."""
    study = shortened(load_study(FLIGHT_STUDY), DURATION)
    spec = dataclasses.replace(
        study.tuning, robust=RobustSpec(draws=DRAWS, statistic="mean"), seed=11, constraints=(Constraint("peak.uF", max=1e3),)
    )
    exp = build_experiment(study, montecarlo=True)
    cost = CostModel.from_runs(exp, spec, run_draws(exp, run_seeds(spec.seed, DRAWS)))
    space = SearchSpace.build(spec.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))
    return exp, spec, cost, space


def test_robust_draws_differ_per_draw_and_are_common_to_every_trial(robust):
    exp, spec, cost, _ = robust
    layout = exp.model.layout
    P0 = cost.draw_parameters(exp.p)
    m = P0[layout.slice("delta_m")].ravel()
    assert np.unique(m).size == DRAWS and np.all(np.abs(m) <= 0.1)  # one plant per draw
    other = exp.p.copy()
    other[layout.slice("lambda1")] = 3.0
    P1 = cost.draw_parameters(other)
    deltas = [n for n in layout.names if n.startswith("delta_")]
    for n in deltas:  # the same plants for another trial (common random numbers)
        np.testing.assert_array_equal(P1[layout.slice(n)], P0[layout.slice(n)])
    # the noise differs per draw and is the run seed's
    d = run_draws(exp, run_seeds(spec.seed, DRAWS))
    assert not np.array_equal(d.V[0], d.V[1])
    # values: the mean over a direct Monte Carlo of the same seeds (an independent batch)
    mc = run_montecarlo(exp, DRAWS, spec.seed)
    direct = np.mean([sum(r["metrics"]["rmse"].values()) for r in mc.per_run])
    first, again = cost.evaluate(np.column_stack([exp.p, other, exp.p]))[::2]
    assert first.value == pytest.approx(direct, rel=1e-12)
    assert again.value == first.value  # the same draws on a second evaluation
    worst = max(float(np.abs(mc.signals[k, mc.rows.index("uF")]).max()) for k in range(DRAWS))
    assert first.requirements["peak.uF"] == pytest.approx(worst, rel=1e-12)


def test_robust_gradient_matches_central_differences_at_fixed_draws(robust):
    _, _, cost, space = robust
    grad = cost.gradient_function(space)
    theta = np.array([(lo + hi) / 2 for lo, hi in space.internal_bounds()])  # the middle of the search box
    for k in (0, DRAWS - 1):
        column = cost.draws[:, k]
        _, g = grad(theta, column)
        g = np.asarray(g).ravel()
        for i in (0, len(theta) - 1):
            h = 1e-6 * max(1.0, abs(theta[i]))
            up, down = theta.copy(), theta.copy()
            up[i] += h
            down[i] -= h
            fd = (float(grad(up, column)[0]) - float(grad(down, column)[0])) / (2 * h)
            assert g[i] == pytest.approx(fd, rel=1e-4, abs=1e-8)


@pytest.mark.parametrize("smoothed", [False, True])
def test_robust_constraint_jacobian_matches_central_differences_at_fixed_draws(robust, smoothed):
    """The constraint Jacobians SLSQP uses (the smoothed loop's, as refinement runs; and the
    unmodified loop's exact ones) against central differences of the same functions."""
    _, spec, cost, space = robust
    grads = constraint_gradients(cost, space, spec, smoothed=smoothed)
    assert [c.name for c in grads.constraints] == ["peak.uF"]
    theta = np.array([(lo + hi) / 2 for lo, hi in space.internal_bounds()])
    column = cost.draws[:, 1]
    extra = (SMOOTHING_WIDTHS[0],) if smoothed else ()
    jac = np.asarray(grads.function(theta, column, *extra)[3])
    for i in (0, len(theta) - 1):
        h = 1e-6 * max(1.0, abs(theta[i]))
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        fd = (float(grads.function(up, column, *extra)[2]) - float(grads.function(down, column, *extra)[2])) / (2 * h)
        assert jac[0, i] == pytest.approx(fd, rel=1e-4, abs=1e-8)
    if smoothed:
        return
    # the peak on this draw is the one a direct simulation of its plant and noise gives
    d = run_draws(cost.experiment, run_seeds(spec.seed, DRAWS), space.to_p(space.from_internal(theta)))
    tr = cost.experiment.simulation.run(cost.experiment.x0, d.P[:, 1], d.W[:, 1], d.V[1])
    assert float(grads.function(theta, column)[2]) == pytest.approx(np.abs(tr["uF"]).max(), rel=1e-12)


def test_linearised_gradient_model_keeps_the_unmodified_values_under_flight_conditions(robust):
    """``refine_gradient = "linearised"`` on the robust flight study: the cost and the constrained requirement
    the SLSQP refinement sees are the unmodified loop's (the exact model's, to round-off) on every draw,
    and their gradients are finite."""
    _, spec, cost, space = robust
    lin_spec = dataclasses.replace(spec, refine_gradient="linearised")
    lin_cost = CostModel(cost.experiment, lin_spec, cost.draws, cost.columns)
    lin = constraint_gradients(lin_cost, space, lin_spec)
    exact = constraint_gradients(cost, space, spec, smoothed=False)
    assert lin.kind == "linearised" and lin.widths == (3e-4,)
    theta = np.array([(lo + hi) / 2 for lo, hi in space.internal_bounds()])
    for k in range(cost.draws.shape[1]):
        column = cost.draws[:, k]
        a, b = lin.function(theta, column, 3e-4), exact.function(theta, column)
        assert float(a[0]) == pytest.approx(float(b[0]), rel=1e-12) and float(a[2]) == pytest.approx(float(b[2]), rel=1e-12)
        assert np.all(np.isfinite(np.asarray(a[1]))) and np.all(np.isfinite(np.asarray(a[3])))


# ---- reproduce: the gain sets under flight conditions --------------------------------------------

TUNED_GAINS = ROOT / "reports" / "tune" / "paper-4.1" / "tuned-gains.toml"
REPRODUCE_RUNS = 3


def _workbench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "workbench", *args], check=False, capture_output=True, text=True, timeout=900, cwd=ROOT)


@pytest.mark.skipif(not TUNED_GAINS.is_file(), reason="no shipped tuned gains")
@pytest.mark.slow
def test_reproduce_flight_section_equals_a_direct_montecarlo(tmp_path):
    out = tmp_path / "paper"
    res = _workbench(
        "reproduce", "--duration", "1.0", "--runs", str(REPRODUCE_RUNS), "--no-checks", "--out", str(out), "--tuned", str(TUNED_GAINS)
    )
    assert res.returncode == 0, res.stderr
    assert "under flight conditions" in res.stdout and "tuned" in res.stdout
    assert "under flight conditions" in (out / "index.md").read_text()
    flight = json.loads((out / "results.json").read_text())["flight_conditions"]
    assert set(flight["gain_sets"]) == {"printed", "filter-fix", "tuned"}
    # the same runs, independently: workbench montecarlo on a study file that declares the sections
    study = tmp_path / "flying.toml"
    study.write_text(PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 1.0") + "\n" + flight["conditions"] + "\n")
    for label, gains in (("printed", None), ("filter-fix", "filter-fix"), ("tuned", str(TUNED_GAINS))):
        mine = flight["gain_sets"][label]
        assert mine["runs"] == REPRODUCE_RUNS
        args = [  # the certificate's held-out run seeds, each as --run-seed
            "montecarlo",
            str(study),
            *(a for seed in mine["run_seeds"] for a in ("--run-seed", str(seed))),
            "--json",
            str(tmp_path / f"{label}.json"),
            *(["--gains", gains] if gains else []),
        ]
        direct = _workbench(*args)
        assert direct.returncode == 0, direct.stderr
        theirs = rounded(json.loads((tmp_path / f"{label}.json").read_text()), RESULTS_DIGITS)  # as committed
        for c, v in theirs["metrics"]["rmse"].items():
            assert mine["metrics"]["rmse"][c]["mean"] == v["mean"]
            assert mine["metrics"]["rmse"][c]["worst"] == v["worst"]
        for name in ("rms.uF", "tv.u1", "peak.rotor", "saturation.rotor", "min.uF"):
            assert mine["requirements"][name] == theirs["requirements"][name], name
        passes = {r["name"]: r["passes"] for r in mine["certificate"]["requirements"]}
        assert {r["name"]: r["passes"] for r in theirs["constraints"]} == passes  # the certificate, recounted
    # the nominal gain sets' requirement tables: the values workbench simulate --json reports for the same study
    nominal = json.loads((out / "results.json").read_text())["gain_sets"]["printed"]["requirements"]
    short = tmp_path / "short.toml"
    short.write_text(PAPER_STUDY.read_text().replace("duration = 30.0", "duration = 1.0"))
    sim = _workbench("simulate", str(short), "--json", str(tmp_path / "sim.json"))
    assert sim.returncode == 0, sim.stderr
    assert nominal["ntsm-dsc"] == rounded(json.loads((tmp_path / "sim.json").read_text())["requirements"], RESULTS_DIGITS)
    assert "Requirements on the simulated trajectories" in (out / "index.md").read_text()


def test_reproduce_without_tuned_gains_notes_the_skip(tmp_path):
    from workbench.paper.reproduce import reproduce

    rep = reproduce(PAPER_STUDY, None, tmp_path, duration=0.5, runs=2, with_checks=False, tuned_path=tmp_path / "missing.toml")
    assert [g.label for g in rep.flight] == ["printed"]
    assert rep.flight_notes and "does not exist" in rep.flight_notes[0]


def test_sensitivity_of_a_study_under_flight_conditions(tmp_path):
    """The smoothed surrogate under flight conditions keeps them (rotor limits, sampling, noise, plant
    deviations: its p is the study's with the width appended): `workbench sensitivity` on the shipped
    flight study runs, and its largest reported gradient of rmse.z agrees with a central secant of
    the unmodified loop (relative step 0.5 %, the scale the verdict promises)."""
    out = tmp_path / "s.json"
    res = _workbench("sensitivity", str(FLIGHT_STUDY), "--duration", "2", "--json", str(out))
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    reported = {k: v for k, v in doc["gradients"]["rmse.z"].items() if v is not None}
    assert reported, doc["verdicts"]
    name, value = max(reported.items(), key=lambda kv: abs(kv[1]))
    exp = build_experiment(shortened(load_study(FLIGHT_STUDY), 2.0))
    index = exp.model.layout.slot_names().index(name)
    h = 0.005 * exp.p[index]

    def rmse_z(p: np.ndarray) -> float:
        return float(np.sqrt(np.mean(exp.simulation.run(exp.x0, p, exp.w)["err_z"] ** 2)))

    up, down = exp.p.copy(), exp.p.copy()
    up[index] += h
    down[index] -= h
    assert value == pytest.approx((rmse_z(up) - rmse_z(down)) / (2 * h), rel=0.25)
