"""The search's in-memory study: the sampler asks and is told here, each told batch is journaled to the
storage study, and on a shared storage the other workers' trials and reservations are read back
(:class:`SearchMirror`, used by :func:`workbench.tuning.optimize.global_search`)."""

from __future__ import annotations

import os
import secrets
import socket
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext, suppress
from typing import Any

import optuna
from optuna.trial import TrialState

from workbench.tuning.constraints import FEASIBLE, STAGE, trial_cost
from workbench.tuning.journal import writer
from workbench.tuning.storage import heartbeat_settings

Lock = Callable[[], AbstractContextManager[None]]  # the storage's worker lock (workbench.tuning.storage.exclusive)
FINISHED = (TrialState.COMPLETE, TrialState.FAIL, TrialState.PRUNED)
RESAMPLES = 10  # a sampler that proposes an existing trial's parameters is asked again this many times
ASKED = "workbench:asked:"  # study system attribute per worker: [trials asked and not yet stored, unix time]
TOKEN_BYTES = 4  # random part of a worker's token: unique even where host name and pid repeat (containers)
WORKER = "worker"  # user attribute on a shared storage: the search process that evaluated and wrote the trial


class SearchMirror:
    """The sampler's study in memory, every told batch journaled to the storage study in one transaction.

    Asked on a storage study, a trial costs ~56 writes and ~26 reads (one write per parameter,
    user attribute and constraint, and reads of the running trial by the sampler and by
    ``set_constraint``; ``workbench bench``, "tuning loop overhead").
    Here the sampler asks and is told on an in-memory copy of the study, and each told batch of
    finished trials (parameters, values, attributes, constraints, the sampler's system attributes)
    is written in one transaction (:mod:`workbench.tuning.journal`).  A batch is in the storage as
    soon as it is told, so a SIGKILL loses none that was told; a trial in flight is not in the
    storage at all (nothing is left RUNNING, no heartbeat is needed).
    On a storage other processes share (``shared``), the trials other workers write are read
    before every batch (:meth:`left`) and added to the copy, so the sampler of every worker sees
    every finished trial, and each worker publishes how many trials it has asked and not yet
    stored (a study system attribute, refreshed every heartbeat), so that ``trials`` is the total
    of all workers.  On a storage this process alone writes (SQLite under its lock file, in
    memory) there is nothing to read back or publish.  A proposal that repeats the parameters of
    a known trial is asked again (:data:`RESAMPLES` times, then skipped).

    Example::

        mirror = SearchMirror(study, shared=False)         # a copy of the study's finished trials
        mirror.reserve(1)
        trial = mirror.ask(space.distributions())
        mirror.memory.tell(trial, 1.5)
        mirror.journal(trial)                              # now in the storage, one transaction
        mirror.search_count, mirror.best                   # the counts the loop reads, no scan
    """

    def __init__(self, study: optuna.Study, shared: bool, lock: Lock | None = None) -> None:
        self.study, self.shared, self._lock = study, shared, lock
        self.memory = optuna.create_study(directions=study.directions, sampler=study.sampler)
        self.token = f"{socket.gethostname()}:{os.getpid()}:{secrets.token_hex(TOKEN_BYTES)}"
        self.search_count = 0
        self.outstanding = 0  # trials this worker asked (reserved) and has not stored yet
        self.others = 0  # trials the other live workers asked and had not stored, at the last :meth:`left`
        self.repeats = 0  # proposals that repeated a known trial's parameters (asked again)
        self.best: optuna.trial.FrozenTrial | None = None
        self.worst_feasible: float | None = None
        self.heartbeat_s, self._grace_s = heartbeat_settings() if shared else (0, 0)
        self._seen: set[int] = set()  # storage numbers of the finished trials already counted
        self._params: set[tuple] = set()  # the parameters of every known trial
        self._write = writer(study, alone=not shared)
        self._staged: list[optuna.trial.FrozenTrial] = []  # told, counted, not yet written (:meth:`flush`)
        self._read()

    def sync(self) -> None:
        """On a shared storage, add the finished trials other workers wrote since the last call
        (one incremental read of optuna's cached storage); nothing to do on an unshared one."""
        if self.shared:
            self._read()

    def _read(self) -> None:
        for t in self.study.get_trials(deepcopy=False, states=FINISHED):
            if t.number in self._seen:
                continue
            self._seen.add(t.number)
            if t.user_attrs.get(WORKER) != self.token:
                self.memory.add_trial(t)
                self._params.add(_params_key(t.params))
                self._count(t)

    def left(self, trials: int) -> int:
        """How many of ``trials`` search trials are still to ask: minus the stored ones, this worker's in
        flight and, on a shared storage, those the other live workers asked and have not stored yet."""
        self.others = self._others_outstanding()  # before the trials: a worker stores its trials, then lowers its count
        self.sync()
        return trials - self.search_count - self.outstanding - self.others

    def _others_outstanding(self) -> int:
        if not self.shared:
            return 0
        storage = self.study._storage  # optuna has no public accessor; the calls below are public storage API
        attrs = storage.get_study_system_attrs(storage.get_study_id_from_name(self.study.study_name))
        now, mine = time.time(), ASKED + self.token
        live = [v for k, v in attrs.items() if k.startswith(ASKED) and k != mine and now - float(v[1]) < self._grace_s]
        return sum(int(n) for n, _ in live)

    def claim(self, trials: int, batch: int) -> int:
        """Reserve the next batch: ``min(batch, left(trials))`` trials, counted and published under the storage's
        lock (when given, no two workers reserve the same remainder); returns how many."""
        with self._lock() if self._lock is not None else nullcontext():
            n = min(batch, self.left(trials))
            if n > 0:
                self.reserve(n)
        return n

    def reserve(self, n: int) -> None:
        """Count ``n`` trials about to be asked as this worker's, and publish the count (shared storage)."""
        self.outstanding += n
        self.publish()

    def publish(self) -> None:
        """Write this worker's count of asked, unstored trials with the time (a heartbeat), on a shared storage."""
        if self.shared:
            storage = self.study._storage
            study_id = storage.get_study_id_from_name(self.study.study_name)
            storage.set_study_system_attr(study_id, ASKED + self.token, [self.outstanding, time.time()])

    def release(self) -> None:
        """Withdraw this worker's reservation as it leaves on an error, so the other workers need not wait out
        the grace period; a storage that fails here too (a full disk) leaves the reservation to expire."""
        if self.shared and self.outstanding:
            self.outstanding = 0
            with suppress(Exception):  # the error that ended the search is the one to report
                self.publish()

    def ask(self, distributions: dict[str, optuna.distributions.BaseDistribution]) -> optuna.Trial | None:
        """A trial of the in-memory study, marked as a search trial (of this worker, on a shared storage),
        whose parameters no known trial has; ``None`` (and one reserved trial released) if the sampler
        proposed known ones :data:`RESAMPLES` + 1 times."""
        for _ in range(RESAMPLES + 1):
            trial = self.memory.ask(distributions)
            key = _params_key(trial.params)
            if key not in self._params:
                break
            self.repeats += 1
            self.memory.tell(trial, state=TrialState.FAIL)  # in memory only: never evaluated nor stored
        else:
            self.outstanding -= 1
            return None
        self._params.add(key)
        trial.set_user_attr(STAGE, "search")
        if self.shared:  # how :meth:`sync` tells its own trials from the other workers'
            trial.set_user_attr(WORKER, self.token)
        return trial

    def journal(self, *trials: optuna.Trial) -> None:
        """Write the told ``trials`` to the storage and count them: :meth:`stage` each, then :meth:`flush`."""
        for t in trials:
            self.stage(t)
        self.flush()

    def stage(self, trial: optuna.Trial) -> None:
        """Count the told ``trial`` (the best, the worst feasible cost) and queue it for :meth:`flush`."""
        frozen = next(t for t in reversed(self.memory.get_trials(deepcopy=False)) if t.number == trial.number)
        self._count(frozen)
        self._staged.append(frozen)

    def flush(self) -> None:
        """Write the staged trials to the storage: one transaction on an SQLite file this process alone
        writes (:mod:`workbench.tuning.journal`), ``add_trial`` each elsewhere."""
        staged, self._staged = self._staged, []
        self._write(staged)
        self.outstanding -= len(staged)

    def _count(self, t: optuna.trial.FrozenTrial) -> None:
        if t.user_attrs.get(STAGE) != "refine":
            self.search_count += 1
        if t.state != TrialState.COMPLETE or not t.values:
            return
        if t.user_attrs.get(FEASIBLE, True) and (self.best is None or trial_cost(t) < trial_cost(self.best)):
            self.best = t
        if t.user_attrs.get(FEASIBLE, False):
            cost = trial_cost(t)
            self.worst_feasible = cost if self.worst_feasible is None else max(cost, self.worst_feasible)


def _params_key(params: dict[str, Any]) -> tuple:
    return tuple(sorted(params.items()))
