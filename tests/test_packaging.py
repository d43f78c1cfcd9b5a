"""``pip install .`` (not editable) into a fresh venv, then the commands from an empty directory.

Slow (a wheel build): marked ``slow``; ``.ci/run`` runs the whole suite, this test included.
The fresh venv gets the package only; its dependencies are the test venv's (a ``.pth``
line), so nothing but the build backend is fetched, from the index CI installs from anyway.
"""

from __future__ import annotations

import json
import os
import subprocess
import sysconfig
import venv
from pathlib import Path

import pytest
from conftest import ROOT

pytestmark = pytest.mark.slow


def run(cmd: list[str | Path], cwd: Path) -> subprocess.CompletedProcess:
    """``cmd`` as a user outside the checkout runs it: no PYTHONPATH pointing into the source tree."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, check=False, env=env)
    assert out.returncode == 0, f"{' '.join(map(str, cmd))}:\n{out.stdout[-2000:]}\n{out.stderr[-4000:]}"
    return out


def test_installed_wheel_works_outside_a_checkout(tmp_path: Path) -> None:
    env_dir, empty = tmp_path / "venv", tmp_path / "empty"
    empty.mkdir()
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    site = run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], empty).stdout.strip()
    (Path(site) / "_test_venv_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    run([python, "-m", "pip", "install", "--quiet", "--no-deps", ROOT], empty)
    located = run(
        [python, "-c", "import workbench, workbench.resources as r; print(workbench.__file__); print(r.studies_dir())"], empty
    ).stdout.split()
    assert located[0].startswith(str(env_dir)) and (Path(located[1]) / "paper.toml").is_file()
    workbench = env_dir / "bin" / "workbench"
    assert run([workbench, "--version"], empty).stdout.startswith("workbench ")
    out = empty / "report"
    run([workbench, "reproduce", "--duration", "1", "--runs", "2", "--out", out], empty)
    assert (out / "index.html").is_file() and (out / "results.json").is_file()
    committed = [json.loads((out / name).read_text())["provenance"] for name in ("results.json", "checks/checks.json")]
    assert all("machine" not in p for p in committed) and "machine" in json.loads((out / "timings.json").read_text())
    run([workbench, "check", "--report", empty / "checks"], empty)
    installed = Path(site)
    assert not (installed / "benchmarks").exists() and not (installed / "workbench" / "bench").exists()
    assert not list(installed.glob("workbench/**/*reference*.py"))  # the tests' numpy oracle stays in tests/
    bench = subprocess.run([str(workbench), "bench", "--quick"], cwd=empty, capture_output=True, text=True, check=False)
    assert bench.returncode == 2 and bench.stderr.count("\n") == 1 and "python -m benchmarks" in bench.stderr
