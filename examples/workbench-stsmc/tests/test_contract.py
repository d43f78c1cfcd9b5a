"""The plug-in on itself: the workbench's controller contract, and discovery by entry point."""

from __future__ import annotations

from workbench_stsmc import SuperTwisting

import workbench as wb
from workbench.testing import check_controller


def test_contract() -> None:
    check_controller(SuperTwisting).raise_if_failed()


def test_found_by_entry_point() -> None:
    assert wb.controllers()["stsmc"] is SuperTwisting
