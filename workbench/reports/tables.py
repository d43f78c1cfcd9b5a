"""Plain-text tables in the layout of Table 1."""

from __future__ import annotations

from collections.abc import Mapping

from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.model.plant import TRACKED

Metrics = Mapping[str, Mapping[str, float]]  # metric -> channel -> value


def table1(rows: Mapping[str, Metrics]) -> str:
    """``rows``: scheme label -> metrics; one line per (index, scheme) as in Table 1."""
    head = ["index", "scheme"] + [f"{c} ({DISPLAY_UNIT[c]})" for c in TRACKED]
    body = [
        [metric.upper(), label] + [f"{m[metric][c]:.4f}" for c in TRACKED]
        for metric in ("mae", "rmse")
        for label, m in rows.items()
    ]
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < 2 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*r) for r in [head, *body])
