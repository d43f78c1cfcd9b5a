"""The search's bulk write of finished trials (workbench.tuning.journal) against optuna's own
``add_trial``: the same trials read back through optuna's public API from two SQLite files."""

from __future__ import annotations

import datetime
import math

import optuna
import pytest
from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution
from optuna.trial import TrialState, create_trial

from workbench.tuning import journal
from workbench.tuning.storage import open_storage

DISTRIBUTIONS = {
    "eps": FloatDistribution(0.05, 10.0, log=True),
    "L2": FloatDistribution(0.0, 1.0),
    "n": IntDistribution(1, 9),
    "kind": CategoricalDistribution(["a", "b"]),
}
START = datetime.datetime(2026, 1, 2, 3, 4, 5, 678901)


def _trials(objectives: int) -> list[optuna.trial.FrozenTrial]:
    def values(v: float) -> list[float]:
        return [v] * objectives

    out = []
    for k, (state, value) in enumerate([(TrialState.COMPLETE, 1.25), (TrialState.COMPLETE, math.inf), (TrialState.FAIL, None)]):
        t = create_trial(
            state=state,
            values=None if value is None else values(value),
            params={"eps": 0.3 * (k + 1), "L2": 0.5, "n": k + 2, "kind": "ab"[k % 2]},
            distributions=DISTRIBUTIONS,
            user_attrs={"stage": "search", "requirements": {"peak.uF": 12.5, "tv.uF": None}, "feasible": k == 0},
            system_attrs={"constraints:peak.uF": -1.5 + k, "constraints:tv.uF": 0.0},
            intermediate_values={0: 3.0, 5: -math.inf} if k == 0 else {},
        )
        t.datetime_start = START + datetime.timedelta(seconds=k)
        t.datetime_complete = START + datetime.timedelta(seconds=k, milliseconds=250)
        out.append(t)
    return out


def _read(url: str) -> list[tuple]:
    study = optuna.load_study(study_name="s", storage=url)
    return [
        (
            t.number,
            t.state,
            t.values,
            t.params,
            t.distributions,
            t.user_attrs,
            t.system_attrs,
            t.intermediate_values,
            t.datetime_start,
            t.datetime_complete,
        )
        for t in study.get_trials()
    ]


@pytest.mark.parametrize("objectives", [1, 2])
def test_the_bulk_write_reads_back_as_optunas_add_trial(tmp_path, objectives):
    directions = ["minimize"] * objectives
    urls = {}
    for label in ("bulk", "optuna"):
        url = urls[label] = f"sqlite:///{tmp_path / label}.db"
        handle = open_storage(url)
        try:
            study = optuna.create_study(storage=handle.storage, study_name="s", directions=directions)
            write = journal.writer(study, alone=True) if label == "bulk" else study.add_trials
            assert (write == study.add_trials) == (label == "optuna")  # the bulk path is taken on SQLite
            write(_trials(objectives)[:2])
            study.add_trial(_trials(objectives)[2])  # optuna's own write after the bulk one: numbers go on
            write(_trials(objectives)[:1])
            assert len(study.get_trials()) == 4  # the study object sees what was written behind its cache
        finally:
            handle.close()
    bulk, own = _read(urls["bulk"]), _read(urls["optuna"])
    assert [t[0] for t in bulk] == [0, 1, 2, 3]
    assert bulk == own


def test_the_bulk_write_is_refused_on_another_schema_or_a_shared_storage(tmp_path, monkeypatch):
    handle = open_storage(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        study = optuna.create_study(storage=handle.storage, study_name="s")
        assert journal.writer(study, alone=False) == study.add_trials  # other processes may write: optuna's numbers
        assert journal.writer(study, alone=True) != study.add_trials
        with monkeypatch.context() as m:
            m.setattr(journal, "SCHEMA", "v0.0.0")  # a schema this code was not verified against
            assert journal.writer(study, alone=True) == study.add_trials
        monkeypatch.setattr(journal, "MODELS", (*journal.MODELS, "TrialModelOfAnotherOptuna"))  # a model gone
        assert journal.writer(study, alone=True) == study.add_trials
    finally:
        handle.close()


def test_a_running_trial_is_never_bulk_written_and_the_batch_is_rolled_back(tmp_path):
    handle = open_storage(f"sqlite:///{tmp_path / 'x.db'}")
    try:
        study = optuna.create_study(storage=handle.storage, study_name="s")
        running = create_trial(state=TrialState.COMPLETE, value=1.0, params={}, distributions={})
        running.state = TrialState.RUNNING
        with pytest.raises(ValueError, match="only finished trials"):
            journal.writer(study, alone=True)([_trials(1)[0], running])
        assert study.get_trials() == []  # nothing of the batch
    finally:
        handle.close()
