"""The export folder: ``NAME.h``, ``NAME.c``, ``export.json`` and the integration files."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from workbench.export.codegen import Generated
from workbench.export.compiled import MANIFEST
from workbench.export.law import SampledLaw


def manifest_record(law: SampledLaw, gen: Generated, prefix: str, precision: str, study: str) -> dict[str, Any]:
    """What ``export.json`` holds: enough to load, call and document the step without reading C."""

    def elements(es: tuple[Any, ...]) -> list[dict[str, str]]:
        return [{"name": e.name, "unit": e.unit, "description": e.description} for e in es]

    return {
        "prefix": prefix,
        "precision": precision,
        "kind": law.kind,
        "study": study,
        "rate": law.rate,
        "sizes": gen.sizes,
        "uses_w": gen.uses_w,
        "uses_iw": gen.uses_iw,
        "ref_order": law.ref_order,
        "ref_time": law.ref_time,
        "meas": elements(law.meas),
        "ref": elements(law.ref),
        "cmd": elements(law.cmd),
        "states": elements(law.states),
        "params": [{"name": p.name, "size": p.size, "unit": p.unit, "value": list(p.value)} for p in law.params],
    }


def write_sources(out: Path, prefix: str, gen: Generated, record: dict[str, Any]) -> list[Path]:
    """Write the header, the source and the manifest into ``out`` (created); their paths."""
    out.mkdir(parents=True, exist_ok=True)
    files = [out / f"{prefix}.h", out / f"{prefix}.c", out / MANIFEST]
    files[0].write_text(gen.header, encoding="utf-8")
    files[1].write_text(gen.source, encoding="utf-8")
    files[2].write_text(json.dumps(record, indent=2) + "\n", encoding="utf-8")
    return files
