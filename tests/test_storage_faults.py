"""The optuna storage under faults: a full disk or an I/O error mid-tune, ``tune --fresh``."""

from __future__ import annotations

import errno
import os
import shutil
import sqlite3
import subprocess
import sys
from contextlib import closing
from pathlib import Path

import pytest
from conftest import ROOT

from studies import TINY_TUNE
from workbench.cli.main import main
from workbench.errors import InputError
from workbench.tuning import storage
from workbench.tuning.storage import open_storage, os_fault, set_aside

STUDY = TINY_TUNE.format(name="faults")
# optuna's empty schema takes 28 pages of 4 KiB; a few more hold some dozens of trials, then SQLite is full
FULL_AT_PAGES = 32


def _trials(db: Path) -> list[tuple]:
    """(number, state, parameter value) of every trial, read with sqlite3 alone."""
    with closing(sqlite3.connect(db)) as con:
        assert con.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        return con.execute(
            "SELECT t.number, t.state, p.param_value FROM trials t JOIN trial_params p USING (trial_id) ORDER BY t.number"
        ).fetchall()


def _tune(tmp_path: Path, *flags: str, study: str = STUDY) -> int:
    path = tmp_path / "s.toml"
    path.write_text(study)
    return main(["tune", str(path), "--certify-draws", "0", "--out", str(tmp_path / "out"), *flags])


def _last_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    return err.replace("\r", "\n").strip().splitlines()[-1]


def test_a_full_database_mid_tune_exits_2_naming_it_and_keeps_the_committed_trials(tmp_path, monkeypatch, capsys):
    db = tmp_path / "out" / "optuna.db"
    with monkeypatch.context() as m:  # SQLite's own limit gives the error a full disk gives (SQLITE_FULL)
        m.setattr(storage, "SQLITE_PRAGMAS", (*storage.SQLITE_PRAGMAS, f"PRAGMA max_page_count = {FULL_AT_PAGES}"))
        assert _tune(tmp_path, "--trials", "1000") == 2
    line = _last_line(capsys)
    assert line == f"workbench: error: {db}: No space left on device (SQLite: database or disk is full); {storage.KEPT}"
    kept = _trials(db)
    assert 0 < len(kept) < 1000 and {state for _, state, _ in kept} == {"COMPLETE"}
    assert [n for n, _, _ in kept] == list(range(len(kept)))  # no gap: every trial told before the fault is there
    assert _tune(tmp_path, "--trials", str(len(kept) + 2)) == 0, capsys.readouterr().err  # space again: it continues
    after = _trials(db)
    assert after[: len(kept)] == kept and len(after) == len(kept) + 2


@pytest.mark.parametrize(
    ("code", "number"),
    [
        (sqlite3.SQLITE_FULL, errno.ENOSPC),
        (sqlite3.SQLITE_IOERR_WRITE, errno.EIO),
        (sqlite3.SQLITE_IOERR_FSYNC, errno.EIO),
        (sqlite3.SQLITE_READONLY, errno.EROFS),
        (sqlite3.SQLITE_CANTOPEN, errno.EACCES),
        (sqlite3.SQLITE_CONSTRAINT_UNIQUE, None),
        (sqlite3.SQLITE_BUSY, None),
    ],
)
def test_the_machines_sqlite_faults_become_os_errors_naming_the_database(code, number):
    exc = sqlite3.OperationalError("some message")
    exc.sqlite_errorcode = code
    fault = os_fault(exc, Path("d/optuna.db"))
    if number is None:
        assert fault is None
    else:
        assert fault is not None and (fault.errno, fault.filename) == (number, "d/optuna.db")
        assert fault.strerror.startswith(os.strerror(number)) and "some message" in fault.strerror
    assert os_fault(OSError(code, "not SQLite's"), Path("x")) is None


def test_an_io_error_of_the_storage_exits_2_in_one_line(tmp_path, monkeypatch, capsys):
    def broken(*args, **kwargs):
        raise OSError(errno.EIO, "Input/output error (SQLite: disk I/O error)", "out/optuna.db")

    monkeypatch.setattr("workbench.cli.tune.tune", broken)
    assert _tune(tmp_path) == 2
    assert _last_line(capsys) == "workbench: error: out/optuna.db: Input/output error (SQLite: disk I/O error)"


def _mounted_tmpfs(folder: Path, size: str) -> bool:
    folder.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(folder)], capture_output=True, check=False)
    return res.returncode == 0


@pytest.mark.slow
@pytest.mark.skipif(sys.platform != "linux" or shutil.which("mount") is None, reason="needs Linux mount")
def test_a_real_full_disk_mid_tune_exits_2_and_the_same_command_continues_after(tmp_path):
    disk = tmp_path / "disk"
    if not _mounted_tmpfs(disk, "600k"):
        pytest.skip("cannot mount a tmpfs here (not root)")
    try:
        (tmp_path / "s.toml").write_text(STUDY)
        db = disk / "optuna.db"
        command = [sys.executable, "-m", "workbench", "tune", "s.toml", "--storage", f"sqlite:///{db}", "--certify-draws", "0"]
        run = [*command, "--out", "out", "--trials", "2000"]
        env = {**os.environ, "PYTHONPATH": str(ROOT)}
        first = subprocess.run(run, capture_output=True, text=True, cwd=tmp_path, env=env, check=False)
        assert first.returncode == 2, first.stderr
        full = f"error: {db}: No space left on device (SQLite: database or disk is full); {storage.KEPT}"
        assert first.stderr.strip().splitlines()[-1].endswith(full)
        subprocess.run(["mount", "-o", "remount,size=16m", str(disk)], check=True)
        kept = _trials(db)
        assert kept and {state for _, state, _ in kept} == {"COMPLETE"}
        more = [*command, "--out", "out", "--trials", str(len(kept) + 3)]
        again = subprocess.run(more, capture_output=True, text=True, cwd=tmp_path, env=env, check=False)
        assert again.returncode == 0, again.stderr
        after = _trials(db)
        assert after[: len(kept)] == kept and len(after) == len(kept) + 3
    finally:
        subprocess.run(["umount", str(disk)], check=True)


def test_fresh_moves_the_database_aside_and_starts_a_new_study(tmp_path, capsys):
    db = tmp_path / "out" / "optuna.db"
    assert _tune(tmp_path, "--trials", "2") == 0
    old = _trials(db)
    capsys.readouterr()
    assert _tune(tmp_path, "--trials", "1", "--fresh") == 0
    out = capsys.readouterr().out.splitlines()
    (aside,) = (tmp_path / "out").glob("optuna.db.*.bak")
    assert out[0] == f"--fresh: moved {db} aside to {aside}; a new optuna study starts"
    assert _trials(aside) == old and len(_trials(db)) == 1  # the old study whole; a new one of 1 trial


def test_fresh_with_a_study_that_fails_its_checks_leaves_the_database_in_place(tmp_path, capsys, monkeypatch):
    db = tmp_path / "out" / "optuna.db"
    assert _tune(tmp_path, "--trials", "2") == 0
    old = _trials(db)
    capsys.readouterr()
    monkeypatch.setenv("WORKBENCH_MEMORY_MB", "1")  # the memory check refuses the run before any work
    assert _tune(tmp_path, "--trials", "1", "--fresh") == 2
    assert "MiB available" in _last_line(capsys)
    assert not list((tmp_path / "out").glob("optuna.db.*.bak")) and _trials(db) == old


def test_fresh_on_a_database_server_is_refused_before_any_work(tmp_path, capsys):
    assert _tune(tmp_path, "--fresh", "--storage", "postgresql://nobody@127.0.0.1:1/none") == 2
    line = _last_line(capsys)
    assert line.startswith("workbench: error: --fresh: --storage postgresql://") and "--study-name" in line
    assert not (tmp_path / "out").exists()


def test_fresh_is_refused_while_another_process_holds_the_database(tmp_path):
    db = tmp_path / "optuna.db"
    handle = open_storage(f"sqlite:///{db}")  # holds the lock file as a running tune does
    try:
        with pytest.raises(InputError, match="another worker process is using"):
            set_aside(f"sqlite:///{db}")
    finally:
        handle.close()
    assert db.exists()


def test_set_aside_keeps_a_killed_writers_log_in_one_file_and_never_overwrites(tmp_path):
    db = tmp_path / "optuna.db"
    killed = (
        f"import os, sqlite3; c = sqlite3.connect({str(db)!r}); c.execute('PRAGMA journal_mode=WAL'); "
        "c.execute('CREATE TABLE t (v)'); c.execute('INSERT INTO t VALUES (1.5)'); c.commit(); os._exit(0)"
    )
    subprocess.run([sys.executable, "-c", killed], check=True)
    assert Path(f"{db}-wal").stat().st_size > 0  # the committed row is in the log only
    aside = set_aside(f"sqlite:///{db}", now=0.0)
    assert aside == tmp_path / "optuna.db.19700101T000000Z.bak"
    assert sorted(p.name for p in tmp_path.iterdir()) == [aside.name, "optuna.db.lock"]  # one file, the log in it
    with closing(sqlite3.connect(aside)) as con:
        assert con.execute("SELECT v FROM t").fetchall() == [(1.5,)]
    assert set_aside(f"sqlite:///{db}") is None  # nothing left to move
    db.write_bytes(b"not a database")
    assert set_aside(f"sqlite:///{db}", now=0.0) == tmp_path / "optuna.db.19700101T000000Z-1.bak"
    assert aside.exists()


def test_changed_constraints_point_to_fresh_which_then_works(tmp_path, capsys):
    assert _tune(tmp_path, study=STUDY + '[tuning.constraints]\n"peak.uF" = { max = 1000.0 }\n') == 0
    capsys.readouterr()
    changed = STUDY + '[tuning.constraints]\n"peak.uF" = { max = 500.0 }\n'
    assert _tune(tmp_path, study=changed) == 2
    line = _last_line(capsys)
    assert "other [tuning.constraints] (peak.uF" in line and "--fresh" in line
    assert _tune(tmp_path, "--fresh", study=changed) == 0, capsys.readouterr().err
