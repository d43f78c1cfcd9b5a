"""Finished trials written to an SQLite study a batch at a time, in one transaction.

``Study.add_trial`` writes a trial row by row (for every parameter, value and attribute a query of the
trial and a compiled upsert): most of the search loop's own time (docs/performance.md, "The search's
writes").  Here a batch of finished trials is added as optuna's own ORM rows in one session.

The ORM models (``optuna.storages._rdb.models``) are not optuna's public API, so they are used only
on the schema version this was verified against (:data:`SCHEMA`; tests/test_journal.py reads every
trial back through the public API and compares it with ``add_trial``'s), when every model it needs is
there, and on an SQLite file this process alone writes (the trial numbers are then the study's count).
Anywhere else :func:`writer` returns optuna's ``Study.add_trials``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence

import optuna
from optuna.distributions import distribution_to_json
from optuna.trial import FrozenTrial

SCHEMA = "v3.2.0.a"  # optuna's RDB schema version (optuna 4.x-5.x) the bulk write is verified against
MODELS = (
    "TrialModel",
    "TrialValueModel",
    "TrialParamModel",
    "TrialUserAttributeModel",
    "TrialSystemAttributeModel",
    "TrialIntermediateValueModel",
)

Write = Callable[[Sequence[FrozenTrial]], None]


def writer(study: optuna.Study, alone: bool) -> Write:
    """How the search writes a batch of finished trials to ``study``: in one transaction on an SQLite
    file of schema :data:`SCHEMA` that this process ``alone`` writes, else ``add_trial`` for each.

    >>> study = optuna.create_study()
    >>> writer(study, alone=True) == study.add_trials  # in memory: optuna's own
    True
    """
    backend = _sqlite_backend(study) if alone else None
    if backend is None:
        return study.add_trials
    study_id = study._study_id  # optuna has no public accessor; the id is the storage's

    def write(trials: Sequence[FrozenTrial]) -> None:
        _bulk_add(backend, study_id, trials)

    return write


def _sqlite_backend(study: optuna.Study) -> optuna.storages.RDBStorage | None:
    storage = study._storage
    backend = getattr(storage, "_backend", storage)  # optuna wraps an RDBStorage in a cache
    if not isinstance(backend, optuna.storages.RDBStorage) or backend.engine.name != "sqlite":
        return None
    try:
        from optuna.storages._rdb import models
    except ImportError:
        return None
    known = all(hasattr(models, name) for name in MODELS)
    return backend if known and backend.get_current_version() == SCHEMA else None


def _bulk_add(backend: optuna.storages.RDBStorage, study_id: int, trials: Sequence[FrozenTrial]) -> None:
    from optuna.storages._rdb import models

    if not trials:
        return
    session = backend.scoped_session()
    try:
        count = session.query(models.TrialModel).filter(models.TrialModel.study_id == study_id).count()
        for i, t in enumerate(trials):
            if not t.state.is_finished():
                raise ValueError(f"trial {t.number} is {t.state.name}: only finished trials are journaled")
            row = models.TrialModel(study_id=study_id, number=count + i, state=t.state)
            row.datetime_start, row.datetime_complete = t.datetime_start, t.datetime_complete
            values = t.values or []
            row.values = [
                models.TrialValueModel(objective=k, value=stored, value_type=kind)
                for k, v in enumerate(values)
                for stored, kind in (models.TrialValueModel.value_to_stored_repr(v),)
            ]
            row.params = [
                models.TrialParamModel(
                    param_name=name,
                    param_value=t.distributions[name].to_internal_repr(value),
                    distribution_json=distribution_to_json(t.distributions[name]),
                )
                for name, value in t.params.items()
            ]
            row.user_attributes = [models.TrialUserAttributeModel(key=k, value_json=json.dumps(v)) for k, v in t.user_attrs.items()]
            row.system_attributes = [models.TrialSystemAttributeModel(key=k, value_json=json.dumps(v)) for k, v in t.system_attrs.items()]
            row.intermediate_values = [
                models.TrialIntermediateValueModel(step=step, intermediate_value=stored, intermediate_value_type=kind)
                for step, v in t.intermediate_values.items()
                for stored, kind in (models.TrialIntermediateValueModel.intermediate_value_to_stored_repr(v),)
            ]
            session.add(row)
        session.commit()
    except BaseException:
        session.rollback()
        raise
    finally:
        session.close()
