"""The measured account of the reported gradients: a corpus of studies, every controller gain, the reported
value and its verdict against central secants of the *unmodified* loop.

Per study: the estimates, the reported value, and the central secants at relative steps ``SECANT_STEPS``.
Summaries: the share of gains reported, the share within ``FLOOR_TOLERANCE`` of the 0.5 % secant among the
gains whose two secants agree within ``SECANTS_AGREE`` (the floor share), the worst error of a reported number
against the nearer secant, the same share among the gains *of effect* (``EFFECT_ELASTICITY``), the median
bias of each estimate alone, and the cost of the reported cost gradient in forward runs (wall time of its
sweeps / one forward run timed in the same process, and the same ratio of CPU times).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from continuation import continuation_judge

from workbench.control.base import shared_gains
from workbench.resources import studies_dir
from workbench.sensitivity.analysis import SensitivityAnalysis
from workbench.sensitivity.results import COST, MetricSensitivities, reported_slots
from workbench.sensitivity.verdict import (
    LINEARISED_NEGLIGIBLE,
    channels_of,
    faithful_channels,
    flight_check_width,
    judge,
    judge_flight_linearised,
    judge_linearised,
)
from workbench.study.build import build_experiment
from workbench.study.schema import SimulationSpec, load_study
from workbench.study.sensitivity_spec import EXACT, LINEARISED, SMOOTHED

CORPUS_DIR = Path(__file__).resolve().parent / "studies"  # the corpus's own studies (the others are shipped)
SECANT_STEPS: tuple[float, float] = (0.005, 0.02)  # relative steps of the central secants
SECANTS_AGREE = 0.10  # the floor counts the gains whose two secants agree within this
FLOOR_TOLERANCE = 0.25  # a reported gradient within this of the secant
FLOOR_SHARE = 0.90  # the floor set for that share
FLOOR_FORWARD_RUNS = 6.0  # the floor set for the cost of the cost gradient, in forward runs
# A gain is "of effect" where its secant elasticity |p/J secant(0.5 %)| is at least this: the idealised verdict's
# size test (LINEARISED_NEGLIGIBLE; under flight conditions it is 3e-3), applied to the secant, which the verdict
# does not see.  A 1 % change of a gain below it moves J by less than 1e-5 J.  The floor share among the gains of
# effect says whether the gains the verdict leaves null are the ones that matter for a design.
EFFECT_ELASTICITY = LINEARISED_NEGLIGIBLE
# rounds of (one forward run, the cost gradient's sweeps) timed back to back per case; the cost is the
# median of the rounds' ratios.  One forward run is 0.05-0.13 s and varies by 2x on a loaded host: timed
# apart from the sweeps (one round) the ratio moved by up to 2 forward runs between two audits.
FORWARD_TIMINGS = 3
# The width scan behind REPORTED_WIDTHS (workbench/study/sensitivity_spec.py): the surrogate's cost gradient at each of
# these widths (one sweep each, the compiled surrogate reused), judged like the reported one
SCAN_WIDTHS: tuple[float, ...] = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3, 1e-2)
CHANNEL_GROUPS: tuple[str, ...] = ("z", "phi", "theta", "psi", "shared")
# The continuation check in the width (continuation.py, measured, not adopted): each scan width
# against the next narrower one (a factor 3-3.3), from the same scan sweeps (no extra run)
CONTINUATION_PAIRS: tuple[tuple[float, float], ...] = tuple(
    zip(sorted(SCAN_WIDTHS, reverse=True)[:-1], sorted(SCAN_WIDTHS, reverse=True)[1:])
)


def channel_group(slot: str, controller_slots: tuple[str, ...], shared: Sequence[str] = ()) -> str:
    """The channel of a gain for the scan's tables ("shared" for the gains acting on every channel).

    >>> channel_group("p3[theta]", ("p3[theta]",)), channel_group("zeta", ("zeta",), ("zeta",))
    ('theta', 'shared')
    """
    channels = channels_of(slot, controller_slots, shared)
    return channels[0] if len(channels) == 1 else "shared"


@dataclass(frozen=True)
class AuditCase:
    """One study of the corpus: a file, an optional horizon override, the role (controller / baseline)."""

    path: Path
    duration: float | None = None
    role: str = "controller"
    why: str = ""

    @property
    def label(self) -> str:
        tail = "" if self.duration is None else f" ({self.duration:g} s)"
        role = "" if self.role == "controller" else f" [{self.role}]"
        return f"{Path(self.path).stem}{tail}{role}"


CORPUS: tuple[AuditCase, ...] = (
    AuditCase(CORPUS_DIR / "setpoint.toml", why="steps from rest, printed gains"),
    AuditCase(CORPUS_DIR / "setpoint-damped.toml", why="no altitude limit cycle: every channel converges"),
    AuditCase(CORPUS_DIR / "setpoint-all-axes.toml", why="steps on all four channels"),
    AuditCase(CORPUS_DIR / "setpoint-large-disturbance.toml", why="5x the §4.1 disturbances"),
    AuditCase(studies_dir() / "paper.toml", 10.0, why="the paper's sinusoids, tilted start"),
    AuditCase(studies_dir() / "paper.toml", why="the printed-gains altitude limit cycle over 30 s"),
    AuditCase(CORPUS_DIR / "setpoint.toml", role="baseline", why="FTDSC baseline (sig^c only)"),
    AuditCase(CORPUS_DIR / "paper-damped-transient.toml", why="smooth case: 1.5 s transient, damped filters"),
    AuditCase(studies_dir() / "flight.toml", why="flight conditions: rotor limits, 500 Hz sampling, delay, sensor noise"),
    AuditCase(studies_dir() / "flight.toml", 10.0, why="the same over 10 s"),
    AuditCase(CORPUS_DIR / "setpoint-flight.toml", why="the set-point study under the same flight conditions"),
)


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``|a - b| / |b|`` (inf where b = 0 and a != b)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.abs(a - b) / np.abs(b)
    return np.where(a == b, 0.0, out)


@dataclass(frozen=True)
class CaseAudit:
    case: AuditCase
    cost: float
    sensitivities: MetricSensitivities
    secants: np.ndarray  # slots x len(SECANT_STEPS)
    forward_run_s: float  # wall time of one forward run (median of FORWARD_TIMINGS), same process
    forward_run_cpu_s: float = float("nan")  # its CPU time
    forward_runs: tuple[float, float] = (float("nan"), float("nan"))  # cost gradient / forward run: wall, CPU
    rmse: np.ndarray = field(default_factory=lambda: np.zeros(0))  # the unmodified loop's RMSE per channel
    scan: dict[float, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # width -> (gradient, rmse)
    # linearised under flight conditions: width -> the gradient at the check width (FLIGHT_CHECK_FACTOR x width)
    scan_check: dict[float, np.ndarray] = field(default_factory=dict)
    shared: tuple[str, ...] = ()  # the controller's gains that act on every channel (control.base.shared_gains)

    def scan_summary(self) -> dict[str, Any]:
        """Per scan width: the surrogate alone within FLOOR_TOLERANCE of the 0.5 % secant per channel group
        (``[within, of]`` among gains whose secants agree), and the verdict's floor share and wrong numbers
        had that width been the reported one."""
        ms, sec = self.sensitivities, self.secants
        agree = relative(sec[:, 0], sec[:, 1]) <= SECANTS_AGREE
        controller = tuple(ms.slots)
        groups = [channel_group(s, controller, self.shared) for s in ms.slots]
        exact = ms.estimates[COST].get(EXACT, np.full(len(ms.slots), np.nan))
        out: dict[str, Any] = {}
        for w, (g, rmse) in self.scan.items():
            near = relative(g, sec[:, 0]) <= FLOOR_TOLERANCE
            alone = {
                grp: [int(np.sum(near & agree & (np.array(groups) == grp))), int(np.sum(agree & (np.array(groups) == grp)))]
                for grp in CHANNEL_GROUPS
            }
            faithful = faithful_channels(rmse, self.rmse)
            flight = "flight_conditions" in ms.method  # judged by the same rules as the reported numbers
            if ms.method["method"] == LINEARISED and flight:
                check = self.scan_check[w]
                judged = np.array(
                    [
                        judge_flight_linearised(float(g[j]), float(check[j]), float(ms.values[j]), self.cost, w, flight_check_width(w))[0]
                        for j in range(len(ms.slots))
                    ]
                )
            elif ms.method["method"] == LINEARISED:
                judged = np.array(
                    [judge_linearised(float(exact[j]), float(g[j]), float(ms.values[j]), self.cost, w)[0] for j in range(len(ms.slots))]
                )
            else:
                judged = np.array(
                    [
                        judge(
                            float(exact[j]),
                            float(g[j]),
                            float(ms.values[j]),
                            self.cost,
                            all(faithful[c] for c in channels_of(s, controller, self.shared)),
                            w,
                            flight=flight,
                        )[0]
                        for j, s in enumerate(ms.slots)
                    ]
                )
            reported = np.isfinite(judged)
            nearer = np.minimum(relative(judged, sec[:, 0]), relative(judged, sec[:, 1]))
            out[f"{w:g}"] = {
                "alone": alone,
                "floor_share": float(np.mean((relative(judged, sec[:, 0]) <= FLOOR_TOLERANCE)[agree])) if agree.any() else None,
                "wrong": int(np.sum(reported & (nearer > FLOOR_TOLERANCE))),
            }
        return out

    def continuation_summary(self) -> dict[str, Any]:
        """Per pair ``(width, narrower)`` of CONTINUATION_PAIRS: the floor share and the reported numbers
        > FLOOR_TOLERANCE off had :func:`continuation.continuation_judge` (the continuation check in place of
        the size test) been the verdict."""
        ms, sec = self.sensitivities, self.secants
        agree = relative(sec[:, 0], sec[:, 1]) <= SECANTS_AGREE
        controller = tuple(ms.slots)
        exact = ms.estimates[COST][EXACT]
        out: dict[str, Any] = {}
        if ms.method["method"] != SMOOTHED:
            return out  # the continuation check is a rule of the smoothed surrogate
        for w, narrow in CONTINUATION_PAIRS:
            if w not in self.scan or narrow not in self.scan:
                continue
            (g, rmse), (g2, rmse2) = self.scan[w], self.scan[narrow]
            fa, fb = faithful_channels(rmse, self.rmse), faithful_channels(rmse2, self.rmse)
            judged = np.array(
                [
                    continuation_judge(
                        float(exact[j]), float(g[j]), float(g2[j]), all(fa[c] and fb[c] for c in channels_of(s, controller, self.shared)), w
                    )[0]
                    for j, s in enumerate(ms.slots)
                ]
            )
            reported = np.isfinite(judged)
            nearer = np.minimum(relative(judged, sec[:, 0]), relative(judged, sec[:, 1]))
            out[f"{w:g}/{narrow:g}"] = {
                "floor_share": float(np.mean((relative(judged, sec[:, 0]) <= FLOOR_TOLERANCE)[agree])) if agree.any() else None,
                "wrong": int(np.sum(reported & (nearer > FLOOR_TOLERANCE))),
                "worst_error": float(np.max(nearer[reported])) if reported.any() else 0.0,
            }
        return out

    def summary(self) -> dict[str, Any]:
        """The case's numbers (see the module docstring)."""
        ms, sec = self.sensitivities, self.secants
        g = ms.gradients[COST]
        reported = np.isfinite(g)
        agree = relative(sec[:, 0], sec[:, 1]) <= SECANTS_AGREE
        within = relative(g, sec[:, 0]) <= FLOOR_TOLERANCE
        effect = agree & (effect_elasticity(ms.values, sec[:, 0], self.cost) >= EFFECT_ELASTICITY)
        nearer = np.minimum(relative(g, sec[:, 0]), relative(g, sec[:, 1]))
        worst = float(np.max(nearer[reported])) if reported.any() else 0.0
        bias = {
            name: float(np.median(relative(est, sec[:, 0])[agree])) if agree.any() else None for name, est in ms.estimates[COST].items()
        }
        alone = {
            name: float(np.mean(relative(est, sec[:, 0])[agree] <= FLOOR_TOLERANCE)) if agree.any() else None
            for name, est in ms.estimates[COST].items()
        }
        return {
            "study": self.case.label,
            "why": self.case.why,
            "cost": self.cost,
            "gains": len(ms.slots),
            "reported": int(reported.sum()),
            "share_reported": float(reported.mean()),
            "secants_agree": int(agree.sum()),
            "floor_share": float(np.mean(within[agree])) if agree.any() else None,
            "effect_gains": int(effect.sum()),
            "effect_share": float(np.mean(within[effect])) if effect.any() else None,
            "worst_error": worst,
            "wrong": [ms.slots[j] for j in np.nonzero(reported & (nearer > FLOOR_TOLERANCE))[0]],
            "median_bias_alone": bias,
            "floor_share_alone": alone,
            "cost_gradient_forward_runs": self.forward_runs[0],
            "cost_gradient_forward_runs_cpu": self.forward_runs[1],
            "sweeps": _sweeps(ms),
        }

    def rows(self) -> list[dict[str, Any]]:
        ms = self.sensitivities
        return [
            {
                "gain": s,
                "value": float(ms.values[j]),
                **{name: float(est[j]) for name, est in ms.estimates[COST].items()},
                "reported": None if not np.isfinite(ms.gradients[COST][j]) else float(ms.gradients[COST][j]),
                "verdict": ms.verdicts[COST][j].record(),
                **{f"secant {h:.1%}": float(self.secants[j, i]) for i, h in enumerate(SECANT_STEPS)},
            }
            for j, s in enumerate(ms.slots)
        ]


def effect_elasticity(values: np.ndarray, secant: np.ndarray, J: float) -> np.ndarray:
    """``|p/J secant|``: the elasticity of the cost by the secant (inf where J = 0).

    >>> effect_elasticity(np.array([2.0, 0.1]), np.array([-0.0006, 1.4]), 7.0).round(5).tolist()
    [0.00017, 0.02]
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(values * secant / J) if J != 0.0 else np.full(len(values), np.inf)


def _sweeps(ms: MetricSensitivities) -> int:
    """Adjoint sweeps of the cost gradient: one per estimate, or as the method records (linearised: one)."""
    record = ms.method.get("sweeps")
    return int(record["cost"]) if isinstance(record, dict) else len(ms.estimates[COST])


def central_secants(
    analysis: SensitivityAnalysis, slots: Sequence[str], steps: Sequence[float] = SECANT_STEPS, threads: int = 1
) -> np.ndarray:
    """Central secants of the unmodified loop's cost (Σ RMSE) at relative ``steps``: one batched map."""
    exp = analysis.experiment
    idx = analysis.slot_indices(slots)
    cols = []
    for j in idx:
        for h in steps:
            for sign in (1.0, -1.0):
                p = exp.p.copy()
                p[j] += sign * h * abs(exp.p[j])
                cols.append(p)
    P = np.column_stack(cols)
    f = analysis.metrics.function.map(P.shape[1], "thread", threads) if threads > 1 else analysis.metrics.function.map(P.shape[1])
    rmse = np.asarray(f(exp.x0, P, np.tile(exp.w[:, None], (1, P.shape[1])))[0])  # 4 channels x columns
    cost = rmse.sum(axis=0).reshape(len(idx), len(steps), 2)
    steps_abs = np.array([[s * abs(exp.p[j]) for s in steps] for j in idx])
    return (cost[:, :, 0] - cost[:, :, 1]) / (2 * steps_abs)


def audit_case(case: AuditCase, threads: int = 1, method: str = LINEARISED) -> CaseAudit:
    """Build the case, its reported cost gradient (its sweeps) and the secants of the unmodified loop."""
    study = load_study(case.path)
    if case.duration is not None:
        study = dataclasses.replace(study, simulation=SimulationSpec(case.duration, study.simulation.dt))
    exp = build_experiment(study, role=case.role)
    analysis = SensitivityAnalysis(exp, method=method)
    slots = reported_slots(exp)
    ms = analysis.metric_sensitivities(slots, threads=threads, cost_only=True)  # warm: the first call loads code
    wall, cpu, ratios = [], [], []
    for _ in range(FORWARD_TIMINGS):
        t0, c0 = time.perf_counter(), time.process_time()
        out = analysis.forward_run()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        ms = analysis.metric_sensitivities(slots, threads=threads, cost_only=True)
        ratios.append((ms.cost_gradient_s / wall[-1], ms.cost_gradient_cpu_s / max(cpu[-1], 1e-9)))
    idx = analysis.slot_indices(slots)
    scan, scan_check = {}, {}
    if analysis.linearised is not None and analysis.linearised_sweeps is not None:
        lin = analysis.linearised
        for w in SCAN_WIDTHS:  # every smoothed copy at w (under flight conditions the check copy at its factor)
            widths = (flight_check_width(w), w) if analysis.flight else (w,) * lin.copies
            G, rmse, _ = (np.asarray(a) for a in analysis.linearised_sweeps[0](exp.x0, lin.stacked(exp.p, widths), exp.w))
            scan[w] = (G[idx, -1], rmse.ravel())
            if analysis.flight:
                scan_check[w] = G[idx, -2]
    elif analysis.surrogate is not None:
        for w in SCAN_WIDTHS:
            g, rmse, _ = analysis.cost_sweep(analysis.cost_sweeps[1], analysis.surrogate_p(w))
            scan[w] = (g[idx], rmse)
    return CaseAudit(
        case,
        ms.metrics[COST],
        ms,
        central_secants(analysis, slots, threads=threads),
        float(np.median(wall)),
        float(np.median(cpu)),
        tuple(np.median(ratios, axis=0).tolist()),
        np.asarray(out[0]).ravel(),
        scan,
        scan_check,
        shared_gains(exp.model.controller),
    )


@dataclass(frozen=True)
class CorpusAudit:
    cases: tuple[CaseAudit, ...]

    def summary(self) -> dict[str, Any]:
        rows = [c.summary() for c in self.cases]
        return {
            "cases": len(rows),
            "share_reported": float(np.mean([r["share_reported"] for r in rows])),
            "floor_share_min": min(r["floor_share"] for r in rows if r["floor_share"] is not None),
            "effect_share_min": min((r["effect_share"] for r in rows if r["effect_share"] is not None), default=None),
            "worst_error": max(r["worst_error"] for r in rows),
            "wrong": sum(len(r["wrong"]) for r in rows),
            "cost_gradient_forward_runs_median": float(np.median([r["cost_gradient_forward_runs"] for r in rows])),
            "cost_gradient_forward_runs_max": max(r["cost_gradient_forward_runs"] for r in rows),
            "cost_gradient_forward_runs_cpu_median": float(np.median([r["cost_gradient_forward_runs_cpu"] for r in rows])),
            "cost_gradient_forward_runs_cpu_max": max(r["cost_gradient_forward_runs_cpu"] for r in rows),
            "sweeps": max(r["sweeps"] for r in rows),
        }


def audit_corpus(corpus: Sequence[AuditCase] = CORPUS, threads: int = 1, method: str = LINEARISED) -> CorpusAudit:
    """Every case of ``corpus``, its gradients by ``method``."""
    return CorpusAudit(tuple(audit_case(c, threads, method) for c in corpus))
