"""Shared helpers: study files written on the fly, short horizons."""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER_STUDY = ROOT / "studies" / "paper.toml"
sys.path.insert(0, str(Path(__file__).resolve().parent))  # tests/reference_numpy.py
sys.path.insert(0, str(ROOT))  # the checkout's benchmarks/ (not installed with the package)


def shortened(study, duration: float, dt: float | None = None):
    """The same study on a shorter horizon (tests stay fast; full runs belong to reproduce)."""
    from workbench.study.schema import SimulationSpec

    return dataclasses.replace(study, simulation=SimulationSpec(duration, dt or study.simulation.dt))


@pytest.fixture
def write_study(tmp_path):
    def write(text: str, name: str = "study.toml") -> Path:
        path = tmp_path / name
        path.write_text(text)
        return path

    return write
