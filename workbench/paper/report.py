"""The reproduction report of section 4: findings, Table 1 side by side, figures, provenance.

Three kinds of statement are kept apart and labelled: what the paper claims,
what we chose where the paper is silent (reconstruction choices), and what we
found.
"""

from __future__ import annotations

import inspect
import json
import os
from pathlib import Path

import numpy as np

from workbench.analysis.comparison import LABELS, ratios, run_keys
from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.analysis.requirements import unit
from workbench.control.registry import controller_class
from workbench.document import (
    Block,
    Bullets,
    Code,
    Document,
    Image,
    Link,
    Para,
    Section,
    Table,
    to_html,
    to_markdown,
)
from workbench.io import atomic_write_bytes
from workbench.model.plant import TRACKED
from workbench.paper.checks import ReportedRun
from workbench.paper.figures import Figures, write_figures
from workbench.paper.flight_conditions import cells
from workbench.paper.flight_report import FLIGHT_TITLE, flight_section, flight_text
from workbench.paper.montecarlo_report import (
    CH,
    DISCRETISATION_NOTE,
    discretisation_table,
    failed_table,
    montecarlo_table,
    sweep_table,
    unit_head,
)
from workbench.paper.numbers import TABLE1, TABLE1_SOURCE
from workbench.paper.reproduce import CHECKS_DIR
from workbench.paper.reproduction import RESULTS_FILE, SWEEP_TOLERANCE, TIMINGS_FILE, GainSet, Reproduction, requirement_values
from workbench.provenance import command as current_command
from workbench.provenance import versions
from workbench.reports.tables import format_measured
from workbench.study.montecarlo_spec import MONTE_CARLO_68_69


def table1(gs: GainSet) -> Table:
    ours = {k: r.metrics for k, r in gs.runs.items()}
    r = ratios(ours, TABLE1)
    rows = []
    for metric in ("mae", "rmse"):
        for kind in ours:
            err = gs.discretisation[kind].error if kind in gs.discretisation else {}
            name = LABELS.get(kind, kind)
            rows.append(
                (metric.upper(), f"{name}, ours") + tuple(format_measured(ours[kind][metric][c], err.get(f"{metric}.{c}")) for c in TRACKED)
            )
            if kind in TABLE1:  # the paper prints Table 1 for its two schemes only
                rows.append((metric.upper(), f"{name}, paper") + tuple(f"{TABLE1[kind][metric][c]:.4f}" for c in TRACKED))
                rows.append((metric.upper(), "ratio ours / paper") + tuple(f"{r[kind][metric][c]:.2f}" for c in TRACKED))
    return Table(
        ("index", "scheme") + unit_head(),
        tuple(rows),
        caption=f"Table 1, gain set '{gs.label}': ours (± the discretisation error of dt, see "
        f"'Discretisation error') beside {TABLE1_SOURCE}",
    )


def residual_table(gs: GainSet) -> Table:
    rows = tuple((LABELS.get(k, k),) + tuple(f"{v[c]:.4g}" for c in TRACKED) for k, v in gs.residuals.items())
    return Table(
        ("scheme",) + unit_head(),
        rows,
        caption=f"Error after the transient (max |e| over the last third of the run), gain set '{gs.label}'",
    )


def requirement_table(gs: GainSet) -> Table:
    """The requirements (README: Requirements) of every run of the gain set, nominal scenario; ``-``: undefined
    (e.g. the overshoot of a moving reference)."""
    values = requirement_values(gs)
    names = list(dict.fromkeys(n for v in values.values() for n in v))
    rows = tuple((n, unit(n)) + tuple("-" if v.get(n) is None else f"{v[n]:.4g}" for v in values.values()) for n in names)
    return Table(
        ("requirement", "unit") + tuple(LABELS.get(k, k) for k in values),
        rows,
        caption=f"Requirements on the simulated trajectories, gain set '{gs.label}' (idealised loop)",
    )


def _converged(gs: GainSet, kind: str) -> list[str]:
    return [s for s, c in zip(CH, TRACKED) if gs.residuals[kind][c] < (SWEEP_TOLERANCE if c == "z" else 0.5)]


def _kinds(gs: GainSet) -> tuple[str, str]:
    """The kinds of the study's [controller] and [baseline] (whatever classes they are)."""
    return run_keys(gs.study)


def _paper_value(kind: str, metric: str, channel: str) -> str:
    unit = DISPLAY_UNIT[channel]
    return f"{TABLE1[kind][metric][channel]} {unit}" if kind in TABLE1 else "not printed"


def findings(rep: Reproduction) -> Bullets:
    printed = rep.gain_sets[0]
    ours, base = _kinds(printed)
    name, base_name = LABELS.get(ours, ours), LABELS.get(base, base)
    items = []
    z_res = printed.residuals[ours]["z"]
    conv = _converged(printed, ours)
    items.append(
        f"Gains of {printed.study.path} (gain set '{printed.label}'): the altitude loop of {name} does "
        f"{'not ' if 'z' not in conv else ''}converge: max |e_z| after the transient is {z_res:.3f} m "
        f"(paper: MAE {_paper_value(ours, 'mae', 'z')}). Converged channels: {', '.join(conv) or 'none'}."
    )
    sw = rep.sweep
    if sw is not None:  # the paper's filter (32): the sweep runs only for controllers that have lambda1, lambda2
        run = printed.runs[ours].experiment
        g = run.model.layout.values(run.p)
        lam1, lam2, l1 = (float(np.ravel(g[n])[0]) for n in ("lambda1", "lambda2", "l1"))
        lhs, rhs = lam1 * (lam2 + l1 * lam1), l1 * lam2
        items.append(
            f"The finite-time filter (32) with λ1 = {lam1:g}, λ2 = {lam2:g}, l1 = {l1:g} "
            f"{'meets' if lhs > rhs else 'violates'} the Routh condition λ1(λ2 + l1 λ1) > l1 λ2 of the linearised "
            f"outer loop ({lam1:g}·({lam2:g} + {l1:g}·{lam1:g}) = {lhs:.3g} {'>' if lhs > rhs else '≤'} {rhs:.3g}). "
            f"Over a {sw.lambda1.size}×{sw.lambda2.size} grid of (λ1, λ2) the nonlinear loop converges (max |e_z| < "
            f"{SWEEP_TOLERANCE} m after the transient) where the linear condition predicts it on "
            f"{100 * sw.agreement(SWEEP_TOLERANCE):.0f}% of the grid points."
        )
    for gs in rep.gain_sets[1:]:
        r = ratios({k: x.metrics for k, x in gs.runs.items()}, TABLE1).get(ours)
        items.append(
            f"Gain set '{gs.label}' (ours, not the paper's): converged channels of {name}: "
            f"{', '.join(_converged(gs, ours)) or 'none'}"
            + (
                ""
                if r is None
                else "; Table 1 ratios ours/paper, RMSE: " + ", ".join(f"{s} {r['rmse'][c]:.2f}" for s, c in zip(CH, TRACKED))
            )
            + "."
        )
    last = rep.gain_sets[-1]
    better = [s for s, c in zip(CH, TRACKED) if last.runs[ours].metrics["rmse"][c] < last.runs[base].metrics["rmse"][c]]
    paper_better = [
        s for s, c in zip(CH, TRACKED) if ours in TABLE1 and base in TABLE1 and TABLE1[ours]["rmse"][c] < TABLE1[base]["rmse"][c]
    ]
    items.append(
        f"Against {base_name} (gain set '{last.label}'), {name} has the lower RMSE in "
        f"{', '.join(better) or 'no channel'} of z, φ, θ, ψ; the paper reports it lower in "
        f"{', '.join(paper_better) or 'no channel it prints'}. The largest errors after the transient (last third "
        "of the run) are "
        + ", ".join(f"{sym} {last.residuals[ours][c]:.2g} vs {last.residuals[base][c]:.2g}" for sym, c in zip(CH, TRACKED))
        + f" ({name} vs {base_name}; m, deg). For the paper's pair, the finite-time filter and ESO drive the errors "
        "to ~0 where the first-order filter and linear ESO leave a residual, as the paper's Remark 3 says; the "
        "FTDSC baseline is a reconstruction, so that comparison is only as good as it."
    )
    for label, mc in rep.montecarlo.items():
        s = mc.summary()
        items.append(
            f"Monte Carlo '{label}' ({len(mc.per_run)} runs, seed {rep.seed}): {len(mc.failed)} failed; "
            "worst RMSE " + ", ".join(f"{sym} {s['rmse'][c]['worst']:.3f}" for sym, c in zip(CH, TRACKED)) + "."
        )
    if rep.flight:
        parts = []
        for flown in rep.flight:
            mean, worst = cells(flown, "mean"), cells(flown, "worst")
            sat = worst["saturation.rotor"]
            parts.append(
                f"'{flown.label}' RMSE z {mean['rmse.z']:.3f} m (worst {worst['rmse.z']:.3f}), thrust chattering "
                f"{mean['tv.uF']:.3g} N/s, rotors saturated "
                + ("(no rotor signals)" if sat is None else f"up to {100 * sat:.2g} % of the time")
            )
        items.append(f"{FLIGHT_TITLE} ({len(rep.flight[0].result.per_run)} runs each, see that section): " + "; ".join(parts) + ".")
    if rep.checks is not None:
        items.append(f"Derivation checks: {checks_summary(rep.checks)} (report linked below).")
    return Bullets(tuple(items))


def checks_summary(checks: ReportedRun) -> str:
    """The one-line summary of the derivation checks' run (:meth:`workbench.paper.checks.ReportedRun.summary`)."""
    return checks.summary()


def checks_link(checks: ReportedRun, out: Path) -> str:
    """The checks report's page (where the run wrote it) relative to the report folder ``out``."""
    return Path(os.path.relpath(Path(checks.page).resolve(), Path(out).resolve())).as_posix()


def console_text(rep: Reproduction) -> str:
    """What ``workbench reproduce`` prints: each gain set's Table-1 metrics (± their discretisation error),
    then the flight-conditions table."""
    lines = []
    for gs in rep.gain_sets:
        lines.append(f"[{gs.label}]")
        for kind, r in gs.runs.items():
            m, disc = r.metrics, gs.discretisation.get(kind)
            err = {} if disc is None else disc.error
            lines.append(
                f"  {kind:9s} "
                + " | ".join(
                    f"{fam.upper()} " + " ".join(f"{c}={format_measured(m[fam][c], err.get(f'{fam}.{c}'))}" for c in m[fam])
                    for fam in ("rmse", "mae")
                )
            )
            if disc is not None:
                lines.append(f"  {'':9s} {disc.line()}")
    lines.append(f"under flight conditions ({len(rep.flight[0].result.per_run) if rep.flight else 0} runs each):")
    lines.append(flight_text(rep))
    return "\n".join(lines)


def provenance_section(rep: Reproduction, command: list[str]) -> Section:
    v = versions()
    rows = tuple((k, val) for k, val in v.items())
    files = tuple((gs.label, gs.study.source, gs.study.sha256) for gs in rep.gain_sets)
    return Section(
        "Provenance",
        (
            Table(("package", "version"), rows),
            Table(("gain set", "files", "sha256 (study + gains)"), files),
            Link(
                "Wall times of each stage: ", TIMINGS_FILE, TIMINGS_FILE, " (beside this page, not committed: they change with every run)."
            ),
            Para(
                f"Monte Carlo seed {rep.seed}; every run's own seed is in results.json (per_run) and reproduces it "
                "alone with workbench montecarlo --run-seed."
            ),
            Code(" ".join(command)),
        ),
    )


def baseline_doc(kind: str) -> str:
    """The description of the baseline's class: its module's docstring, else its own."""
    cls = controller_class(kind)
    module = inspect.getmodule(cls)
    # a module constant first: docstrings are gone under python -OO
    text = getattr(cls, "description", None) or getattr(module, "DESCRIPTION", None)
    return (text or (module.__doc__ if module is not None else None) or cls.__doc__ or kind).strip()


def build_document(rep: Reproduction, figures: Figures, command: list[str] | None = None) -> Document:
    command = command if command is not None else current_command()
    first = rep.gain_sets[0].study
    sections = [
        Section("Findings", (findings(rep),)),
        Section(
            "What is the paper's, what is ours",
            (
                Para(
                    "Paper's claims: the finite-time ESOs estimate the disturbances with a settling time under 10 s "
                    "(Fig. 6); the proposed scheme tracks better than FTDSC (Table 1, Figs. 2-5); the Monte Carlo tracking "
                    "errors converge to zero in finite time (Figs. 7-8)."
                ),
                Para(
                    "Our reconstruction choices (the paper does not give them): references, initial state, duration, "
                    "step, the attitude gains L3, L4, l2, λ3, λ4, p3, m2, n2, and the whole FTDSC baseline. Each is "
                    f"stated with its reason in {first.path} and in README.md."
                ),
                Para("Our findings are the bullets above; every number comes from the runs on this page."),
            ),
        ),
    ]
    for gs in rep.gain_sets:
        blocks: list[Block] = [table1(gs), residual_table(gs), requirement_table(gs)]
        blocks += [Image(p, f"{gs.label}: {p.split('/')[-1].removesuffix('.png').replace('_', ' ')}") for p in figures[gs.label]]
        sections.append(Section(f"Gain set '{gs.label}': Table 1 and Figures 2-6", tuple(blocks)))
    mc_blocks: list[Block] = [
        montecarlo_table(rep),
        failed_table(rep),
        Para(
            "Random disturbances (68)-(69), each rand an independent U(0,1) draw per run: "
            + "; ".join(f"{k} = {v}" for k, v in MONTE_CARLO_68_69.items())
        ),
    ]
    for label in rep.montecarlo:
        mc_blocks += [
            Image(p, f"Monte Carlo, {label}: {p.split('/')[-1].removesuffix('.png').replace('_', ' ')}")
            for p in figures[f"montecarlo[{label}]"]
        ]
    sections.append(Section("Monte Carlo (section 4.2, Figures 7-8)", tuple(mc_blocks)))
    if rep.montecarlo_discretisation or any(gs.discretisation for gs in rep.gain_sets):
        sections.append(Section("Discretisation error", (discretisation_table(rep), Para(DISCRETISATION_NOTE))))
    if rep.sweep is not None:
        sections.append(
            Section(
                "Why the printed filter gains fail",
                (
                    Image(figures["sweep"][0], "Residual altitude error over the filter gains, with the Routh boundary"),
                    sweep_table(rep),
                ),
            )
        )
    if rep.flight:
        sections.append(flight_section(rep))
    base = first.role("baseline").kind
    sections.append(Section(f"The baseline: {LABELS.get(base, base)}", (Code(baseline_doc(base)),)))
    if rep.checks is not None:
        sections.append(
            Section(
                "Derivation checks",
                (
                    Link(
                        f"{checks_summary(rep.checks)}. Full list: ", "the derivation checks report", checks_link(rep.checks, rep.out), "."
                    ),
                ),
            )
        )
    sections.append(provenance_section(rep, command))
    return Document("Reproduction of Niu et al. 2021, section 4", tuple(sections))


PAGES = ("index.md", "index.html")
SET_FILES = (*PAGES, RESULTS_FILE, TIMINGS_FILE, "filter_sweep.png", CHECKS_DIR)  # besides the gain sets' folders


def report_entries(out: Path) -> frozenset[str]:
    """The names in ``out`` that a reproduction writes: :data:`SET_FILES` and the folders of the gain sets
    named in its results.json (none when it is missing or unreadable).

    >>> sorted(report_entries(Path("no-such-folder")))[:3]
    ['checks', 'filter_sweep.png', 'index.html']
    """
    try:
        record = json.loads((Path(out) / RESULTS_FILE).read_text())
        labels = {str(k) for section in ("gain_sets", "montecarlo") for k in record.get(section, {})}
    except (OSError, ValueError, AttributeError):
        labels = set()
    return frozenset(SET_FILES) | labels


def write_report(rep: Reproduction, command: list[str] | None = None) -> Path:
    """Render a finished reproduction into ``rep.out``: every figure, ``index.md`` and ``index.html``;
    returns the HTML page.
    """
    doc = build_document(rep, write_figures(rep), command)
    md, page = (Path(rep.out) / name for name in PAGES)
    atomic_write_bytes(md, to_markdown(doc).encode())
    atomic_write_bytes(page, to_html(doc).encode())
    return page
