"""Plain-text tables in the layout of Table 1.

With discretisation error estimates (``errors``: scheme -> ``family.channel`` -> error, see
:mod:`workbench.analysis.discretisation`) every value is printed as :func:`format_measured`
does: ``value ± error``, no more digits than the error supports.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from workbench.analysis.certificate import Certificate
from workbench.analysis.comparison import Metrics, ratios
from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.analysis.requirements import unit
from workbench.document import text_table
from workbench.model.plant import TRACKED

Errors = Mapping[str, float]  # "rmse.z" -> discretisation error of that metric
# Decimals of a value without an estimate (Table 1 prints 4), and the most a value is ever given.
DECIMALS = 4


def format_measured(value: float, error: float | None, decimals: int = DECIMALS) -> str:
    """``value ± error`` with the error to one significant digit and the value to the same decimal place,
    never finer than ``decimals`` (an error below it is printed as is: the ``decimals`` are all supported).
    Without an estimate (None, non-finite) the value with ``decimals`` decimals.

    >>> format_measured(1.856341, 1.1e-3)
    '1.856 ± 0.001'
    >>> format_measured(0.840417, 5.3e-4)
    '0.8404 ± 0.0005'
    >>> format_measured(0.719034, 2.8e-5)
    '0.7190 ± 3e-05'
    >>> format_measured(123.4, 21.0)
    '120 ± 20'
    >>> format_measured(0.5, None)
    '0.5000'
    """
    if error is None or not math.isfinite(error) or not math.isfinite(value):
        return f"{value:.{decimals}f}"
    if error == 0.0:
        return f"{value:.{decimals}f} ± 0"
    e = float(f"{abs(error):.1g}")  # one significant digit (may round up a decade: 0.00096 -> 0.001)
    place = -math.floor(math.log10(e))  # decimal place of the error's digit
    if place > decimals:
        return f"{value:.{decimals}f} ± {e:.0e}"
    if place >= 0:
        return f"{value:.{place}f} ± {e:.{place}f}"
    scale = 10.0 ** (-place)
    return f"{round(value / scale) * scale:.0f} ± {e:.0f}"


def _cell(value: float, errors: Errors | None, key: str) -> str:
    return format_measured(value, None if errors is None else errors.get(key))


DIVERGED_MARK = "*"


def _diverged_label(label: str, diverged: Mapping[str, float | None] | None, key: str) -> str:
    return f"{label} {DIVERGED_MARK}" if diverged and diverged.get(key) is not None else label


def diverged_notes(diverged: Mapping[str, float | None] | None, labels: Mapping[str, str] | None = None) -> list[str]:
    """One footnote per diverged scheme: when, and which span its metrics cover.

    Example: ``diverged_notes({"ftdsc": 1.25})`` is
    ``["* ftdsc diverged at t = 1.25 s: its metrics cover [0, 1.25) s only"]``.
    """
    return [
        f"{DIVERGED_MARK} {(labels or {}).get(k, k)} diverged at t = {t:g} s: its metrics cover [0, {t:g}) s only"
        for k, t in (diverged or {}).items()
        if t is not None
    ]


def table1(
    rows: Mapping[str, Metrics], errors: Mapping[str, Errors] | None = None, diverged: Mapping[str, float | None] | None = None
) -> str:
    """``rows``: scheme label -> metrics; one line per (index, scheme) as in Table 1; ``errors``: per scheme
    label the discretisation errors, printed beside the values (:func:`format_measured`); ``diverged``:
    label -> the time the run left the domain (or None), marked and footnoted."""
    errors = errors or {}
    head = ["index", "scheme"] + [f"{c} ({DISPLAY_UNIT[c]})" for c in TRACKED]
    body = [
        [metric.upper(), _diverged_label(label, diverged, label)]
        + [_cell(m[metric][c], errors.get(label), f"{metric}.{c}") for c in TRACKED]
        for metric in ("mae", "rmse")
        for label, m in rows.items()
    ]
    return "\n".join([text_table(head, body, left=(0, 1)), *diverged_notes(diverged)])


def table1_beside_paper(
    ours: Mapping[str, Metrics],
    paper: Mapping[str, Metrics],
    labels: Mapping[str, str],
    errors: Mapping[str, Errors] | None = None,
    diverged: Mapping[str, float | None] | None = None,
) -> str:
    """Table 1 with our value, the printed value and their ratio in every cell: ``ours / paper (ratio)``;
    with ``errors`` (per scheme) ours is ``value ± error`` (:func:`format_measured`); ``diverged`` marks
    and footnotes the schemes that left the domain."""
    r = ratios(ours, paper)
    errors = errors or {}
    head = ["index", "scheme"] + [f"{c} ({DISPLAY_UNIT[c]}): ours / paper (ratio)" for c in TRACKED]
    body = []
    for metric in ("mae", "rmse"):
        for kind, m in ours.items():
            cells = [
                f"{_cell(m[metric][c], errors.get(kind), f'{metric}.{c}')} / {paper[kind][metric][c]:.4f} ({r[kind][metric][c]:.2f})"
                if kind in paper
                else _cell(m[metric][c], errors.get(kind), f"{metric}.{c}")
                for c in TRACKED
            ]
            body.append([metric.upper(), _diverged_label(labels.get(kind, kind), diverged, kind)] + cells)
    return "\n".join([text_table(head, body, left=(0, 1)), *diverged_notes(diverged, labels)])


def montecarlo_table(summary: Mapping[str, Mapping[str, Mapping[str, float]]], errors: Errors | None = None) -> str:
    """mean ± std (worst) per metric and channel; with ``errors`` a row ``dt-error`` per metric below,
    and mean, std and worst to the decimals that error supports."""
    head = ["index"] + [f"{c} ({DISPLAY_UNIT[c]}): mean ± std (worst)" for c in TRACKED]
    body = []
    for metric, s in summary.items():
        cells = []
        for c in TRACKED:
            e = None if errors is None else errors.get(f"{metric}.{c}")
            mean = format_measured(s[c]["mean"], e).split(" ± ")[0]
            places = len(mean.split(".")[1]) if "." in mean else 0
            std = f"{s[c]['std']:.{places}f}"
            std = f"{s[c]['std']:.0e}" if float(std) == 0.0 and s[c]["std"] > 0 else std
            cells.append(f"{mean} ± {std} ({s[c]['worst']:.{places}f})")
        body.append([metric.upper()] + cells)
        if errors is not None:
            body.append(
                [f"{metric.upper()} dt-error"]
                + [format_measured(s[c]["mean"], errors.get(f"{metric}.{c}")).partition(" ± ")[2] or "-" for c in TRACKED]
            )
    return text_table(head, body, left=(0,))


def _requirement_cell(v: float | None) -> str:
    return "-" if v is None else f"{v:.4g}"


def requirements_table(rows: Mapping[str, Mapping[str, float | None]]) -> str:
    """One line per requirement, one column per label (``-``: undefined, see the JSON's notes).

    >>> print(requirements_table({"ntsm-dsc": {"peak.uF": 13.96}}))
    requirement  unit  ntsm-dsc
    peak.uF      N        13.96
    """
    labels = list(rows)
    names = list(dict.fromkeys(n for r in rows.values() for n in r))
    body = [[n, unit(n)] + [_requirement_cell(rows[k].get(n)) for k in labels] for n in names]
    return text_table(["requirement", "unit", *labels], body, left=(0, 1))


def requirements_summary_table(summary: Mapping[str, Mapping[str, float | None]]) -> str:
    """mean ± std (worst) per requirement over Monte Carlo runs."""
    cell = _requirement_cell
    body = [
        [n, unit(n), "- (undefined in every run)" if s["mean"] is None else f"{cell(s['mean'])} ± {cell(s['std'])} ({cell(s['worst'])})"]
        for n, s in summary.items()
    ]
    return text_table(["requirement", "unit", "mean ± std (worst)"], body, left=(0, 1))


CERTIFICATE_HEAD = ("requirement", "unit", "bound", "probability", "passes", "rate", "lower bound", "worst", "margin", "verdict")


def certificate_rows(cert: Certificate) -> tuple[tuple[str, ...], ...]:
    """The certificate's rows under :data:`CERTIFICATE_HEAD`: one per requirement (the terminal and the reports)."""
    return tuple(
        (
            r.constraint.name,
            unit(r.constraint.name),
            r.constraint.describe().split(" with ")[0],
            f"{r.probability:g}",
            f"{r.passes}/{r.draws}",
            f"{r.rate:.3f}",
            f"{r.lower_bound:.4f}",
            _requirement_cell(r.worst),
            _requirement_cell(r.margin),
            "certified" if r.certified else "NOT certified",
        )
        for r in cert.requirements
    )


def certificate_table(cert: Certificate) -> str:
    """The certificate as aligned text (:func:`certificate_rows`)."""
    return text_table(CERTIFICATE_HEAD, certificate_rows(cert), left=(0, 1, 2, 9))
