"""The report folder of a ``tune``: ``tuned-gains.toml``, ``index.md``/``index.html``, figures and ``result.json``."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from workbench.analysis.requirements import family
from workbench.application.tune_result import TuneResult
from workbench.document import Block, Bullets, Code, Document, Image, Para, Section, Table, to_html, to_markdown
from workbench.io import atomic_write_bytes, atomic_write_json, staged_files
from workbench.model.plant import TRACKED
from workbench.reports.certificate_figures import FILES as CERTIFICATE_FIGURES
from workbench.reports.certificate_figures import certificate_figures
from workbench.reports.tables import CERTIFICATE_HEAD, certificate_rows
from workbench.study.requirement_names import INPUT_FAMILIES
from workbench.tuning.report import (
    bound_warnings,
    dimension_value,
    failure_counts,
    fmt_gain,
    gains_fragment,
    history_figure,
    pareto_figure,
)

GAINS_FILE = "tuned-gains.toml"  # the --gains fragment of the tuned gains
REPORT_HTML = "index.html"
# the set; not the database
REPORT_FILES = ("history.png", "pareto.png", *CERTIFICATE_FIGURES, GAINS_FILE, "index.md", REPORT_HTML, "result.json")


def write_report(result: TuneResult, out: Path) -> None:
    """Write the report of ``result`` into ``out``: the figures, the tuned gains (if any), the report, the JSON;
    as one set (:func:`workbench.io.staged_files`): a file of the previous report that this one lacks is removed."""
    with staged_files(out, REPORT_FILES) as stage:
        _write_files(result, stage)


def _write_files(result: TuneResult, out: Path) -> None:
    figures = [history_figure(result.history, out / "history.png").name]
    if result.spec.multi_objective:
        figures.append(pareto_figure(result.history, result.pareto, out / "pareto.png").name)
    c = result.certification
    if c is not None:
        figures += [f.name for f in certificate_figures(c.runs, c.nominal, c.certificate, out, c.rotor_limits)]
    p_best = result.p_best
    if p_best is not None:
        comment = (
            f"tuned by workbench tune on {result.study.path} (optuna study {result.optuna_study!r}, "
            f"storage {result.storage}); best cost {result.best_value:.6g}"
        )
        atomic_write_bytes(out / GAINS_FILE, gains_fragment(result.space, p_best, comment).encode())
    doc = tune_document(result, figures)
    atomic_write_bytes(out / "index.md", to_markdown(doc).encode())
    atomic_write_bytes(out / REPORT_HTML, to_html(doc).encode())
    atomic_write_json(out / "result.json", result.to_json())


def _fmt(v: float | None, digits: int = 4) -> str:
    return "-" if v is None else f"{v:.{digits}g}"


def _counts(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{n} {k.replace('(refine)', ' (refinement)')}" for k, n in counts.items()) or "none"


def _refine_text(r: Mapping[str, Any] | None) -> str:
    if not r:
        return "Gradient refinement: not run."
    method = r.get("method", "L-BFGS-B")
    end = "no feasible point" if r.get("end_value") is None else f"{r['end_value']:.6g}"
    linearised = r.get("surrogate") == "linearised" or "linearised gradient" in method
    smoothed = r.get("surrogate") == "smoothed" or "smoothed surrogate" in method
    gradients = (
        "gradients of the smoothed surrogate, every point judged by its unsmoothed cost"
        if smoothed
        else "the unmodified loop's cost, differentiated as the smoothed loop"
        if linearised
        else "exact gradients"
    )
    label = method if "smoothed surrogate" in method or "linearised gradient" in method else f"{method}, {gradients}"
    text = (
        f"Gradient refinement ({label}): cost {r['start_value']:.6g} -> {end} in "
        f"{r['evaluations']} evaluations, {r['iterations']} iterations; {r['message']}."
    )
    if r.get("gradient_constraints"):
        text += (
            f" Constraints with {'surrogate' if smoothed else 'linearised' if linearised else 'exact'} gradients: "
            f"{', '.join(r['gradient_constraints'])}; every constraint checked on the unsmoothed loop at every point."
        )
    return text


def _requirement_rows(reqs: Mapping[str, Mapping[str, Any]], names: list[str]) -> tuple[tuple[str, ...], ...]:
    rows = []
    for n in names:
        r = reqs[n]
        b = r["bound"]
        bound = (
            "-"
            if b is None
            else (
                f"in [{b['min']:g}, {b['max']:g}]"
                if b["max"] is not None and b["min"] is not None
                else f"<= {b['max']:g}"
                if b["max"] is not None
                else f">= {b['min']:g}"
            )
        )
        verdict = (
            "-"
            if r["start_pass"] is None
            else " -> ".join("pass" if r[f"{k}_pass"] else "FAIL" for k in ("start", "tuned") if f"{k}_pass" in r)
        )
        rows.append((n, r["unit"], bound, _fmt(r.get("start")), _fmt(r.get("tuned")), verdict))
    return tuple(rows)


def verdict_text(result: TuneResult) -> str:
    """The report's first line: the certificate's verdict, or why there is none."""
    c = result.certification
    if result.best_params is None:
        return "NO TUNED GAINS: no feasible trial."
    if c is not None:
        cert = c.certificate
        scope = f" Also: {cert.scope()}." if cert.scope() else ""
        return f"{cert.verdict.upper()} on {cert.draws} held-out draws (confidence {cert.confidence:g}): {cert.advice()}.{scope}"
    if result.spec.constraints:
        return "NOT CERTIFIED: the certification was not run (--certify-draws 0); run workbench certify on the tuned gains."
    return "No [tuning.constraints]: nothing to certify; the tuned gains lower the cost only."


def _sum_rmse(m: Mapping[str, Any]) -> float:
    return float(sum(m["rmse"][c] for c in TRACKED))


def summary_blocks(result: TuneResult) -> tuple[Block, ...]:
    """One screen: the verdict, the cost and Σ RMSE before and after, the trials, the certificate table."""
    rows = [("tuning cost", _fmt(result.start_value, 6), _fmt(result.best_value, 6))]
    for scenario, pair in result.before_after.items():
        if "start" in pair and "tuned" in pair:
            rows.append((f"Σ RMSE, {scenario}", f"{_sum_rmse(pair['start']):.4f}", f"{_sum_rmse(pair['tuned']):.4f}"))
    c = result.certification
    if c is not None:
        rows.append((f"Σ RMSE, certification draws ({c.certificate.draws})", "-", f"{c.sum_rmse:.4f}"))
    failed = failure_counts(result.history)
    blocks: list[Block] = [
        Para(verdict_text(result)),
        Table(("measure", "start", "tuned"), tuple(rows), caption="Cost and Σ RMSE (z in m + angles in deg) before and after"),
        Para(
            f"Trials: {_counts(result.trials)}; wall time {result.wall_s:.1f} s."
            + (f" Failed trials by reason: {', '.join(f'{n} {why}' for why, n in failed.items())}." if failed else "")
        ),
    ]
    if c is not None:
        cert = c.certificate
        blocks.append(
            Table(
                CERTIFICATE_HEAD,
                certificate_rows(cert),
                caption=(
                    f"Certificate: {cert.draws} held-out draws under the tuning conditions (run seeds disjoint from the "
                    f"tuning's), one-sided Clopper–Pearson lower bound at confidence {cert.confidence:g}; "
                    f"{cert.failed_runs} run(s) failed"
                ),
            )
        )
    return tuple(blocks)


def tune_document(result: TuneResult, figures: list[str]) -> Document:
    """The tune report: costs, refinement, tuned gains, requirements, before/after metrics, importances, ``figures``."""
    space, p_best, reqs, conditions = result.space, result.p_best, result.requirements, result.conditions
    gain_rows = tuple(
        (
            d.param,
            fmt_gain(dimension_value(d, space.p0)),
            "-" if p_best is None else fmt_gain(dimension_value(d, p_best)),
            f"[{d.low:g}, {d.high:g}]" + (" log" if d.log else ""),
        )
        for d in space.dims
    )
    metric_rows = []
    for scenario, rows in result.before_after.items():
        for label, m in rows.items():
            metric_rows.append((scenario, label) + tuple(f"{m['rmse'][c]:.4f} / {m['mae'][c]:.4f}" for c in TRACKED))
    best_text = "no feasible trial" if result.best_value is None else f"{result.best_value:.6g}"
    start_text = "-" if result.start_value is None else f"{result.start_value:.6g}"
    blocks: list[Block] = [
        Para(
            f"Cost of the starting gains: {start_text}; best: {best_text}; wall time {result.wall_s:.1f} s; "
            f"trials by state: {_counts(result.trials)}."
        ),
        Para(_refine_text(result.refine)),
        Para(
            "Tuned in the idealised loop of the paper (no flight conditions)."
            if conditions is None
            else "Tuned under flight conditions (the study's sections with [tuning.<section>] merged over them; "
            "simulate and reproduce do not use the [tuning.*] ones):"
        ),
        *([Code(conditions)] if conditions is not None else []),
    ]
    if result.spec.constraint_margin:
        blocks.append(
            Para(
                f"The bounds below are those the tuning held: {result.spec.constraint_margin:.0%} inside the declared ones "
                "(constraint_margin); the certificate above judges the declared bounds."
            )
        )
    warnings = bound_warnings(space, result.best_params)
    if warnings:
        blocks.append(Bullets(tuple(f"Warning: {w}" for w in warnings)))
    blocks.append(
        Table(
            ("dimension", "start", "tuned", "range"),
            gain_rows,
            caption="Tuned gains against the starting ones (4 significant digits; exact values in tuned-gains.toml)",
        )
    )
    if reqs:
        effort = [n for n in reqs if family(n) in INPUT_FAMILIES or n.endswith(".rotor")]
        other = [n for n in reqs if n not in effort]
        blocks.append(
            Table(
                ("input metric", "unit", "bound", "start", "tuned", "pass/fail"),
                _requirement_rows(reqs, effort),
                caption="Effort and peaks, nominal scenario (peak |u|, min u, RMS about hover, total variation per s)",
            )
        )
        blocks.append(
            Table(
                ("requirement", "unit", "bound", "start", "tuned", "pass/fail"),
                _requirement_rows(reqs, other),
                caption="Requirements, nominal scenario (docs/requirements.md); pass/fail for the constrained ones, on the tuning's draws",
            )
        )
        undefined: dict[str, list[str]] = {}
        for n, r in reqs.items():
            labels = [k for k in ("start", "tuned") if r.get(f"{k}_note")]
            for k in labels:
                tag = n if len(labels) == 2 and r["start_note"] == r["tuned_note"] else f"{n} ({k})"
                undefined.setdefault(r[f"{k}_note"], []).append(tag)
        if undefined:
            blocks.append(Bullets(tuple(f"Undefined ('-'): {', '.join(dict.fromkeys(ns))}: {why}" for why, ns in undefined.items())))
    blocks += [
        Table(
            ("scenario", "gains") + tuple(f"{c}: RMSE / MAE" for c in TRACKED),
            tuple(metric_rows),
            caption="Table-1 metrics before and after (held-out draws were not used in tuning)",
        ),
        Table(
            ("parameter", "importance"),
            tuple((k, f"{v:.3f}") for k, v in result.importances.items()) or (("-", "-"),),
            caption="optuna parameter importances (fANOVA)",
        ),
    ]
    sections = [
        Section("Verdict", summary_blocks(result)),
        Section("Result", tuple(blocks)),
        Section("Figures", tuple(Image(f, f.removesuffix(".png").replace("_", " ")) for f in figures)),
    ]
    return Document(f"Tuning: {result.optuna_study}", tuple(sections))
