"""Compatibility alias: the ``[discretisation]`` section moved to :mod:`workbench.study.discretisation_spec`.

The study schema parses it, so it sits in the study layer, below this package (tests/test_layers.py);
this module keeps the old import path working.
"""

from __future__ import annotations

from workbench.study.discretisation_spec import (
    DISCRETISATION_FIELDS,
    DiscretisationSpec,
    DiscretisationSpecError,
    parse_discretisation,
    wanted,
)

__all__ = [
    "DISCRETISATION_FIELDS",
    "DiscretisationSpec",
    "DiscretisationSpecError",
    "parse_discretisation",
    "wanted",
]
