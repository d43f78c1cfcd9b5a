"""``--gains FILE``: a TOML fragment of gains applied on top of a study.

The fragment holds ``[controller.gains]`` and/or ``[baseline.gains]`` tables
(the tuned-gains output of ``workbench tune`` has this form).  Values are
validated like the study's own, with errors naming the fragment file.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tomllib
from pathlib import Path
from types import MappingProxyType

from workbench.model.parameters import suggest
from workbench.resources import gains_names, resolve_gains
from workbench.study.schema import Study, StudyError

ROLES = ("controller", "baseline")


def apply_gains_file(study: Study, path: str | Path) -> Study:
    """``study`` with the gains of ``path`` (a file, or a shipped gain set by name) merged over its own."""
    path = resolve_gains(path)
    try:
        raw = path.read_bytes()
        data = tomllib.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        raise StudyError(path, "", f"gains file not found (shipped gain sets: {', '.join(gains_names())})") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise StudyError(path, "", f"unreadable gains file ({exc})") from None
    if not data:
        raise StudyError(path, "", "empty gains file (needs [controller.gains] or [baseline.gains])")
    changes = {}
    for role, table in data.items():
        if role not in ROLES:
            raise StudyError(path, role, f"unknown section{suggest(role, ROLES)}; allowed: controller, baseline")
        if not isinstance(table, dict) or set(table) - {"gains"} or not isinstance(table.get("gains"), dict):
            raise StudyError(path, role, f"must contain only a [{role}.gains] table")
        spec = study.role(role)
        changes[role] = dataclasses.replace(spec, gains=MappingProxyType({**spec.gains, **table["gains"]}))
    digest = hashlib.sha256((study.sha256 + hashlib.sha256(raw).hexdigest()).encode()).hexdigest()
    return dataclasses.replace(study, sha256=digest, gains_file=str(path), **changes)
