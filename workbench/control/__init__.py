"""Control laws and what a controller author needs (the public authoring API).

A controller is a class with ``kind``, ``label``, ``gain_specs``, ``conditions``,
``state_names`` and ``law(ctx, xc) -> ControlLaw`` (see :class:`Controller`).  The kinds a
study can select are those of :mod:`workbench.control.registry`: the built-ins, every
``workbench.controllers`` entry point and every :func:`register_controller` call.
"""

from __future__ import annotations

from workbench.control.base import (
    ESTIMATE,
    SLIDING,
    ChannelStates,
    ControlContext,
    ControlLaw,
    Controller,
    GainPair,
    pair_specs,
    stacked,
)
from workbench.control.ftdsc import Ftdsc
from workbench.control.ntsm_dsc import NtsmDsc
from workbench.control.primitives import abs_pow, sig
from workbench.control.registry import available, controller_class, register_controller
from workbench.model.parameters import (
    AXES,
    FILTER_EXPONENT,
    NONNEGATIVE,
    POSITIVE,
    UNIT_OPEN,
    Condition,
    Interval,
    ParamSpec,
)

__all__ = [
    "AXES",
    "ESTIMATE",
    "FILTER_EXPONENT",
    "NONNEGATIVE",
    "POSITIVE",
    "SLIDING",
    "UNIT_OPEN",
    "ChannelStates",
    "Condition",
    "ControlContext",
    "ControlLaw",
    "Controller",
    "Ftdsc",
    "GainPair",
    "Interval",
    "NtsmDsc",
    "ParamSpec",
    "abs_pow",
    "available",
    "controller_class",
    "pair_specs",
    "register_controller",
    "sig",
    "stacked",
]
