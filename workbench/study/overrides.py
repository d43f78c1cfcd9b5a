"""``--gains FILE``: a TOML fragment of gains applied on top of a study.

The fragment holds ``[controller.gains]`` and/or ``[baseline.gains]`` tables
(the tuned-gains output of ``workbench tune`` has this form).  Values are
validated like the study's own, with errors naming the fragment file.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from types import MappingProxyType

from workbench.errors import InputError
from workbench.model.parameters import suggest
from workbench.resources import gains_names, resolve_gains
from workbench.study.schema import Study, StudyError, check_physics, decode_toml, simulation_spec

ROLES = ("controller", "baseline")


def with_duration(study: Study, duration: float | None, flag: str = "--duration") -> Study:
    """``study`` on the horizon ``duration`` (same ``dt``), validated like ``simulation.duration``.

    The one way every command changes a horizon.  Example: ``with_duration(study, 2.0)`` runs 2 s;
    ``with_duration(study, None)`` is ``study``; ``0.0005`` with ``dt = 0.001`` is an ``InputError``.
    """
    if duration is None:
        return study
    try:
        spec = simulation_spec(study.path, duration, study.simulation.dt)
    except StudyError as exc:
        raise InputError(f"{flag} {duration:g}: {exc.rule.replace('must', 'the horizon must', 1)} (dt of {study.path})") from None
    try:
        check_physics(study, duration)
    except StudyError as exc:
        raise InputError(f"{flag} {duration:g}: {exc}") from None
    return dataclasses.replace(study, simulation=spec)


def apply_gains_file(study: Study, path: str | Path) -> Study:
    """``study`` with the gains of ``path`` (a file, or a shipped gain set by name) merged over its own."""
    path = resolve_gains(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise StudyError(path, "", f"gains file not found (shipped gain sets: {', '.join(gains_names())})") from None
    except OSError as exc:
        raise StudyError(path, "", f"unreadable gains file ({exc})") from None
    data = decode_toml(path, raw)
    if not data:
        raise StudyError(path, "", "empty gains file (needs [controller.gains] or [baseline.gains])")
    merged = study
    for role, table in data.items():
        if role not in ROLES:
            raise StudyError(path, role, f"unknown section{suggest(role, ROLES)}; allowed: controller, baseline")
        if not isinstance(table, dict) or set(table) - {"gains"} or not isinstance(table.get("gains"), dict):
            raise StudyError(path, role, f"must contain only a [{role}.gains] table")
        spec = study.role(role)
        merged = merged.with_role(role, dataclasses.replace(spec, gains=MappingProxyType({**spec.gains, **table["gains"]})))
    digest = hashlib.sha256((study.sha256 + hashlib.sha256(raw).hexdigest()).encode()).hexdigest()
    return dataclasses.replace(merged, sha256=digest, gains_file=str(path))
