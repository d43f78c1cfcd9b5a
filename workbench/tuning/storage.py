"""Optuna storage: an embedded SQLite file for one process, a database server for many.

A second process on one SQLite file is refused with a message that points to PostgreSQL; on a server the
schema is created under an advisory lock, so workers may start at once.  A RUNNING trial left behind is
failed, with its reason, when a worker starts.  Only optuna's public API is used.
"""

from __future__ import annotations

import errno
import fcntl
import os
import sqlite3
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import closing, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import optuna
import sqlalchemy
from optuna.trial import TrialState
from sqlalchemy.pool import NullPool

from workbench.errors import InputError

HEARTBEAT_S = 10  # a RUNNING trial without a heartbeat for GRACE_S belongs to a dead worker
GRACE_S = 60
HEARTBEAT_ENV = "WORKBENCH_HEARTBEAT_S"  # overrides, whole seconds (tests use short ones)
GRACE_ENV = "WORKBENCH_GRACE_S"
STALE_REASON = "stale: its worker died before telling a result"
# pg_advisory_lock key held while optuna creates its tables: the bytes of "workbnch" as an int64
SCHEMA_LOCK_KEY = int.from_bytes(b"workbnch", "big") & (2**63 - 1)
WORKERS = "workers"  # study user attribute: one record per worker process that joined the study, by number
SCHEMA_ATTEMPTS = 5  # other servers: creating the schema is retried, with this many attempts
SCHEMA_RETRY_S = 0.5


def heartbeat_settings() -> tuple[int, int]:
    """(heartbeat interval, grace period) in whole seconds: the defaults or the environment's overrides.

    Example: with ``WORKBENCH_HEARTBEAT_S=1 WORKBENCH_GRACE_S=3``, ``heartbeat_settings() == (1, 3)``.
    """
    values = []
    for env, default in ((HEARTBEAT_ENV, HEARTBEAT_S), (GRACE_ENV, GRACE_S)):
        text = os.environ.get(env, str(default))
        if not text.isdigit() or int(text) < 1:
            raise InputError(f"environment {env}={text!r}: must be a whole number of seconds >= 1")
        values.append(int(text))
    if values[1] <= values[0]:
        raise InputError(f"environment {GRACE_ENV}={values[1]}: must exceed {HEARTBEAT_ENV}={values[0]}")
    return values[0], values[1]


@dataclass
class StorageHandle:
    storage: optuna.storages.BaseStorage | str
    url: str
    lock: IO[str] | None = None

    @property
    def heartbeat(self) -> bool:
        return isinstance(self.storage, optuna.storages.RDBStorage) and self.storage.get_heartbeat_interval() is not None

    @property
    def shared(self) -> bool:
        """Other processes may write to this storage: a database server, not SQLite under its lock file."""
        return self.lock is None and isinstance(self.storage, optuna.storages.RDBStorage)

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


def _sqlite_connection(path: Path) -> Callable[[], sqlite3.Connection]:
    def connect() -> sqlite3.Connection:
        con = sqlite3.connect(str(path), check_same_thread=False)
        for pragma in SQLITE_PRAGMAS:
            con.execute(pragma)
        return con

    return connect


SIDECARS = ("-wal", "-shm")  # SQLite's files beside a database in WAL mode, named after it
ASIDE_STAMP = "%Y%m%dT%H%M%SZ"  # UTC, in the name of a database set aside


def set_aside(url: str, now: float | None = None) -> Path | None:
    """Move the SQLite database of ``url`` aside, to ``<db>.<UTC time>.bak``, so that the next
    :func:`open_storage` starts an empty one; None when there is no database.  The log is first written
    into the database (one file to keep); a database another process holds is an InputError.

    Example: ``set_aside("sqlite:///reports/tune/x/optuna.db")`` may return
    ``Path("reports/tune/x/optuna.db.20250102T030405Z.bak")``.
    """
    path = sqlite_path(url)
    if path is None:
        raise InputError(f"--fresh: --storage {url} is not an SQLite file; use another --study-name for a new study there")
    if not path.exists():
        return None
    with open(f"{path}.lock", "a") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released when the file closes
        except BlockingIOError:
            raise InputError(f"--fresh: another worker process is using {path}; wait for it to end") from None
        try:
            with closing(sqlite3.connect(str(path))) as con:
                con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                con.execute("PRAGMA journal_mode=DELETE")  # removes the -wal and -shm files
        except sqlite3.Error:  # not a database: moved as it is, with its log if any
            pass
        stamp = time.strftime(ASIDE_STAMP, time.gmtime(time.time() if now is None else now))
        aside, n = path.with_name(f"{path.name}.{stamp}.bak"), 1
        while any(os.path.lexists(f"{aside}{s}") for s in ("", *SIDECARS)):
            aside, n = path.with_name(f"{path.name}.{stamp}-{n}.bak"), n + 1
        for sidecar in SIDECARS:
            if os.path.lexists(f"{path}{sidecar}"):
                os.rename(f"{path}{sidecar}", f"{aside}{sidecar}")
        os.rename(path, aside)
    return aside


# SQLite's result codes for the machine's faults (the low byte of an extended code) and the errno they mean:
# SQLite reports ENOSPC as SQLITE_FULL, other failed reads and writes as SQLITE_IOERR_*.
SQLITE_OS_FAULTS = {
    sqlite3.SQLITE_FULL: errno.ENOSPC,
    sqlite3.SQLITE_IOERR: errno.EIO,
    sqlite3.SQLITE_READONLY: errno.EROFS,
    sqlite3.SQLITE_CANTOPEN: errno.EACCES,
}
KEPT = "the trials committed before it are kept"


# A database server's SQLSTATE codes for the machine's faults (PostgreSQL's class 53 and 58) and the errno they mean.
SERVER_OS_FAULTS = {"53100": errno.ENOSPC, "53200": errno.ENOMEM, "58030": errno.EIO}


def os_fault(exc: BaseException, where: Path | str) -> OSError | None:
    """The OSError naming ``where`` (the SQLite file, or the server's URL) that a database error of the
    machine (a full disk, an I/O error) stands for; None for any other error.

    >>> full = sqlite3.OperationalError("database or disk is full")
    >>> full.sqlite_errorcode = sqlite3.SQLITE_FULL
    >>> os_fault(full, Path("optuna.db"))
    OSError(28, 'No space left on device (SQLite: database or disk is full); the trials committed before it are kept')
    """
    code = getattr(exc, "sqlite_errorcode", None)
    if isinstance(exc, sqlite3.Error) and isinstance(code, int):
        number, source = SQLITE_OS_FAULTS.get(code & 0xFF), "SQLite"
    else:  # psycopg's errors carry the server's SQLSTATE
        number, source = SERVER_OS_FAULTS.get(str(getattr(exc, "sqlstate", None))), "database server"
    if number is None:
        return None
    message = str(exc).strip().split("\n")[0]
    return OSError(number, f"{os.strerror(number)} ({source}: {message}); {KEPT}", str(where))


def _name_os_faults(engine: sqlalchemy.engine.Engine, where: Path | str) -> None:
    """Raise :func:`os_fault` instead of optuna's StorageInternalError ("… e.g. exceeding max length")."""

    def handle(context: sqlalchemy.engine.ExceptionContext) -> BaseException | None:
        return os_fault(context.original_exception, where)

    sqlalchemy.event.listen(engine, "handle_error", handle)


def shown_url(url: str) -> str:
    """``url`` with its password hidden, as messages name a database server.

    >>> shown_url("postgresql://me:secret@db:5432/tune")
    'postgresql://me:***@db:5432/tune'
    """
    try:
        return sqlalchemy.engine.make_url(url).render_as_string(hide_password=True)
    except sqlalchemy.exc.ArgumentError:
        return url


def open_storage(url: str) -> StorageHandle:
    path = sqlite_path(url)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = open(f"{path}.lock", "w")  # noqa: SIM115 -- held open for the process lifetime
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            raise InputError(
                f"--storage {url}: another worker process is using this SQLite file; SQLite serves one "
                "process here - run several workers on PostgreSQL (--storage postgresql://…, see docs/tuning.md) "
                "or use --workers K in one process"
            ) from None
        try:
            lock.write(str(os.getpid()))
            lock.flush()
        except OSError as exc:  # a full disk: the write names no file
            lock.close()
            raise OSError(exc.errno, exc.strerror, lock.name) from None
        try:
            storage = optuna.storages.RDBStorage(url, engine_kwargs={"creator": _sqlite_connection(path)})
        except Exception as exc:  # noqa: BLE001 -- not a database, unreadable, a newer schema
            lock.close()
            fault = next((f for e in _causes(exc) if (f := os_fault(e, path)) is not None), None)
            if fault is not None:
                raise fault from None
            raise InputError(f"--storage {url}: cannot open ({type(exc).__name__}: {exc})".split("\n")[0]) from None
        _name_os_faults(storage.engine, path)
        return StorageHandle(storage=storage, url=url, lock=lock)
    if url.startswith(("sqlite", "mysql", "postgresql")):
        interval, grace = heartbeat_settings()
        with warnings.catch_warnings():  # heartbeats are marked experimental in optuna
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            try:
                storage = _server_storage(url, interval, grace)
            except ImportError as exc:
                raise InputError(f"--storage {shown_url(url)}: no database driver ({exc}); pip install 'psycopg[binary]'") from None
            except Exception as exc:  # noqa: BLE001 -- connection refused, bad credentials, unknown database
                raise InputError(f"--storage {shown_url(url)}: cannot connect ({type(exc).__name__}: {exc})".split("\n")[0]) from None
        _name_os_faults(storage.engine, shown_url(url))
        return StorageHandle(storage=storage, url=url)
    raise InputError(f"--storage {url}: expected sqlite:///FILE or postgresql://… (or mysql://…)")


def _causes(exc: BaseException | None) -> Iterator[BaseException]:
    while exc is not None:
        yield exc
        exc = exc.__cause__ or exc.__context__


def _server_storage(url: str, interval: int, grace: int) -> optuna.storages.RDBStorage:
    """``RDBStorage(url)``, its schema created by one worker at a time.

    Several workers on an empty database would each create optuna's tables; PostgreSQL then
    refuses all but one (``UniqueViolation`` on ``pg_type``).  There, the creation runs under a
    session advisory lock; on other servers it is retried.
    """

    def create() -> optuna.storages.RDBStorage:
        return optuna.storages.RDBStorage(url, heartbeat_interval=interval, grace_period=grace)

    if url.startswith("postgresql"):
        engine = sqlalchemy.create_engine(url, poolclass=NullPool)
        try:
            with engine.connect() as con:  # the lock is released when this connection closes
                con.execute(sqlalchemy.text("SELECT pg_advisory_lock(:key)"), {"key": SCHEMA_LOCK_KEY})
                return create()
        finally:
            engine.dispose()
    for attempt in range(1, SCHEMA_ATTEMPTS + 1):
        try:
            return create()
        except sqlalchemy.exc.DBAPIError:
            if attempt == SCHEMA_ATTEMPTS:
                raise
            time.sleep(SCHEMA_RETRY_S * attempt)
    raise AssertionError("unreachable")


def trial_id(storage: optuna.storages.BaseStorage, study: optuna.Study, number: int) -> int:
    """The storage's id of trial ``number`` of ``study`` (public storage API)."""
    return storage.get_trial_id_from_study_id_trial_number(storage.get_study_id_from_name(study.study_name), number)


def fail_stale(study: optuna.Study, handle: StorageHandle) -> int:
    """Fail the RUNNING trials no live worker owns; returns how many."""
    if handle.heartbeat:
        before = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)
        after = {t.number for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,))}
        stale = before - after
    else:  # SQLite under our lock: this process is the only worker, every RUNNING trial is stale
        stale = set()
        storage = handle.storage
        assert isinstance(storage, optuna.storages.BaseStorage)
        for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            tid = trial_id(storage, study, t.number)
            storage.set_trial_user_attr(tid, "fail_reason", STALE_REASON)
            storage.set_trial_state_values(tid, TrialState.FAIL)
            stale.add(t.number)
    return len(stale)


@contextmanager
def exclusive(handle: StorageHandle) -> Iterator[None]:
    """Hold the storage's worker lock (worker numbers, the reservation of a batch): a PostgreSQL advisory
    lock, or the lock file beside an SQLite database (already held by a process that opened it with
    :func:`open_storage`).  Other storages are not locked."""
    path = sqlite_path(handle.url)
    if path is not None and handle.lock is not None:  # this process holds the file's lock: no other worker
        yield
        return
    if path is not None:  # a handle shared without the lock (library workers): the same lock file, briefly
        with open(f"{path}.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            yield
        return
    if handle.url.startswith("postgresql"):
        engine = sqlalchemy.create_engine(handle.url, poolclass=NullPool)
        try:
            with engine.connect() as con:  # the lock is released when this connection closes
                con.execute(sqlalchemy.text("SELECT pg_advisory_lock(:key)"), {"key": SCHEMA_LOCK_KEY})
                yield
        finally:
            engine.dispose()
        return
    yield


def claim_worker(study: optuna.Study, handle: StorageHandle, record: Callable[[int], dict]) -> int:
    """The next worker number of ``study`` (0 for the first process that joins it), handed out under the
    storage's lock so that two processes never get the same one; ``record(number)`` is stored with it in the
    study's user attribute ``workers``.

    Example: on a fresh study ``claim_worker(study, handle, lambda k: {"seed": k})`` is 0, then 1, ...
    """
    with exclusive(handle):
        workers = list(study.user_attrs.get(WORKERS, []))
        number = len(workers)
        study.set_user_attr(WORKERS, [*workers, record(number)])
    return number
