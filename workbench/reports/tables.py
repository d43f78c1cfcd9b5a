"""Plain-text tables in the layout of Table 1."""

from __future__ import annotations

from collections.abc import Mapping

from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.analysis.requirements import unit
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


def ratios(ours: Mapping[str, Metrics], paper: Mapping[str, Metrics]) -> dict[str, dict[str, dict[str, float]]]:
    """ours / paper per scheme, metric and channel (schemes present in both)."""
    return {
        kind: {m: {c: ours[kind][m][c] / paper[kind][m][c] for c in TRACKED} for m in ("mae", "rmse")}
        for kind in ours if kind in paper
    }


def table1_beside_paper(ours: Mapping[str, Metrics], paper: Mapping[str, Metrics],
                        labels: Mapping[str, str]) -> str:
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
            body.append([metric.upper(), labels.get(kind, kind)] + cells)
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < 2 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row) for row in [head, *body])


def montecarlo_table(summary: Mapping[str, Mapping[str, Mapping[str, float]]]) -> str:
    """mean ± std (worst) per metric and channel."""
    head = ["index"] + [f"{c} ({DISPLAY_UNIT[c]}): mean ± std (worst)" for c in TRACKED]
    body = [[metric.upper()] + [f"{s[c]['mean']:.4f} ± {s[c]['std']:.4f} ({s[c]['worst']:.4f})" for c in TRACKED]
            for metric, s in summary.items()]
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row) for row in [head, *body])


def _aligned(head: list[str], body: list[list[str]], left: int) -> str:
    widths = [max(len(row[i]) for row in [head, *body]) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" if i < left else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join(fmt.format(*row) for row in [head, *body])


def _cell(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def requirements_table(rows: Mapping[str, Mapping[str, float | None]]) -> str:
    """One line per requirement, one column per label (``-``: undefined, see the JSON's notes).

    >>> print(requirements_table({"ntsm-dsc": {"peak.uF": 13.96}}))
    requirement  unit  ntsm-dsc
    peak.uF      N        13.96
    """
    labels = list(rows)
    names = list(dict.fromkeys(n for r in rows.values() for n in r))
    body = [[n, unit(n)] + [_cell(rows[k].get(n)) for k in labels] for n in names]
    return _aligned(["requirement", "unit", *labels], body, 2)


def requirements_summary_table(summary: Mapping[str, Mapping[str, float | None]]) -> str:
    """mean ± std (worst) per requirement over Monte Carlo runs."""
    body = [[n, unit(n), "- (undefined in every run)" if s["mean"] is None
             else f"{_cell(s['mean'])} ± {_cell(s['std'])} ({_cell(s['worst'])})"] for n, s in summary.items()]
    return _aligned(["requirement", "unit", "mean ± std (worst)"], body, 2)
