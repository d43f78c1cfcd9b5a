"""The ``--json`` of simulate, compare, montecarlo, sensitivity and tune against records kept from before a redesign.

The records in ``tests/golden/`` were written by the commands themselves on two small studies (the
paper's and the flight study on a 2 s horizon, few runs and trials).  Wall times, provenance and the
storage URL vary between runs and are left out; every other key and number must agree, the numbers
to a relative 1e-7.  ``python tests/test_golden.py`` rewrites the records (only after a change of
meaning that the commit says).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

GOLDEN = Path(__file__).resolve().parent / "golden"
# (record name, command line after `workbench`; {out} is a fresh folder)
CASES: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("simulate-paper", ("simulate", "paper-small.toml")),
    ("simulate-paper-baseline", ("simulate", "paper-small.toml", "--baseline")),
    ("simulate-flight", ("simulate", "flight-small.toml")),
    ("compare-paper", ("compare", "paper-small.toml")),
    ("montecarlo-paper", ("montecarlo", "paper-small.toml")),
    ("montecarlo-flight", ("montecarlo", "flight-small.toml")),
    ("sensitivity-paper", ("sensitivity", "paper-small.toml")),
    ("tune-paper", ("tune", "paper-small.toml", "--out", "{out}")),
)
VOLATILE = frozenset({"timing", "provenance", "storage", "wall_s"})
RELATIVE = 1e-7


def stable(doc: Any) -> Any:
    """``doc`` without the keys that change from run to run (wall times, provenance, paths)."""
    if isinstance(doc, dict):
        return {k: stable(v) for k, v in doc.items() if k not in VOLATILE and not k.endswith("_s")}
    if isinstance(doc, list):
        return [stable(v) for v in doc]
    return doc


def differences(expected: Any, got: Any, where: str = "") -> list[str]:
    """Where ``got`` differs from ``expected``: keys, types, strings exactly, numbers to :data:`RELATIVE`.

    >>> differences({"a": [1.0, "x"]}, {"a": [1.0 + 1e-12, "x"]})
    []
    >>> differences({"a": 1.0}, {"a": 1.1, "b": 2})[0]
    'a: 1.0 != 1.1'
    >>> differences({}, {"b": 2})
    [": keys added ['b']"]
    """
    if isinstance(expected, dict) and isinstance(got, dict):
        out = [d for k in expected if k in got for d in differences(expected[k], got[k], f"{where}.{k}".lstrip("."))]
        if set(expected) - set(got):
            out.append(f"{where}: keys missing {sorted(set(expected) - set(got))}")
        if set(got) - set(expected):
            out.append(f"{where}: keys added {sorted(set(got) - set(expected))}")
        return out
    if isinstance(expected, list) and isinstance(got, list):
        if len(expected) != len(got):
            return [f"{where}: length {len(expected)} != {len(got)}"]
        return [d for i, (e, g) in enumerate(zip(expected, got)) for d in differences(e, g, f"{where}[{i}]")]
    numbers = (int, float)
    if isinstance(expected, numbers) and isinstance(got, numbers) and not isinstance(expected, bool):
        return [] if math.isclose(expected, got, rel_tol=RELATIVE, abs_tol=1e-12) else [f"{where}: {expected} != {got}"]
    return [] if expected == got else [f"{where}: {expected!r} != {got!r}"]


def run_case(args: tuple[str, ...], tmp: Path) -> Any:
    """The command's ``--json`` record, run from :data:`GOLDEN` as a user would."""
    out = tmp / "out"
    argv = [a.replace("{out}", str(out)) for a in args]
    json_path = tmp / "record.json"
    proc = subprocess.run(
        [sys.executable, "-m", "workbench", *argv, "--json", str(json_path)], cwd=GOLDEN, capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0, proc.stderr
    return stable(json.loads(json_path.read_text()))


@pytest.mark.slow
@pytest.mark.parametrize("name, args", CASES, ids=[c[0] for c in CASES])
def test_json_agrees_with_the_golden_record(name: str, args: tuple[str, ...], tmp_path: Path) -> None:
    expected = json.loads((GOLDEN / f"{name}.json").read_text())
    bad = differences(expected, run_case(args, tmp_path))
    assert not bad, f"{name}: " + "; ".join(bad[:20])


if __name__ == "__main__":
    import tempfile

    for name, args in CASES:
        with tempfile.TemporaryDirectory() as tmp:
            record = run_case(args, Path(tmp))
        (GOLDEN / f"{name}.json").write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        print(f"wrote {name}.json")
