"""The reproduction report's section on flight conditions: each gain set's Monte Carlo table under the
study's ``[tuning.*]`` conditions and, where it was certified, its certificate."""

from __future__ import annotations

from workbench.analysis.certificate import Certificate
from workbench.document import Block, Para, Section, Table, text_table
from workbench.paper.flight_conditions import COLUMNS as FLIGHT_COLUMNS
from workbench.paper.flight_conditions import cells, describe, reproduce_conditions
from workbench.paper.reproduction import Reproduction
from workbench.reports.tables import CERTIFICATE_HEAD, certificate_rows

FLIGHT_STATISTICS = ("mean", "worst")  # worst: the largest over the runs (the smallest for min uF)
FLIGHT_TITLE = "The printed, filter-fix and tuned gains under flight conditions"


def _flight_rows(rep: Reproduction) -> tuple[tuple[str, ...], ...]:
    rows = []
    for g in rep.flight:
        for stat in FLIGHT_STATISTICS:
            values = cells(g, stat)
            rows.append(
                (g.label, f"{stat} of {len(g.result.per_run) - len(g.result.failed)}")
                + tuple("-" if (v := values[key]) is None else f"{scale * v:.4g}" for _, key, scale in FLIGHT_COLUMNS)
            )
    return tuple(rows)


def flight_table(rep: Reproduction) -> Table:
    """Tracking, effort, chattering, peaks and saturation of each gain set under flight conditions."""
    failed = ", ".join(f"{g.label} {len(g.result.failed)}" for g in rep.flight)
    return Table(
        ("gain set", "statistic") + tuple(label for label, _, _ in FLIGHT_COLUMNS),
        _flight_rows(rep),
        caption=f"Monte Carlo under flight conditions (seed {rep.seed}); failed runs: {failed}. rms: about "
        "hover; tv: total variation per second (chattering); torque columns: the largest of u1..u3; "
        "saturation: time with a commanded rotor thrust outside its limits",
    )


def flight_text(rep: Reproduction) -> str:
    """The flight-conditions table as aligned text, for the terminal."""
    head = ["gain set", "statistic", *(label for label, _, _ in FLIGHT_COLUMNS)]
    return "\n".join([text_table(head, _flight_rows(rep), left=(0, 1))] + [f"note: {n}" for n in rep.flight_notes])


def flight_section(rep: Reproduction) -> Section:
    conditions = reproduce_conditions(rep.gain_sets[0].study)
    certified = [g for g in rep.flight if g.certificate is not None]
    how = (
        "the same runs are workbench certify on each gain set (held-out draws, run seeds disjoint from the tuning's)"
        if certified
        else "the same runs are workbench montecarlo on the study with these sections"
    )
    blocks: list[Block] = [
        Para(
            "Table 1 is computed in the paper's idealised loop. Here each gain set flies the random disturbances "
            f"under flight conditions, the study's [tuning.*] sections, as tune sees them: {describe(conditions)} "
            f"Every run draws its plant and its noise from its run seed; {how} (results.json flight_conditions)."
        ),
        flight_table(rep),
    ]
    for g in certified:
        assert g.certificate is not None
        scope = f" Also: {g.certificate.scope()}." if g.certificate.scope() else ""
        blocks.append(Para(f"Certificate of '{g.label}': {g.certificate.verdict.upper()}: {g.certificate.advice()}.{scope}"))
        blocks.append(certificate_block(g.label, g.certificate))
    blocks += [Para(f"Note: {n}.") for n in rep.flight_notes]
    return Section(FLIGHT_TITLE, tuple(blocks))


def certificate_block(label: str, cert: Certificate) -> Table:
    """One gain set's certificate: per requirement the passes, rate, lower bound, worst value and margin."""
    return Table(
        CERTIFICATE_HEAD,
        certificate_rows(cert),
        caption=f"Certificate of '{label}': {cert.draws} held-out draws, Clopper–Pearson lower bound at confidence {cert.confidence:g}",
    )
