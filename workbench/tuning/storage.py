"""Optuna storage: an embedded SQLite file for one process, a database server for many.

SQLite is for one worker process: a lock file next to the database makes a
second process refuse with a message that points to PostgreSQL, instead of
"database is locked" tracebacks.  On a server URL, workers record heartbeats,
and trials of a worker that died are failed (their reason recorded) when a
worker starts, so none is lost or left RUNNING.
"""

from __future__ import annotations

import fcntl
import os
import sqlite3
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import optuna
from optuna.trial import TrialState

from workbench.errors import InputError

HEARTBEAT_S = 10  # a RUNNING trial without a heartbeat for GRACE_S belongs to a dead worker
GRACE_S = 60
STALE_REASON = "stale: its worker died before telling a result"


@dataclass
class StorageHandle:
    storage: optuna.storages.BaseStorage | str
    url: str
    lock: IO[str] | None = None

    @property
    def heartbeat(self) -> bool:
        return (isinstance(self.storage, optuna.storages.RDBStorage)
                and self.storage.get_heartbeat_interval() is not None)

    def close(self) -> None:
        if self.lock is not None:
            self.lock.close()
            self.lock = None


def sqlite_path(url: str) -> Path | None:
    return Path(url.removeprefix("sqlite:///")) if url.startswith("sqlite:///") else None


# SQLite in write-ahead-log mode with synchronous=NORMAL: a commit is an append, not three fsyncs
# (measured: optuna's per-parameter commits took ~5 ms each, half the time of a trial).  A
# committed trial survives the process being killed (the OS holds the log); after a power
# loss the database is consistent but may lack the last trials.
SQLITE_PRAGMAS = ("PRAGMA journal_mode=WAL", "PRAGMA synchronous=NORMAL")


def _sqlite_connection(path: Path):
    def connect() -> sqlite3.Connection:
        con = sqlite3.connect(str(path), check_same_thread=False)
        for pragma in SQLITE_PRAGMAS:
            con.execute(pragma)
        return con
    return connect


def open_storage(url: str) -> StorageHandle:
    path = sqlite_path(url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = open(f"{path}.lock", "w")  # noqa: SIM115 -- held open for the process lifetime
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            raise InputError(f"--storage {url}: another worker process is using this SQLite file; SQLite serves one "
                             "process here - run several workers on PostgreSQL (--storage postgresql://…, see README) "
                             "or use --workers K in one process") from None
        lock.write(str(os.getpid()))
        lock.flush()
        try:
            storage = optuna.storages.RDBStorage(url, engine_kwargs={"creator": _sqlite_connection(path)})
        except Exception as exc:  # noqa: BLE001 -- not a database, unreadable, a newer schema
            lock.close()
            raise InputError(f"--storage {url}: cannot open ({type(exc).__name__}: {exc})".split("\n")[0]) from None
        return StorageHandle(storage=storage, url=url, lock=lock)
    if url.startswith(("sqlite", "mysql", "postgresql")):
        with warnings.catch_warnings():  # heartbeats are marked experimental in optuna
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            try:
                storage = optuna.storages.RDBStorage(url, heartbeat_interval=HEARTBEAT_S, grace_period=GRACE_S)
            except ImportError as exc:
                raise InputError(f"--storage {url}: no database driver ({exc}); pip install 'psycopg[binary]'") from None
            except Exception as exc:  # noqa: BLE001 -- connection refused, bad credentials, unknown database
                raise InputError(f"--storage {url}: cannot connect ({type(exc).__name__}: {exc})".split("\n")[0]) from None
        return StorageHandle(storage=storage, url=url)
    raise InputError(f"--storage {url}: expected sqlite:///FILE or postgresql://… (or mysql://…)")


def fail_stale(study: optuna.Study, handle: StorageHandle) -> int:
    """Fail the RUNNING trials no live worker owns; returns how many."""
    if handle.heartbeat:
        before = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        optuna.storages.fail_stale_trials(study)
        after = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        stale = before - after
    else:  # SQLite under our lock: this process is the only worker, every RUNNING trial is stale
        stale = set()
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            study._storage.set_trial_user_attr(t._trial_id, "fail_reason", STALE_REASON)
            study._storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
            stale.add(t.number)
    return len(stale)
