"""Plain-text tables in the layout of Table 1."""

from __future__ import annotations

from collections.abc import Mapping

from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.model.plant import TRACKED

Metrics = Mapping[str, Mapping[str, float]]  # metric -> channel -> value


DIVERGED_MARK = "*"


def _diverged_label(label: str, diverged: Mapping[str, float | None] | None, key: str) -> str:
    return f"{label} {DIVERGED_MARK}" if diverged and diverged.get(key) is not None else label


def diverged_notes(diverged: Mapping[str, float | None] | None, labels: Mapping[str, str] | None = None) -> list[str]:
    """One footnote per diverged scheme: when, and which span its metrics cover.

    Example: ``diverged_notes({"ftdsc": 1.25})`` is
    ``["* ftdsc diverged at t = 1.25 s: its metrics cover [0, 1.25) s only"]``.
    """
    return [f"{DIVERGED_MARK} {(labels or {}).get(k, k)} diverged at t = {t:g} s: its metrics cover [0, {t:g}) s only"
            for k, t in (diverged or {}).items() if t is not None]


def table1(rows: Mapping[str, Metrics], diverged: Mapping[str, float | None] | None = None) -> str:
    """``rows``: scheme label -> metrics; one line per (index, scheme) as in Table 1; ``diverged``: label -> the
    time the run left the domain (or None), marked and footnoted."""
    head = ["index", "scheme"] + [f"{c} ({DISPLAY_UNIT[c]})" for c in TRACKED]
    body = [
        [metric.upper(), _diverged_label(label, diverged, label)] + [f"{m[metric][c]:.4f}" for c in TRACKED]
        for metric in ("mae", "rmse")
        for label, m in rows.items()
    ]
    widths = [max(len(r[i]) for r in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < 2 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join([*(fmt.format(*r) for r in [head, *body]), *diverged_notes(diverged)])


def ratios(ours: Mapping[str, Metrics], paper: Mapping[str, Metrics]) -> dict[str, dict[str, dict[str, float]]]:
    """ours / paper per scheme, metric and channel (schemes present in both)."""
    return {
        kind: {m: {c: ours[kind][m][c] / paper[kind][m][c] for c in TRACKED} for m in ("mae", "rmse")}
        for kind in ours if kind in paper
    }


def table1_beside_paper(ours: Mapping[str, Metrics], paper: Mapping[str, Metrics],
                        labels: Mapping[str, str], diverged: Mapping[str, float | None] | None = None) -> str:
    """Table 1 with our value, the printed value and their ratio in every cell: ``ours / paper (ratio)``."""
    r = ratios(ours, paper)
    head = ["index", "scheme"] + [f"{c} ({DISPLAY_UNIT[c]}): ours / paper (ratio)" for c in TRACKED]
    body = []
    for metric in ("mae", "rmse"):
        for kind, m in ours.items():
            cells = [
                f"{m[metric][c]:.4f} / {paper[kind][metric][c]:.4f} ({r[kind][metric][c]:.2f})" if kind in paper
                else f"{m[metric][c]:.4f}"
                for c in TRACKED
            ]
            body.append([metric.upper(), _diverged_label(labels.get(kind, kind), diverged, kind)] + cells)
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < 2 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join([*(fmt.format(*row) for row in [head, *body]), *diverged_notes(diverged, labels)])


def montecarlo_table(summary: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """mean ± std (worst) per metric and channel."""
    head = ["index"] + [f"{c} ({DISPLAY_UNIT[c]}): mean ± std (worst)" for c in TRACKED]
    body = [[metric.upper()] + [f"{s[c]['mean']:.4f} ± {s[c]['std']:.4f} ({s[c]['worst']:.4f})" for c in TRACKED]
            for metric, s in summary.items()]
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row) for row in [head, *body])
