"""Errors that are the user's input, not a bug: the CLI prints them as one line, exit 2."""

from __future__ import annotations


class InputError(ValueError):
    """Bad input: a study file, a gain, a command-line value."""


class DivergenceError(RuntimeError):
    """A simulation left the model's domain or became non-finite."""

    def __init__(self, message: str, time: float, state: dict[str, float]) -> None:
        super().__init__(message)
        self.time = time
        self.state = state


class ControllerError(InputError):
    """A controller's law breaks its contract or raises while it is built: ``controller KIND: what``.

    >>> str(ControllerError("mine", "the law returned no 'est'"))
    "controller mine: the law returned no 'est'"
    """

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(f"controller {kind}: {message}")
        self.kind = kind
