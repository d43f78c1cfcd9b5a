"""The readings proposed in docs/paper-readings.md, each confirmed or refuted mechanically.

Verdict of a ``notes.*`` record: ``holds`` = the reading is confirmed (the
printed text fails where the reading holds), ``fails`` = refuted,
``inconclusive`` = the evidence does not force the reading.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from workbench.control.primitives import nts_slope, nts_term
from workbench.model.parameters import scalar
from workbench.model.plant import PLANT_SPECS, PlantParams, PlantState, angular_acceleration, plant_rhs
from workbench.paper.checks import bounds, sliding
from workbench.paper.checks import sampling as smp
from workbench.paper.checks.record import (
    COUNTEREXAMPLE,
    DOMAIN,
    MAX_RESIDUAL,
    RESIDUAL,
    SAMPLES,
    SEED,
    SUMMARY,
    TOLERANCE,
    Check,
    exact,
    point,
    residual_text,
)
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.theorem1 import q_printed
from workbench.paper.checks.theorem1_bound import m1_printed

PAPER_P1, PAPER_P2 = 0.6, 0.2  # §4.1
PAPER_ZETA = 1e-4  # §4.1
PAPER_C1 = 0.8  # §4.1


def _worst(c: Check) -> float:
    return float(c.evidence.get(MAX_RESIDUAL, float("nan")))


def _confirm(cid: str, eqs: tuple[str, ...], claim: str, printed: Check, reading: Check) -> Check:
    """Confirmed if the printed form fails and the reading holds; refuted if the reading fails."""
    if reading.verdict != "holds":
        verdict = "fails"
    elif printed.verdict == "holds":
        verdict = "inconclusive"  # the printed text works too: the reading is not forced
    else:
        verdict = "holds"
    return Check(
        cid,
        eqs,
        claim,
        printed.method,
        verdict,
        "paper",
        {
            SUMMARY: f"as printed: {printed.verdict} (max residual {residual_text(_worst(printed))}); "
            f"reading: {reading.verdict} (max residual {residual_text(_worst(reading))})",
            "printed": {"verdict": printed.verdict, "summary": printed.summary, COUNTEREXAMPLE: printed.evidence.get(COUNTEREXAMPLE)},
            "reading": {"verdict": reading.verdict, "summary": reading.summary},
            DOMAIN: printed.evidence.get(DOMAIN),
            SAMPLES: printed.evidence.get(SAMPLES),
            SEED: printed.evidence.get(SEED),
        },
    )


def check_sqrt_reading(res: Resources, printed: sliding.Term = sliding.g_printed, reading: sliding.Term = nts_term) -> Check:
    return _confirm(
        "notes.sqrt_reading",
        ("11", "15", "17", "35", "38", "51", "63"),
        "NOTES: (11)/(15)/(35)/(51)/(63) print 2ζ√ρ + |atan e|(1+e²) sign e, which is inconsistent with "
        "(17)/(38); the reading 2ζ√(ρ + |atan e|)(1+e²) sign e is consistent",
        sliding.check_f2_closed_form(res, term=printed),
        sliding.check_f2_closed_form(res, term=reading),
    )


def check_beta_reading(res: Resources, printed: bounds.Beta = bounds.beta_printed, reading: bounds.Beta = bounds.beta_reading) -> Check:
    return _confirm(
        "notes.beta_reading",
        ("31", "33", "34", "60"),
        "NOTES: (31) must read β = ẋ1d − l1 sig^c1(e_z1) for (33) → (34), as (60) prints for the attitude",
        bounds.check_34(res, beta=printed, reading=printed),
        bounds.check_34(res, beta=reading, reading=reading),
    )


def check_p2(res: Resources, p1: float = PAPER_P1, p2: float = PAPER_P2) -> Check:
    ok = abs(2 * p1 - 1 - p2) <= 1e-12
    return Check(
        "notes.p2",
        ("32", "61"),
        "NOTES: p2 = 2p1 − 1 (32)/(61); §4.1 prints p1 = 0.6, p2 = 0.2",
        "symbolic",
        "holds" if ok else "fails",
        "paper",
        {
            SUMMARY: f"2·{p1:g} − 1 = {2 * p1 - 1!r} vs printed p2 = {p2:g}",
            RESIDUAL: "2 p1 − 1 − p2",
            MAX_RESIDUAL: abs(2 * p1 - 1 - p2),
            TOLERANCE: 1e-12,
            COUNTEREXAMPLE: None if ok else point({"p1": p1, "p2": p2}),
            "ours": "the workbench derives p2 = 2p1 − 1 and p4 = 2p3 − 1 (never given), see self.controller_states",
        },
    )


Lumped = Callable[[ca.SX, ca.SX, ca.SX, ca.SX], ca.SX]  # (d_att, dJ, yddot, J) -> Z4


def lumped_printed(d_att: ca.SX, dj: ca.SX, yddot: ca.SX, j: ca.SX) -> ca.SX:
    """(50): d̄_j = f3i (d_j − ΔJ_i ÿ_i), f3i = 1/J_i."""
    return (d_att - dj * yddot) / j


def check_eso_states(res: Resources, lumped: Lumped = lumped_printed, seed: int = 121) -> Check:
    """NOTES: Z1 = s_x from measured states, Z2 = d3; Z3 = s_y, Z4 = f3(d_j − ΔJ ÿ): then (19)/(55) hold exactly."""
    xp, u, d = ca.SX.sym("x", 12), ca.SX.sym("u", 4), ca.SX.sym("d", 9)
    names = [s.name for s in PLANT_SPECS]
    psym = ca.SX.sym("pp", len(names))
    pp = PlantParams.from_symbols({n: psym[i] for i, n in enumerate(names)})
    zeta, rho = ca.SX.sym("zeta"), ca.SX.sym("rho")
    st = PlantState.split(xp)
    y1, y2 = ca.vertcat(st.pos[2], st.att), ca.vertcat(st.vel[2], st.rate)
    s = y2 + nts_term(y1, zeta, rho)  # (15)/(51), from measured states
    sdot = ca.mtimes(ca.jacobian(s, xp), plant_rhs(xp, u, pp, d))  # along the true plant (1)
    f2 = y2 * nts_slope(y1, zeta, rho)
    a_alt = f2[0] - pp.g - pp.k_lin[2] / pp.m * y2[0] + ca.cos(st.att[0]) * ca.cos(st.att[1]) / pp.m * u[0]
    yddot = angular_acceleration(st, u[1:4], pp, d)
    a_att = f2[1:] - pp.k_att * pp.xi1 * y2[1:] / pp.J + pp.xi2 / pp.J * u[1:]
    claimed = ca.vertcat(a_alt + d[2], a_att + lumped(d[3:6], d[6:9], yddot, pp.J))  # (19)/(55)
    f = ca.Function("eso_states", [xp, u, d, psym, zeta, rho], [sdot - claimed, sdot])
    gen = smp.rng(seed)
    n = 2000
    cols = [
        gen.uniform(-1.2, 1.2, (12, n)),
        gen.normal(0, 5, (4, n)),
        gen.uniform(-0.5, 0.5, (9, n)),
        np.array([scalar(s_.default) for s_ in PLANT_SPECS])[:, None] * gen.uniform(0.7, 1.3, (len(names), n)),
        smp.log_uniform(gen, n, 1e-3, 1)[None, :],
        smp.log_uniform(gen, n, 1e-3, 1)[None, :],
    ]
    keep = np.all(np.abs(cols[0][[2, 6, 7, 8]]) > 1e-6, axis=0)
    resid, raw = (np.asarray(v)[:, keep] for v in f.map(n)(*cols))
    scaled = np.max(np.abs(resid) / (1 + np.abs(raw)), axis=0)
    k = int(np.argmax(scaled))
    ok = bool(scaled[k] <= smp.IDENTITY_RTOL)
    return Check(
        "notes.eso_states",
        ("15", "19", "50", "51", "55"),
        "NOTES: the ESO variables are Z1 = s_x, Z3i = s_yi computed from measured states, Z2 = d3, "
        "Z4i = f3i(d_j − ΔJ_i ÿ_i); with them (19)/(55) hold exactly along the true plant (1) (where y1 ≠ 0)",
        "ad-vs-closed-form",
        "holds" if ok else "fails",
        "paper",
        {
            SUMMARY: f"max scaled residual {residual_text(scaled[k])} over {int(keep.sum())} random plant points and inputs",
            RESIDUAL: "∂s/∂x · ẋ(plant (1)) − (A + B u + Z), 4 channels",
            MAX_RESIDUAL: float(scaled[k]),
            TOLERANCE: smp.IDENTITY_RTOL,
            SAMPLES: int(keep.sum()),
            SEED: seed,
            DOMAIN: "plant states U(-1.2, 1.2), u ~ N(0, 5²), d1..d6, ΔJ U(-0.5, 0.5), plant parameters ±30 %, "
            "ζ, ρ log-uniform [1e-3, 1]; |z|, |φ|, |θ|, |ψ| > 1e-6",
            COUNTEREXAMPLE: None
            if ok
            else {
                "x": [exact(v) for v in cols[0][:, keep][:, k]],
                "u": [exact(v) for v in cols[1][:, keep][:, k]],
                "d": [exact(v) for v in cols[2][:, keep][:, k]],
            },
        },
    )


def check_strictness(
    res: Resources, condition: Callable[[np.ndarray, np.ndarray], np.ndarray] = lambda l1, l2: l1**2 >= 4 * l2, seed: int = 122
) -> Check:
    """NOTES: (22) uses ≥, (58) uses >. Does the difference matter for (26)'s claim?"""
    gen = smp.rng(seed)
    n = 20000
    l1 = smp.log_uniform(gen, n, 0.05, 20)
    l2 = l1**2 / 4 * np.where(gen.uniform(size=n) < 0.2, 1.0, gen.uniform(0.01, 1.5, n))
    admitted = condition(l1, l2)
    eig = np.linalg.eigvals(q_printed(l1[admitted], l2[admitted]))
    real_pos = (np.abs(eig.imag).max(axis=1) <= 1e-6 * (1 + np.abs(eig).max(axis=1))) & (eig.real.min(axis=1) > 0)
    at_eq = l1**2 == 4 * l2  # exact: scaling by 4 is exact in binary
    qe = q_printed(np.array([2.0]), np.array([1.0]))[0]  # L1 = 2, L2 = 1: L1² = 4L2
    rank = int(np.linalg.matrix_rank(qe - np.eye(2)))
    ok = bool(np.all(real_pos))
    return Check(
        "notes.strictness",
        ("22", "26", "58"),
        "NOTES: (22) uses ≥, (58) uses >; both give (26)'s real positive eigenvalues (at equality a double "
        "eigenvalue L1/2 with one eigenvector), so the difference is immaterial to the eigenvalue claim",
        "sampling",
        "holds" if ok else "fails",
        "paper",
        {
            SUMMARY: f"{int(real_pos.sum())}/{int(admitted.sum())} admitted pairs give real positive eigenvalues "
            f"({int(at_eq[admitted].sum())} at equality); at L1 = 2, L2 = 1: eigenvalue 1 twice, "
            f"rank(Q − I) = {rank} (defective)",
            SAMPLES: int(admitted.sum()),
            SEED: seed,
            DOMAIN: "L1 log-uniform [0.05, 20], L2 = L1²/4·U(0.01, 1.5) (20 % exactly L1²/4), kept where the condition holds",
            "ours": "the workbench enforces ≥ for (22) and > for (58) as printed (self.gain_rules)",
            COUNTEREXAMPLE: None if ok else smp.at({"L1": l1[admitted], "L2": l2[admitted]}, int(np.flatnonzero(~real_pos)[0])),
        },
    )


def check_varsigma(res: Resources, zeta: float = PAPER_ZETA, c1: float = PAPER_C1) -> Check:
    """NOTES: the constant of (42)-(46) is ς = b^(b/(1−b)) − b^(1/(1−b)), not the sliding ζ."""
    b = (c1 + 1) / 2
    x_star = b ** (1 / (2 * (1 - b)))  # the maximiser of x^(c1+1) − x²
    h = x_star ** (c1 + 1) - x_star**2
    vs = float(bounds.varsigma(np.array(c1)))
    with_zeta, with_varsigma = h <= zeta, h <= vs * (1 + 1e-12)
    verdict = "fails" if not with_varsigma else ("inconclusive" if with_zeta else "holds")
    return Check(
        "notes.varsigma",
        ("42", "43", "45", "46"),
        "NOTES: the constant in (43)-(46) is ς (a function of c1), not the sliding coefficient ζ",
        "symbolic",
        verdict,
        "paper",
        {
            SUMMARY: f"max of x^(c1+1) − x² at c1 = {c1:g} is {h:.6g} = ς; with ζ = {zeta:g} the bound "
            f"(43) {'holds' if with_zeta else 'fails'}",
            COUNTEREXAMPLE: None if with_zeta else point({"c1": c1, "x": x_star, "x^(c1+1)-x^2": h, "zeta": zeta}),
            "varsigma": exact(vs),
            DOMAIN: "§4.1 c1 = 0.8, ζ = 1e-4; x* = b^(1/(2(1−b)))",
            SAMPLES: 1,
        },
    )


def check_m1_min(res: Resources, m1: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] = m1_printed) -> Check:
    """NOTES: (29)'s 'min' acts on a single expression: min over θ1 would make M1 → 0 and (30) infinite."""
    th = np.linspace(1e-6, 1 - 1e-6, 100001)
    vals = m1(np.array(0.02), np.array(0.02), th)  # §4.1 r2, assumed μ
    inf_at_edge = bool(vals.min() <= vals.max() * 1e-5 and np.argmin(vals) in (0, th.size - 1))
    verdict = "holds" if inf_at_edge else "fails"
    return Check(
        "notes.m1_min",
        ("29", "30"),
        "NOTES: M1 = min √2(r2+μ)(1−θ1)/θ1 is a single expression ('min' is vacuous); a minimum over "
        "θ1 ∈ (0, 1) would be 0 (θ1 → 1), which makes t_f1 of (30) infinite",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"over θ1 ∈ (0, 1): M1 ranges {vals.min():.3g} … {vals.max():.3g}, infimum 0 at θ1 → 1",
            DOMAIN: "θ1 on 100001 points of [1e-6, 1 − 1e-6]; r2 = 0.02 (§4.1), μ = 0.02 (assumed)",
            SAMPLES: int(th.size),
            COUNTEREXAMPLE: None,
        },
    )


def check_lemma_vdot(res: Resources, lhs: Callable[[np.ndarray], np.ndarray] = lambda v: v, seed: int = 123) -> Check:
    """NOTES: the left-hand sides of (5), (7) are V̇: read with V, (5) has no positive solution V."""
    gen = smp.rng(seed)
    n = 20000
    v, nu1, nu2, p = (
        smp.log_uniform(gen, n, 1e-6, 1e6),
        smp.log_uniform(gen, n, 1e-3, 1e3),
        smp.log_uniform(gen, n, 1e-3, 1e3),
        gen.uniform(0.01, 0.99, n),
    )
    satisfied = lhs(v) <= -nu1 * v - nu2 * v**p  # (5) as printed, with V on the left
    verdict = "holds" if not satisfied.any() else "fails"
    return Check(
        "notes.lemma_vdot",
        ("3", "5", "7"),
        "NOTES: in Lemmas 2 and 3 the left-hand side is V̇ — read as V, (5) V ≤ −ν1V − ν2V^p has no "
        "positive definite solution; (6) is the settling time of the V̇ reading (settling.lemma2)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"(5) with V on the left holds at {int(satisfied.sum())}/{n} points V > 0",
            DOMAIN: "V, ν1, ν2 log-uniform [1e-6, 1e6]/[1e-3, 1e3], p ∈ U(0.01, 0.99)",
            SAMPLES: n,
            SEED: seed,
            COUNTEREXAMPLE: None,
        },
    )
