"""The tests' plain-numpy closed loop (``tests/reference_numpy.py``), which the numpy baseline times."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

NAME = "reference_numpy"  # the module name the tests import it under (tests/conftest.py puts tests/ on sys.path)
PATH = Path(__file__).resolve().parents[1] / "tests" / f"{NAME}.py"


def numpy_reference() -> ModuleType:
    """The reference module, loaded once from :data:`PATH`.

    >>> numpy_reference().N_STATE
    32
    """
    loaded = sys.modules.get(NAME)
    if loaded is not None:
        return loaded
    spec = importlib.util.spec_from_file_location(NAME, PATH)
    if spec is None or spec.loader is None:
        raise ImportError(f"{PATH}: not a Python module")
    module = importlib.util.module_from_spec(spec)
    sys.modules[NAME] = module  # before executing it: its dataclasses look their module up
    spec.loader.exec_module(module)
    return module
