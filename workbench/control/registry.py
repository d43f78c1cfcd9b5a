"""The controller registry: built-ins, the ``workbench.controllers`` entry points, and notebook registrations.

A study's ``[controller] kind`` names a class here.  A package makes its controller available with an
entry point (``[project.entry-points."workbench.controllers"]``, e.g. ``stsmc = "workbench_stsmc:SuperTwisting"``),
read on first use, never at import; :func:`register_controller` adds a class from a running session.
Writing a controller: docs/plugins.md.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from importlib.metadata import entry_points
from typing import TYPE_CHECKING, cast

from workbench.errors import InputError

if TYPE_CHECKING:
    from workbench.control.base import Controller
    from workbench.model.parameters import ParamSpec

GROUP = "workbench.controllers"

_registered: dict[str, type[Controller]] = {}


class RegistryError(InputError):
    """A plug-in cannot be loaded or registered; one line naming the entry point or class."""


def _builtins() -> dict[str, type[Controller]]:
    from workbench.control.ftdsc import Ftdsc
    from workbench.control.ntsm_dsc import NtsmDsc

    return {kind_of(NtsmDsc): NtsmDsc, kind_of(Ftdsc): Ftdsc}


def _plugins() -> tuple[dict[str, type[Controller]], dict[str, str]]:
    """Loaded entry points by kind, and the broken ones by entry-point name with why (one line)."""
    found: dict[str, type[Controller]] = {}
    broken: dict[str, str] = {}
    for ep in entry_points(group=GROUP):
        try:
            cls = ep.load()
            _check_class(cls, f"entry point {GROUP}:{ep.name}")
        except RegistryError as exc:
            broken[ep.name] = str(exc)
        except Exception as exc:  # noqa: BLE001 -- a broken plug-in is reported in one line, not a traceback
            broken[ep.name] = (
                f"entry point {GROUP}:{ep.name} ({ep.value}): cannot be loaded ({type(exc).__name__}: {' '.join(str(exc).split())})"
            )
        else:
            found[kind_of(cls)] = cls
    return found, broken


def broken_plugins() -> dict[str, str]:
    """Entry points that cannot be loaded: name -> one-line reason (they are left out of :func:`available`)."""
    return _plugins()[1]


def is_builtin(kind: str) -> bool:
    """Whether ``kind`` names a controller shipped with the workbench (its faults are bugs, not the user's).

    >>> is_builtin("ntsm-dsc"), is_builtin("stsmc")
    (True, False)
    """
    return kind in _builtins()


def kind_of(cls: type[Controller]) -> str:
    """The class attribute ``kind`` of a controller class (checked by registration).

    The :class:`Controller` protocol declares ``kind`` as a read-only instance member, so mypy sees a
    property on the class object; the classes define it as a plain class attribute, read here.

    Example::

        >>> from workbench.control.ntsm_dsc import NtsmDsc
        >>> kind_of(NtsmDsc)
        'ntsm-dsc'
    """
    return cast(str, cls.kind)


def class_gain_specs(cls: type[Controller]) -> tuple[ParamSpec, ...]:
    """The class attribute ``gain_specs`` of a controller class, without building one (see :func:`kind_of`).

    Example::

        >>> from workbench.control.ntsm_dsc import NtsmDsc
        >>> class_gain_specs(NtsmDsc)[0].name
        'zeta'
    """
    return cast("tuple[ParamSpec, ...]", cls.gain_specs)


def _check_class(cls: object, where: str) -> None:
    if not isinstance(cls, type):
        raise RegistryError(f"{where}: must be a class, got {type(cls).__name__}")
    kind = getattr(cls, "kind", None)
    if not isinstance(kind, str) or not kind:
        raise RegistryError(f"{where}: {cls.__name__}.kind must be a non-empty string")
    for attr in ("gain_specs", "conditions", "state_names", "law"):
        if not hasattr(cls, attr):
            raise RegistryError(f"{where}: {cls.__name__} has no attribute {attr!r} (see workbench.control.Controller)")


def register_controller(cls: type[Controller], *, replace: bool = False) -> type[Controller]:
    """Make ``cls`` selectable as ``[controller] kind = cls.kind`` in this session.

    Usable as a decorator.  A kind that is already taken (built-in, plug-in or registered)
    is refused unless ``replace``.

    Example::

        >>> import workbench as wb
        >>> @wb.register_controller
        ... class Mine(wb.control.NtsmDsc):
        ...     kind = "mine"
        >>> "mine" in wb.controllers()
        True
        >>> wb.unregister_controller("mine")
    """
    _check_class(cls, "register_controller")
    kind = kind_of(cls)
    if not replace and kind in available() and available()[kind] is not cls:
        raise RegistryError(f"register_controller: kind {kind!r} is already registered ({available()[kind].__module__}); pass replace=True")
    _registered[kind] = cls
    return cls


def unregister_controller(kind: str) -> None:
    """Forget a class added by :func:`register_controller` (built-ins and entry points stay)."""
    _registered.pop(kind, None)


def available() -> dict[str, type[Controller]]:
    """Every selectable kind -> class: built-ins, then entry points, then session registrations.

    Example::

        >>> from workbench.control.registry import available
        >>> sorted(available())[:2]
        ['ftdsc', 'ntsm-dsc']
    """
    return {**_builtins(), **_plugins()[0], **_registered}


def controller_class(kind: str) -> type[Controller]:
    """The class of ``kind``; :class:`KeyError` when unknown (callers phrase the error)."""
    return available()[kind]


def label(kind: str) -> str:
    """The display label of ``kind``: the class's ``label`` attribute, else the kind itself."""
    cls = available().get(kind)
    return str(getattr(cls, "label", kind)) if cls is not None else kind


class Labels(Mapping[str, str]):
    """A read-only view ``kind -> label`` over the registry as it is when read."""

    def __getitem__(self, kind: str) -> str:
        if kind not in available():
            raise KeyError(kind)
        return label(kind)

    # narrower than Mapping.get (a label is always a str: the kind itself when unknown)
    def get(self, kind: str, default: str | None = None) -> str:  # type: ignore[override]
        return label(kind) if kind in available() else (kind if default is None else default)

    def __iter__(self) -> Iterator[str]:
        return iter(available())

    def __len__(self) -> int:
        return len(available())
