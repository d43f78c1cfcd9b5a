"""Report sets are whole or absent: a killed ``reproduce`` leaves the old set or the new one, never a mix;
a second process on the same ``--out`` is refused; nothing temporary survives the next run."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from workbench.errors import InputError
from workbench.io import folder_lock, recover_folder, staged_files, staged_folder

QUICK = ["--duration", "0.5", "--runs", "2", "--no-checks", "--tuned", "none"]
HIDDEN = (".new", ".old", ".del", ".lock", ".ready")


def _reproduce(out: Path, seed: int) -> list[str]:
    return [sys.executable, "-m", "workbench", "reproduce", "--out", str(out), "--seed", str(seed), *QUICK]


def _seeds(out: Path) -> tuple[int, int]:
    """The seed results.json names and the one index.md names: equal in a whole set."""
    record = json.loads((out / "results.json").read_text())
    page = re.search(r"Monte Carlo seed (\d+)", (out / "index.md").read_text())
    assert page is not None
    return record["provenance"]["seed"], int(page.group(1))


def _files(folder: Path) -> int:
    return sum(1 for p in folder.rglob("*") if p.is_file()) if folder.is_dir() else 0


def _leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.rglob("*") if p.name.endswith(".tmp") or p.name.endswith(HIDDEN))


@pytest.mark.slow
def test_a_killed_reproduce_leaves_the_old_set_whole_and_a_second_process_is_refused(tmp_path):
    out = tmp_path / "paper"
    first = subprocess.run(_reproduce(out, 0), check=False, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    assert _seeds(out) == (0, 0)
    (out / "notes.txt").write_text("mine")  # not part of the set: kept
    old_files = _files(out)
    staged = tmp_path / ".paper.new"
    for k in (1, 6, 14):  # killed after the staging folder holds k files
        proc = subprocess.Popen(_reproduce(out, 5), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            if k == 1:  # while it runs, a second process on the same --out is refused at once
                while not (tmp_path / ".paper.lock").exists():
                    time.sleep(0.05)
                second = subprocess.run(_reproduce(out, 7), check=False, capture_output=True, text=True, timeout=600)
                assert second.returncode == 2, second.stderr
                line = second.stderr.strip()
                assert "\n" not in line and str(out) in line and f"pid {proc.pid}" in line, line
            while _files(staged) < k and proc.poll() is None:
                time.sleep(0.02)
            assert proc.poll() is None, f"finished before {k} files were staged"
        finally:
            proc.kill()
            proc.wait()
        assert _seeds(out) == (0, 0)
        assert _files(out) == old_files and (out / "notes.txt").read_text() == "mine"
    done = subprocess.run(_reproduce(out, 5), check=False, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert _seeds(out) == (5, 5)
    assert (out / "timings.json").is_file() and (out / "notes.txt").read_text() == "mine"
    assert _leftovers(tmp_path) == []


def test_recovery_after_a_kill_during_the_swap(tmp_path):
    """A kill between renaming the old set aside and the new one in: the next run puts the old one back;
    a kill after the new one is in: the next run deletes the old one."""
    out = tmp_path / "r"
    aside, staged = tmp_path / ".r.old", tmp_path / ".r.new"
    aside.mkdir()
    (aside / "index.md").write_text("old")
    staged.mkdir()
    (staged / "index.md").write_text("new, complete")
    recover_folder(out)
    assert (out / "index.md").read_text() == "old" and not aside.exists() and not staged.exists()
    aside.mkdir()  # killed after the new set is in, before the old one's other files were moved over
    (aside / "index.md").write_text("older")
    (aside / "notes.txt").write_text("mine")
    recover_folder(out, made=lambda old: {"index.md"})
    assert not aside.exists() and (out / "index.md").read_text() == "old" and (out / "notes.txt").read_text() == "mine"


def test_staged_folder_swaps_whole_and_keeps_what_is_not_the_sets(tmp_path):
    out = tmp_path / "r"
    out.mkdir()
    for name in ("index.md", "stale.png", "notes.txt"):
        (out / name).write_text("old")
    with staged_folder(out, made=lambda old: {"index.md", "stale.png"}) as stage:
        assert stage.parent == out.parent and (out / "index.md").read_text() == "old"
        (stage / "index.md").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["index.md", "notes.txt"]
    assert (out / "index.md").read_text() == "new" and (out / "notes.txt").read_text() == "old"
    with pytest.raises(RuntimeError), staged_folder(out) as stage:
        (stage / "index.md").write_text("half")
        raise RuntimeError
    assert (out / "index.md").read_text() == "new" and _leftovers(tmp_path) == []


def test_a_second_process_on_a_locked_folder_is_refused_with_its_pid(tmp_path):
    out = tmp_path / "r"
    lock = tmp_path / ".r.lock"
    script = f"from pathlib import Path\nfrom workbench.io import folder_lock\nwith folder_lock(Path({str(lock)!r}), 'x'):\n    input()"
    holder = subprocess.Popen([sys.executable, "-c", script], stdin=subprocess.PIPE)
    try:
        while not (tmp_path / ".r.lock").exists() or not (tmp_path / ".r.lock").read_text():
            time.sleep(0.02)
        refused = rf"--out {re.escape(str(out))}: another process \(pid {holder.pid}\)"
        with pytest.raises(InputError, match=refused), folder_lock(tmp_path / ".r.lock", f"--out {out}"):
            pass
    finally:
        holder.communicate(b"\n", timeout=60)
    with folder_lock(tmp_path / ".r.lock", f"--out {out}"):  # released on exit
        assert (tmp_path / ".r.lock").read_text() == str(os.getpid())
    assert not (tmp_path / ".r.lock").exists()


TUNE_SET = ("history.png", "pareto.png", "tuned-gains.toml", "index.md")
KILLER = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    import workbench.io as wio
    out, point = Path(sys.argv[1]), sys.argv[2]
    names = ("history.png", "pareto.png", "tuned-gains.toml", "index.md")
    if point == "moving":  # killed after the commit, with one file moved
        moved = []
        real = os.replace
        def replace(a, b):
            real(a, b)
            moved.append(b)
            if len(moved) == 1:
                os.kill(os.getpid(), signal.SIGKILL)
        wio.os.replace = replace
    with wio.staged_files(out, names) as stage:
        (stage / "history.png").write_text("new")
        if point == "writing":
            os.kill(os.getpid(), signal.SIGKILL)
        (stage / "tuned-gains.toml").write_text("new")
        (stage / "index.md").write_text("new")
    """
)


@pytest.mark.parametrize("point", ["writing", "moving"])
def test_a_tune_report_set_beside_its_database(tmp_path, point):
    """Killed while writing: the old set stays; killed while moving: the next write completes it first.
    The database is never touched; a file of the old set that the new one lacks (pareto.png) is removed."""
    out = tmp_path / "tune"
    out.mkdir()
    (out / "optuna.db").write_text("db")
    for name in TUNE_SET:
        (out / name).write_text("old")
    res = subprocess.run([sys.executable, "-c", KILLER, str(out), point], check=False, capture_output=True, timeout=120)
    assert res.returncode == -signal.SIGKILL
    state = {p.name: p.read_text() for p in out.iterdir() if p.is_file() and p.name != ".set.lock"}  # a stale lock: no holder
    if point == "writing":
        assert state == {"optuna.db": "db", **dict.fromkeys(TUNE_SET, "old")}
    else:
        assert state["optuna.db"] == "db" and (out / ".set.ready").is_dir()
    with staged_files(out, TUNE_SET) as stage:
        if point == "moving":  # the committed set was completed before this write began
            assert {p.name: p.read_text() for p in out.iterdir() if p.is_file() and p.name != ".set.lock"} == {
                "optuna.db": "db",
                "history.png": "new",
                "tuned-gains.toml": "new",
                "index.md": "new",
            }
        (stage / "index.md").write_text("newer")
    assert {p.name: p.read_text() for p in out.iterdir()} == {"optuna.db": "db", "index.md": "newer"}


def test_staged_folder_through_a_symbolic_link_swaps_the_folder_it_names(tmp_path):
    real, link = tmp_path / "real", tmp_path / "link"
    real.mkdir()
    (real / "index.md").write_text("old")
    link.symlink_to(real)
    with staged_folder(link) as stage:
        (stage / "index.md").write_text("new")
    assert link.is_symlink() and (real / "index.md").read_text() == "new" and _leftovers(tmp_path) == []
