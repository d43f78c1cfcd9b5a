"""Compatibility alias: the paper's printed numbers moved to :mod:`workbench.study.paper`.

The study build uses them, so they sit in the study layer, below this package (tests/test_layers.py);
this module keeps the old import path working.
"""

from __future__ import annotations

from workbench.study.paper import (
    MONTE_CARLO_68_69,
    MONTE_CARLO_RUNS,
    PAPER_STUDY_NAME,
    TABLE1,
    TABLE1_SOURCE,
    is_paper_study,
)

__all__ = [
    "MONTE_CARLO_68_69",
    "MONTE_CARLO_RUNS",
    "PAPER_STUDY_NAME",
    "TABLE1",
    "TABLE1_SOURCE",
    "is_paper_study",
]
