"""Control laws; :data:`CONTROLLERS` maps a study's ``controller.kind`` to its class."""

from __future__ import annotations

from workbench.control.base import Controller
from workbench.control.ftdsc import Ftdsc
from workbench.control.ntsm_dsc import NtsmDsc

CONTROLLERS: dict[str, type[Controller]] = {NtsmDsc.kind: NtsmDsc, Ftdsc.kind: Ftdsc}

__all__ = ["CONTROLLERS", "Controller"]
