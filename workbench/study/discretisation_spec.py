"""The ``[discretisation]`` section of a study: whether its runs carry the error estimate by default.

Kept apart from :mod:`workbench.analysis.discretisation` so that the study schema can import it
without the simulation stack.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

DISCRETISATION_FIELDS: tuple[str, ...] = ("check",)


class DiscretisationSpecError(ValueError):
    """A field of ``[discretisation]`` and the rule it breaks (the schema names the file)."""

    def __init__(self, field: str, rule: str) -> None:
        self.field, self.rule = field, rule
        super().__init__(f"{field}: {rule}")


@dataclass(frozen=True)
class DiscretisationSpec:
    """``check = true``: ``simulate``, ``compare`` and ``montecarlo`` estimate the discretisation error
    without ``--discretisation`` (``reproduce`` always does)."""

    check: bool = False


def parse_discretisation(table: Mapping[str, Any]) -> DiscretisationSpec:
    """Validate the decoded ``[discretisation]`` table.

    >>> parse_discretisation({"check": True})
    DiscretisationSpec(check=True)
    """
    for key in table:
        if key not in DISCRETISATION_FIELDS:
            raise DiscretisationSpecError(f"discretisation.{key}", f"unknown field; allowed: {', '.join(DISCRETISATION_FIELDS)}")
    check = table.get("check", DiscretisationSpec.check)
    if not isinstance(check, bool):
        raise DiscretisationSpecError("discretisation.check", f"must be true or false, got {check!r}")
    return DiscretisationSpec(check=check)


def wanted(flag: bool, spec: DiscretisationSpec | None) -> bool:
    """Whether a command estimates the error: its ``--discretisation`` flag, or the study's ``check``.

    >>> wanted(False, DiscretisationSpec(check=True)), wanted(False, None)
    (True, False)
    """
    return flag or (spec is not None and spec.check)
