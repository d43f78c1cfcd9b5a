"""Compatibility alias: the closed loop moved to :mod:`workbench.loop.closed_loop`.

The loop wraps a controller, so it sits above :mod:`workbench.control`; this module keeps the old
import path (``from workbench.model.closed_loop import ClosedLoop``) working.  No workbench module
imports it, and ``import workbench.model`` does not load it (tests/test_layers.py lists it as the
one allowed upward import of the model layer).
"""

from __future__ import annotations

from workbench.loop.closed_loop import SMOOTHING_SPECS, SMOOTHING_WIDTH_DEFAULT, ClosedLoop, Scenario, channel_names

__all__ = ["SMOOTHING_SPECS", "SMOOTHING_WIDTH_DEFAULT", "ClosedLoop", "Scenario", "channel_names"]
