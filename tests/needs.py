"""What a test needs of the machine: a C compiler.  Without one the test is skipped, unless
``WORKBENCH_REQUIRE_COMPILER=1`` (set by ``.ci/run``), where it fails instead, as the plug-in
tests do with ``WORKBENCH_REQUIRE_PLUGIN=1``.

A module or a test marks itself with :func:`needs_compiler`; a fixture that finds out only while
it runs calls :func:`no_compiler`.
"""

from __future__ import annotations

import os
from typing import NoReturn

import pytest

from workbench.simulation.compile import JitConfig, jit_active

REQUIRE_COMPILER = "WORKBENCH_REQUIRE_COMPILER"
REASON = "no C compiler"


def compiler_required() -> bool:
    """Whether the environment requires a C compiler (``WORKBENCH_REQUIRE_COMPILER=1``)."""
    return os.environ.get(REQUIRE_COMPILER) == "1"


def compiler_missing(jit: bool = False) -> bool:
    """Whether no C compiler is found (``jit``: or the compiled path is switched off, ``WORKBENCH_JIT=0``)."""
    config = JitConfig.from_env()
    return not jit_active(config) if jit else config.compiler is None


def needs_compiler(jit: bool = False) -> pytest.MarkDecorator:
    """A ``skipif`` mark for a test that needs a C compiler (``jit``: the compiled path on, as
    :func:`compiler_missing`); a :class:`RuntimeError` at collection instead when one is required."""
    missing = compiler_missing(jit)
    if missing and compiler_required():
        raise RuntimeError(
            f"{REASON}{' (or WORKBENCH_JIT=0)' if jit else ''}, and {REQUIRE_COMPILER}=1 requires one (cc or gcc on PATH, or WORKBENCH_CC)"
        )
    return pytest.mark.skipif(missing, reason=REASON)


def no_compiler(reason: str = REASON) -> NoReturn:
    """Skip the running test for want of a compiler, or fail it when one is required."""
    if compiler_required():
        pytest.fail(f"{reason}, and {REQUIRE_COMPILER}=1 requires one")
    pytest.skip(reason)
