"""CasADi workbench for nonlinear robust quadrotor flight controllers: the public API.

``import workbench as wb`` is cheap: every name below is imported on first use.

Example::

    >>> import workbench as wb
    >>> study = wb.load_study("paper", overrides={"simulation.duration": 1.0})
    >>> run = study.simulate(gains={"lambda1": 2.0})
    >>> round(float(run.t[-1]), 3)
    1.0

Names: :func:`load_study`, :func:`parse_study`, :class:`Study` and the results its methods return,
:class:`SimulationResult`, :class:`ComparisonResult`, :class:`MonteCarloResult`, :class:`SensitivityResult`,
:class:`TuneResult` (``workbench.api``);
:func:`register_controller`, :func:`controllers` (``workbench.control.registry``);
:func:`check_controller` (``workbench.testing``); :func:`studies_dir`, :func:`study_names`
(``workbench.resources``); the modules ``control`` (controller authoring) and ``testing``.
"""

from __future__ import annotations

import importlib
from importlib.metadata import PackageNotFoundError, version
from typing import Any

try:
    __version__ = version("workbench")
except PackageNotFoundError:  # a source tree on sys.path, not installed
    __version__ = "0+unknown"

_LAZY: dict[str, str] = {
    "load_study": "workbench.api:load_study",
    "parse_study": "workbench.api:parse_study",
    "Study": "workbench.api:Study",
    "SimulationResult": "workbench.api:SimulationResult",
    "ComparisonResult": "workbench.api:ComparisonResult",
    "MonteCarloResult": "workbench.api:MonteCarloResult",
    "TuneResult": "workbench.api:TuneResult",
    "SensitivityResult": "workbench.api:SensitivityResult",
    "register_controller": "workbench.control.registry:register_controller",
    "unregister_controller": "workbench.control.registry:unregister_controller",
    "controllers": "workbench.control.registry:available",
    "check_controller": "workbench.testing:check_controller",
    "load_exported": "workbench.export.compiled:load_exported",
    "studies_dir": "workbench.resources:studies_dir",
    "study_names": "workbench.resources:study_names",
    "StudyError": "workbench.study.schema:StudyError",
    "InputError": "workbench.errors:InputError",
    "ControllerError": "workbench.errors:ControllerError",
    "control": "workbench.control",
    "testing": "workbench.testing",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name: str) -> Any:
    target = _LAZY.get(name)
    if target is None:
        raise AttributeError(f"module 'workbench' has no attribute {name!r}")
    module, _, attr = target.partition(":")
    value = importlib.import_module(module)
    value = getattr(value, attr) if attr else value
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
