"""Tuning: constraints hold in every completed trial, failures are data, resume, refinement, seeds."""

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
from workbench.study.build import build_experiment
from workbench.study.schema import StudyError, parse_study
from workbench.study.tuning_spec import TuningSpecError, parse_tuning
from workbench.tuning.objective import CostModel
from workbench.tuning.optimize import STAGE, tune
from workbench.tuning.space import SearchSpace

STUDY = tuning_study(
    "tune-test",
    """trials = 8
seed = 11
refine_iterations = 3
holdout = 2
""",
    """lambda1 = { low = 0.1, high = 10.0, log = true }
lambda2 = { low = 0.1, high = 10.0, log = true }
L1 = { low = 0.5, high = 3.0 }
L2 = { ratio = [0.05, 1.0] }
L4 = { ratio = [0.05, 1.0] }
"c2[theta]" = { low = 0.5, high = 0.95 }
""",
)


def _setup(text: str = STUDY, storage: str | None = None, name: str = "t"):
    parts = tuning_parts(text)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    ostudy = optuna.create_study(
        storage=storage, study_name=name, load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=parts.study.tuning.seed)
    )
    return parts.study, parts.exp, parts.space, parts.cost, ostudy


def test_every_completed_trial_meets_the_conditions_and_best_beats_start():
    study, exp, space, cost, ostudy = _setup()
    outcome = tune(ostudy, cost, space, study.tuning, workers=2)
    done = [t for t in ostudy.get_trials() if t.state == TrialState.COMPLETE]
    assert len(done) >= 8
    slots = exp.model.layout.slot_names()
    for t in done:
        p = space.to_p(t.params)
        exp.model.layout.validate(exp.model.layout.values(p))  # raises on any broken rule
        L1, L2 = p[slots.index("L1")], p[slots.index("L2")]
        assert L1**2 >= 4 * L2
        for axis in ("phi", "theta", "psi"):
            assert p[slots.index(f"L3[{axis}]")] ** 2 > 4 * p[slots.index(f"L4[{axis}]")]
    assert np.isfinite(outcome.best_value) and outcome.best_value < outcome.start_value
    assert outcome.refine is not None and outcome.refine["evaluations"] > 0
    again = cost.evaluate(space.to_p(outcome.best_params)[:, None])[0]  # the best, recomputed from its gains
    assert again.reason is None and again.value == pytest.approx(outcome.best_value, rel=1e-12)
    assert any(t.user_attrs.get(STAGE) == "refine" for t in ostudy.get_trials())


def test_resume_keeps_every_earlier_trial(tmp_path):
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    text = STUDY.replace("trials = 8", "trials = 4").replace("refine_iterations = 3", "refine_iterations = 0")
    study, _exp, space, cost, ostudy = _setup(text, storage)
    tune(ostudy, cost, space, study.tuning, workers=1)
    first = [(t.number, t.params, t.value) for t in ostudy.get_trials()]
    study2, _, space2, cost2, ostudy2 = _setup(text.replace("trials = 4", "trials = 7"), storage)
    tune(ostudy2, cost2, space2, study2.tuning, workers=1)
    again = [(t.number, t.params, t.value) for t in ostudy2.get_trials()]
    assert again[:4] == first and len(again) == 7


def test_same_seed_reproduces_single_worker_trials():
    text = STUDY.replace("refine_iterations = 3", "refine_iterations = 0").replace("trials = 8", "trials = 5")
    runs = []
    for _ in range(2):
        study, _, space, cost, ostudy = _setup(text)
        tune(ostudy, cost, space, study.tuning, workers=1)
        runs.append([(t.params, t.value) for t in ostudy.get_trials()])
    assert runs[0] == runs[1]
    study, _, space, cost, ostudy = _setup(text.replace("seed = 11", "seed = 12"))
    tune(ostudy, cost, space, study.tuning, workers=1)
    assert [t.params for t in ostudy.get_trials()] != [r[0] for r in runs[0]]


def test_the_trials_depend_on_the_batch_not_on_the_threads():
    """[tuning] batch trials are asked together and evaluated on --workers threads: 1 or 2 threads
    give the same trials and values (batches of 4 and 3, each on the lane kernel alike)."""
    text = STUDY.replace("refine_iterations = 3", "refine_iterations = 0").replace("trials = 8", "trials = 7\nbatch = 4")
    runs = []
    for workers in (1, 2):
        study, _, space, cost, ostudy = _setup(text)
        assert study.tuning.batch == 4
        tune(ostudy, cost, space, study.tuning, workers=workers)
        runs.append([(t.params, t.value, t.state) for t in ostudy.get_trials()])
    assert len(runs[0]) == 7 and runs[0] == runs[1]


@pytest.mark.parametrize("value", [0, -1, 1.5, "4"])
def test_a_bad_batch_is_a_study_error(value):
    with pytest.raises(TuningSpecError, match="must be an integer in") as err:
        parse_tuning({"batch": value, "gains": {"eps": {"low": 0.1, "high": 1.0}}})
    assert err.value.field == "tuning.batch"


def test_a_diverging_trial_is_a_failed_trial_and_never_best():
    text = STUDY.replace('"c2[theta]" = { low = 0.5, high = 0.95 }', "eps2 = { low = 1e-3, high = 50.0, log = true }")
    text = text.replace("[reference]", '[disturbance]\nd5 = "10*sin(3*t)"\n[reference]').replace("trials = 8", "trials = 16")
    study, _exp, space, cost, ostudy = _setup(text)
    outcome = tune(ostudy, cost, space, study.tuning, workers=2)
    failed = [t for t in ostudy.get_trials() if t.state == TrialState.FAIL]
    assert failed, "expected some diverging trials"
    assert all(t.user_attrs["fail_reason"] for t in failed)
    assert all(t.values is None for t in failed)
    assert outcome.best_params not in [t.params for t in failed if t.user_attrs[STAGE] == "search"]
    again = cost.evaluate(space.to_p(outcome.best_params)[:, None])[0]  # the best trial's gains do not diverge
    assert again.reason is None and again.value == pytest.approx(outcome.best_value, rel=1e-12)


@pytest.mark.parametrize(
    "gains, fragment",
    [
        ("L2 = { low = 0.1, high = 0.2 }", "ratio"),
        ("b1 = { low = 0.5, high = 1.0 }", "0 < b1 < 1"),
        ("p1 = { low = 0.3, high = 0.9 }", "0.5 <= p1 < 1"),
        ("lamda1 = { low = 0.1, high = 1.0 }", "did you mean 'lambda1'"),
        ("m = { low = 1.0, high = 2.0 }", "not a gain"),
        ("L1 = { low = 0.1, high = 0.5 }", "cannot meet"),
        ('"eps2[yaw]" = { low = 0.1, high = 1.0 }', "no axis"),
        ("eps = { low = 2.0, high = 1.0 }", "low < high"),
    ],
)
def test_bad_tuning_ranges_are_refused(gains, fragment):
    text = STUDY.split("[tuning.gains]")[0] + "[tuning.gains]\n" + gains + "\n"
    with pytest.raises((StudyError, TuningSpecError)) as info:
        study = parse_study(tomllib.loads(text))
        exp = build_experiment(study)
        SearchSpace.build(study.tuning.gains, exp.model.layout, exp.p, tuple(s.name for s in exp.model.controller.gain_specs))
    assert fragment in str(info.value)


def test_tuning_section_validation():
    with pytest.raises(StudyError, match=r"tuning\.sampler"):
        parse_study(tomllib.loads(STUDY.replace("seed = 11", 'seed = 11\nsampler = "tpee"')))
    with pytest.raises(StudyError, match=r"tuning\.robust\.statistic"):
        parse_study(tomllib.loads(STUDY + '\n[tuning.robust]\ndraws = 2\nstatistic = "median"\n'))
    spec = parse_tuning({"gains": {"eps": {"low": 0.1, "high": 1.0}}, "robust": {"draws": 4, "statistic": "cvar0.75"}})
    assert spec.robust.cvar_level == 0.75


def test_robust_cvar_selects_the_worst_draws():
    text = STUDY + '\n[tuning.robust]\ndraws = 4\nstatistic = "cvar0.5"\n'
    study = parse_study(tomllib.loads(text))
    exp = build_experiment(study, montecarlo=True)
    W = np.random.default_rng(0).uniform(size=(exp.model.scenario.w.numel(), 4))
    cost = CostModel(exp, study.tuning, W)
    per_draw = [cost.function(exp.x0, exp.p, W[:, k])[0] for k in range(4)]
    per_draw = np.array([float(v) for v in per_draw])
    ev = cost.evaluate(exp.p[:, None])[0]
    assert abs(ev.value - np.sort(per_draw)[-2:].mean()) < 1e-12


@pytest.mark.slow
def test_tune_cli_writes_fragment_json_and_report(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(STUDY.replace("trials = 8", "trials = 4"))
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "workbench", "tune", str(path), "--out", str(out), "--json", str(tmp_path / "r.json"), "--workers", "2"],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    record = json.loads((tmp_path / "r.json").read_text())
    assert record["best_value"] < record["start_value"] and record["trials"]["complete"] >= 4
    fragment = (out / "tuned-gains.toml").read_text()
    assert "[controller.gains]" in fragment and "lambda1" in fragment
    sim = subprocess.run(
        [sys.executable, "-m", "workbench", "simulate", str(path), "--gains", str(out / "tuned-gains.toml")],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert sim.returncode == 0, sim.stderr
    for f in ("index.html", "index.md", "history.png", "optuna.db"):
        assert (out / f).is_file()


@pytest.mark.slow
def test_multi_objective_nsga2_gives_a_pareto_front(tmp_path):
    text = STUDY.replace("seed = 11", 'seed = 11\nsampler = "nsga2"\nmulti_objective = true').replace("trials = 8", "trials = 6")
    path = tmp_path / "mo.toml"
    path.write_text(text)
    out = tmp_path / "out"
    res = subprocess.run(
        [sys.executable, "-m", "workbench", "tune", str(path), "--out", str(out), "--workers", "2", "--json", str(tmp_path / "r.json")],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    ostudy = optuna.load_study(study_name="tune-test", storage=f"sqlite:///{out / 'optuna.db'}")
    front = ostudy.best_trials
    assert front and all(len(t.values) == 2 for t in front)
    for a in front:  # no member of the front dominates another
        assert not any(b.values[0] <= a.values[0] and b.values[1] <= a.values[1] and b.values != a.values for b in front)
    assert (out / "pareto.png").is_file()


def test_same_seed_gives_the_same_trials_in_memory_and_journaled_to_sqlite(tmp_path):
    text = STUDY.replace("refine_iterations = 3", "refine_iterations = 0").replace("trials = 8", "trials = 5")
    runs = []
    for storage in (None, f"sqlite:///{tmp_path / 'o.db'}"):
        study, _, space, cost, ostudy = _setup(text, storage)
        tune(ostudy, cost, space, study.tuning, workers=2, shared=False)
        runs.append([(t.number, t.params, t.value, t.state, t.user_attrs[STAGE]) for t in ostudy.get_trials()])
    assert runs[0] == runs[1] and len(runs[0]) == 5


def test_the_search_reads_the_trials_other_workers_tell_and_never_twice_its_own():
    from workbench.tuning.mirror import WORKER, SearchMirror

    _study, _exp, space, _cost, ostudy = _setup()
    dists = space.distributions()
    params = {k: (d.low + d.high) / 2 for k, d in dists.items()}
    foreign = optuna.trial.create_trial(params=params, distributions=dists, value=1.0, user_attrs={STAGE: "search"})
    ostudy.add_trial(foreign)  # told by another worker before this one starts
    mirror = SearchMirror(ostudy, shared=True)
    assert len(mirror.memory.trials) == 1 and mirror.search_count == 1 and mirror.best.value == 1.0
    trial = mirror.ask(dists)
    mirror.memory.tell(trial, 0.5)
    mirror.journal(trial)  # in the storage now, with the worker's token
    ostudy.add_trial(
        optuna.trial.create_trial(params=params, distributions=dists, value=2.0, user_attrs={STAGE: "search"})
    )  # another worker, meanwhile
    mirror.sync()
    assert [t.value for t in mirror.memory.trials] == [1.0, 0.5, 2.0]  # the own trial once, the new foreign one
    assert mirror.search_count == 3 and mirror.best.value == 0.5 and mirror.worst_feasible is None
    stored = ostudy.get_trials()
    assert [t.value for t in stored] == [1.0, 0.5, 2.0] and stored[1].user_attrs[WORKER] == mirror.token
    assert all(t.state == TrialState.COMPLETE for t in stored)
    alone = SearchMirror(ostudy, shared=False)
    ostudy.add_trial(foreign)
    alone.sync()  # a storage this process alone writes: nothing to read back
    assert len(alone.memory.trials) == 3


def test_a_worker_that_fails_withdraws_its_reservation_so_others_need_not_wait():
    from workbench.tuning.mirror import SearchMirror
    from workbench.tuning.optimize import global_search

    study, _exp, space, _cost, ostudy = _setup()

    class Broken:
        def evaluate(self, P, threads=None):
            raise RuntimeError("the cost failed")

    with pytest.raises(RuntimeError, match="the cost failed"):
        global_search(ostudy, Broken(), space, study.tuning, workers=1, shared=True)
    assert not ostudy.trials  # nothing was told
    assert SearchMirror(ostudy, shared=True).left(study.tuning.trials) == study.tuning.trials  # nor held back


def test_no_search_trial_is_left_running_in_the_storage(tmp_path):
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    text = STUDY.replace("trials = 8", "trials = 4").replace("refine_iterations = 3", "refine_iterations = 0")
    study, _exp, space, cost, ostudy = _setup(text, storage)
    seen = []

    def progress(done, total, note):  # every told trial is in the storage when it is reported
        seen.append((done, len(optuna.load_study(study_name="t", storage=storage).get_trials())))

    from workbench.tuning.optimize import global_search

    global_search(ostudy, cost, space, study.tuning, workers=2, progress=progress, shared=False)
    assert seen and all(stored >= done for done, stored in seen)
    assert all(t.state.is_finished() for t in ostudy.get_trials()) and len(ostudy.get_trials()) == 4


class _Distance:
    """A cost without simulation: the squared distance of each column to the first one."""

    def evaluate(self, P, threads=None):
        from workbench.tuning.objective import Evaluation

        return [Evaluation(float(np.sum((P[:, i] - P[:, 0]) ** 2)), 0.0) for i in range(P.shape[1])]


class _Stuck(optuna.samplers.BaseSampler):
    """A sampler that always proposes the middle of every distribution."""

    def infer_relative_search_space(self, study, trial):
        return {}

    def sample_relative(self, study, trial, search_space):
        return {}

    def sample_independent(self, study, trial, param_name, param_distribution):
        return (param_distribution.low + param_distribution.high) / 2


def test_a_proposal_that_repeats_a_stored_trial_is_asked_again():
    from workbench.tuning.mirror import SearchMirror

    _study, _exp, space, _cost, _ = _setup()
    dists = space.distributions()
    first = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3)).ask(dists).params  # what seed 3 proposes first
    ostudy = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    ostudy.add_trial(optuna.trial.create_trial(params=first, distributions=dists, value=1.0, user_attrs={STAGE: "search"}))
    mirror = SearchMirror(ostudy, shared=False)
    mirror.reserve(1)
    trial = mirror.ask(dists)
    assert trial is not None and trial.params != first and mirror.repeats == 1


def test_a_sampler_that_proposes_only_known_parameters_ends_the_search():
    from workbench.tuning.mirror import RESAMPLES, SearchMirror
    from workbench.tuning.optimize import global_search

    study, _exp, space, _cost, _ = _setup()
    ostudy = optuna.create_study(sampler=_Stuck())
    spec = dataclasses.replace(study.tuning, trials=10, batch=3)
    assert global_search(ostudy, _Distance(), space, spec, workers=1, shared=False) == 1  # the middle once, then nothing new
    assert len(ostudy.get_trials()) == 1
    mirror = SearchMirror(ostudy, shared=False)
    mirror.reserve(1)
    assert mirror.ask(space.distributions()) is None and mirror.repeats == RESAMPLES + 1 and mirror.outstanding == 0


def test_the_count_left_subtracts_live_reservations_of_other_workers_only():
    import time

    from workbench.tuning.mirror import ASKED, SearchMirror

    _study, _exp, space, _cost, _ = _setup()
    ostudy = optuna.create_study()
    dists = space.distributions()
    ostudy.add_trial(optuna.trial.create_trial(params={k: d.low for k, d in dists.items()}, distributions=dists, value=1.0))
    storage, sid = ostudy._storage, ostudy._study_id
    storage.set_study_system_attr(sid, ASKED + "live", [5, time.time()])
    storage.set_study_system_attr(sid, ASKED + "dead", [7, time.time() - 10_000])  # past any grace period
    mirror = SearchMirror(ostudy, shared=True)
    assert mirror.left(20) == 20 - 1 - 5
    assert mirror.claim(20, 4) == 4 and mirror.outstanding == 4 and mirror.left(20) == 20 - 1 - 5 - 4
    published = storage.get_study_system_attrs(sid)[ASKED + mirror.token]
    assert published[0] == 4
    assert SearchMirror(ostudy, shared=True).left(20) == 20 - 1 - 5 - 4  # another worker sees this one's reservation


def test_the_refinement_reports_progress_for_every_recorded_evaluation():
    from workbench.tuning.refine import MAXFUN_PER_ITERATION, refine_study

    study, _exp, space, cost, ostudy = _setup(STUDY.replace("trials = 8", "trials = 4"))
    spec = dataclasses.replace(study.tuning, refine_starts=2)
    tune(ostudy, cost, space, dataclasses.replace(spec, refine=False), workers=2)  # a search to refine from
    calls = []
    before = len(ostudy.get_trials())
    result = refine_study(ostudy, cost, space, spec, progress=lambda done, total, note: calls.append((done, total, note)))
    recorded = len(ostudy.get_trials()) - before  # the refine trials, counted in the storage
    budget = 2 * MAXFUN_PER_ITERATION * spec.refine_iterations * 2  # starts x maxfun x widths
    assert result is not None and recorded == result["evaluations"] == len(calls) - 1
    assert all(total == budget for _, total, _ in calls) and calls[-1][:2] == (budget, budget)
    assert [d for d, _, _ in calls] == sorted(d for d, _, _ in calls)
    assert "start 1/2" in calls[0][2] and "start 2/2" in calls[-2][2] and "iteration" in calls[0][2]


def test_an_unchanged_refinement_names_why_in_one_clause():
    from workbench.tuning.refine import unchanged_reason

    assert "fell from 2 to 1.5" in unchanged_reason(2.0, 1.5, 3, False)
    assert "stationary point" in unchanged_reason(2.0, 2.0, 0, True)
    assert "line search failed" in unchanged_reason(2.0, 2.0, 4, False)
    assert "not finite" in unchanged_reason(None, float("inf"), 0, False)
