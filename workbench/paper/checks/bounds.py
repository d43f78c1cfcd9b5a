"""Theorem 2 (altitude controller), its proof (33)-(46), and Remark 2 (47)-(49).

Sampled over tracking errors, sliding variables, adaptive estimates and gains;
G is our nts_term (NOTES reading) unless a check is given another.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
from scipy.optimize import minimize_scalar

from workbench.control.primitives import nts_term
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
    decide,
    residual_text,
)
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.sampling import sig
from workbench.paper.checks.sliding import Term, g_printed

Columns = dict[str, np.ndarray]
Beta = Callable[[Columns], np.ndarray]  # virtual control (31) from x1d, x1d', e, l1, c1
N = 20000
DOMAIN_TEXT = (
    "e = ±10^U(-8, 1), e_z2 ~ N(0, 2²), x1d, ẋ1d ~ N(0, 2²), ζ, ρ log-uniform [1e-4, 1], l1, ε, m1, n1 "
    "log-uniform [1e-2, 10], c1 ∈ U(0.05, 0.95), â, a1 ∈ U(0, 5), Z̃2 = a1·U(-1, 1)"
)


def draw(seed: int, n: int = N) -> Columns:
    gen = smp.rng(seed)
    cols = {
        "e": smp.signed_log(gen, n, -8, 1),
        "ez2": gen.normal(0, 2, n),
        "x1d": gen.normal(0, 2, n),
        "x1d_dot": gen.normal(0, 2, n),
        "zeta": smp.log_uniform(gen, n, 1e-4, 1),
        "rho": smp.log_uniform(gen, n, 1e-4, 1),
        "c1": gen.uniform(0.05, 0.95, n),
        "ahat": gen.uniform(0, 5, n),
        "a1": gen.uniform(0, 5, n),
    }
    for k in ("l1", "eps", "m1", "n1"):
        cols[k] = smp.log_uniform(gen, n, 1e-2, 10)
    cols["Z2t"] = cols["a1"] * gen.uniform(-1, 1, n)
    return cols


def g_values(term: Term, e: np.ndarray, zeta: np.ndarray, rho: np.ndarray) -> np.ndarray:
    es, zs, rs = ca.SX.sym("e"), ca.SX.sym("zeta"), ca.SX.sym("rho")
    (g,) = smp.batch(ca.Function("G", [es, zs, rs], [term(es, zs, rs)]), [e, zeta, rho])
    return g[0]


def beta_printed(c: Columns) -> np.ndarray:
    """(31) as printed: β = x1d − l1 sig^c1(e_z1)."""
    return c["x1d"] - c["l1"] * sig(c["e"], c["c1"])


def beta_reading(c: Columns) -> np.ndarray:
    """(31) as NOTES reads it (and as (60) prints its twin): β = ẋ1d − l1 sig^c1(e_z1)."""
    return c["x1d_dot"] - c["l1"] * sig(c["e"], c["c1"])


def _record(
    cid: str,
    eqs: tuple[str, ...],
    claim: str,
    method: str,
    lit: smp.Residual,
    c: Columns,
    seed: int,
    residual: str,
    tol: float,
    cond_r: smp.Residual | None = None,
    condition: str | None = None,
    extra: dict | None = None,
) -> Check:
    verdict, cond = decide(lit.ok(tol), None if cond_r is None else cond_r.ok(tol), condition)
    summary = f"as printed: {lit.count}/{lit.n} samples beyond tolerance (worst scaled {residual_text(lit.worst)})"
    if cond_r is not None:
        summary += f"; under the condition: {cond_r.count}"
    ev = {
        SUMMARY: summary,
        RESIDUAL: residual,
        MAX_RESIDUAL: lit.worst,
        TOLERANCE: tol,
        DOMAIN: DOMAIN_TEXT,
        SAMPLES: lit.n,
        SEED: seed,
        COUNTEREXAMPLE: None if verdict == "holds" else smp.at(c, lit.index),
    }
    if cond_r is not None:
        ev["max_residual_under_condition"] = cond_r.worst
    ev.update(extra or {})
    return Check(cid, eqs, claim, method, verdict, "paper", ev, cond)


def check_34(res: Resources, beta: Beta = beta_printed, reading: Beta = beta_reading, seed: int = 71) -> Check:
    """(33) → (34) with β_f = β: V̇2 = e(e_z2 + β − ẋ1d) ≤ −l1|e|^(c1+1) + e e_z2."""
    c = draw(seed)
    bound = -c["l1"] * np.abs(c["e"]) ** (c["c1"] + 1) + c["e"] * c["ez2"]
    lit, cnd = (smp.inequality(c["e"] * (c["ez2"] + b(c) - c["x1d_dot"]), bound) for b in (beta, reading))
    return _record(
        "theorem2.34",
        ("31", "33", "34", "60", "62"),
        "(33)→(34): with β_f = β of (31), V̇2 = e_z1(e_z2 + β_f − ẋ1d) ≤ −l1|e_z1|^(c1+1) + e_z1 e_z2",
        "sampling",
        lit,
        c,
        seed,
        "V̇2 − (−l1|e|^(c1+1) + e e_z2) (must be ≤ 0)",
        smp.INEQUALITY_RTOL,
        cnd,
        "β = ẋ1d − l1 sig^c1(e_z1) (the derivative of the reference, as (60) prints for the attitude); "
        "with (31) as printed V̇2 carries the sign-indefinite term e_z1(x1d − ẋ1d)",
    )


def check_41_line3(res: Resources, bound_sign: float = 1.0, seed: int = 72) -> Check:
    """(41) lines 1-3: (37) substituted, then −s Z̃2 ≤ |s||Z̃2| (V̇2 bounded by (34)); ``bound_sign`` of that term."""
    c = draw(seed)
    s, e = c["ez2"] + g_values(nts_term, c["e"], c["zeta"], c["rho"]), c["e"]
    ahat_dot = c["m1"] * np.abs(s) - c["n1"] * c["ahat"]
    l1_ = (c["ahat"] - c["a1"]) * ahat_dot / c["m1"]
    l2_ = (c["ahat"] - c["a1"]) * np.abs(s) - c["n1"] / c["m1"] * (c["ahat"] - c["a1"]) * c["ahat"]
    r12 = smp.identity(l1_, l2_)
    sdot = -c["eps"] * sig(s, c["c1"]) - e - c["ahat"] * np.sign(s) - c["Z2t"]
    line2 = s * sdot + l2_
    line3 = -c["eps"] * np.abs(s) ** (c["c1"] + 1) - s * e + bound_sign * np.abs(s) * np.abs(c["Z2t"]) - c["ahat"] * np.abs(s) + l2_
    r23 = smp.inequality(line2, line3)
    worst = r12 if not r12.ok(smp.IDENTITY_RTOL) else r23
    return _record(
        "theorem2.41_line3",
        ("37", "39", "40", "41"),
        "(41) lines 1-3: with (37), (1/m1)(â1−a1)â̇1 = (â1−a1)|s1| − (n1/m1)(â1−a1)â1, and with (40) "
        "s1ṡ1 ≤ −ε|s1|^(c1+1) − s1e_z1 + |s1||Z̃2| − â1|s1|",
        "sampling",
        worst,
        c,
        seed,
        "(37) substitution residual; line 2 − line 3 (must be ≤ 0)",
        smp.IDENTITY_RTOL if worst is r12 else smp.INEQUALITY_RTOL,
        extra={"adaptive_substitution_residual": r12.worst, "line3_violations": r23.count},
    )


def check_41_line4(res: Resources, term: Term = g_printed, reading: Term = nts_term, seed: int = 73) -> Check:
    """(41) line 3 ≤ line 4: e_z1 e_z2 − s1 e_z1 + |s1|(|Z̃2| − a1) ≤ 0 needs e(e_z2 − s1) = −e G(e) ≤ 0."""
    c = draw(seed)
    results = []
    for g in (term, reading):
        s = c["ez2"] + g_values(g, c["e"], c["zeta"], c["rho"])  # (35)
        rest = c["e"] * c["ez2"] - s * c["e"] + np.abs(s) * np.abs(c["Z2t"]) - c["ahat"] * np.abs(s) + (c["ahat"] - c["a1"]) * np.abs(s)
        results.append(smp.inequality(rest, np.zeros(N)))
    return _record(
        "theorem2.41_line4",
        ("35", "41"),
        "(41) line 3 ≤ line 4: the terms e_z1e_z2 − s1e_z1 + |s1||Z̃2| − â1|s1| + (â1−a1)|s1| are ≤ 0 "
        "(given |Z̃2| ≤ a1, the definition of a1)",
        "sampling",
        results[0],
        c,
        seed,
        "e_z1e_z2 − s1e_z1 + |s1||Z̃2| − a1|s1| (must be ≤ 0)",
        smp.INEQUALITY_RTOL,
        results[1],
        "the √(ρ+|atan e|) reading of (35): then e_z1(e_z2 − s1) = −e_z1 G(e_z1) ≤ 0; with (35) as printed "
        "it is −2ζ√ρ e_z1 − |atan e_z1|(1+e_z1²)|e_z1|, positive for small e_z1 < 0. (a1 bounds |Z̃2| only "
        "if Theorem 1 holds — see theorem1.vdot_sign)",
    )


def check_42(res: Resources, ahat_low: float = 0.0, seed: int = 74) -> Check:
    """(41) last line and (42): identity, then ≤ using â1 ≥ 0."""
    c = draw(seed)
    gen = smp.rng(seed + 1)
    c["ahat"] = gen.uniform(ahat_low, 5, N)
    d, k = c["ahat"] - c["a1"], c["n1"] / c["m1"]
    lhs = k * np.abs(d) ** (c["c1"] + 1) - k * d * c["ahat"]
    mid = k * (np.abs(d) ** (c["c1"] + 1) - d**2 - d * c["a1"])
    rhs = k * (np.abs(d) ** (c["c1"] + 1) - np.abs(d) ** 2) + k * c["a1"] ** 2
    ri, rq = smp.identity(lhs, mid), smp.inequality(mid, rhs)
    worst = ri if not ri.ok(smp.IDENTITY_RTOL) else rq
    return _record(
        "theorem2.42",
        ("41", "42"),
        "(42): (n1/m1)|â1−a1|^(c1+1) − (n1/m1)(â1−a1)â1 = (n1/m1)[|â1−a1|^(c1+1) − (â1−a1)² − (â1−a1)a1] "
        "≤ (n1/m1)[|â1−a1|^(c1+1) − |â1−a1|²] + (n1/m1)a1², because â1 ≥ 0",
        "sampling",
        worst,
        c,
        seed,
        "identity residual; middle − right (must be ≤ 0)",
        smp.IDENTITY_RTOL if worst is ri else smp.INEQUALITY_RTOL,
        extra={DOMAIN: DOMAIN_TEXT.replace("â, a1 ∈ U(0, 5)", f"â ∈ U({ahat_low:g}, 5), a1 ∈ U(0, 5)")},
    )


def varsigma(c1: np.ndarray) -> np.ndarray:
    """(43): ς = b^(b/(1−b)) − b^(1/(1−b)), b = (c1+1)/2."""
    b = (c1 + 1) / 2
    return b ** (b / (1 - b)) - b ** (1 / (1 - b))


def check_43(res: Resources, bound: Callable[[np.ndarray], np.ndarray] = varsigma, n: int = 200) -> Check:
    """(43): 0 ≤ x^(c1+1) − x² ≤ ς on [0, 1]; the maximum found numerically (bounded scalar search + grid)."""
    c1 = np.linspace(0.005, 0.995, n)
    grid = np.linspace(0, 1, 20001)
    maxima, minima = np.empty(n), np.empty(n)
    for i, c in enumerate(c1):
        h = grid ** (c + 1) - grid**2
        opt = minimize_scalar(lambda x, c=c: -(x ** (c + 1) - x**2), bounds=(0, 1), method="bounded", options={"xatol": 1e-13})
        maxima[i], minima[i] = max(float(h.max()), -float(opt.fun)), float(h.min())
    r_max = smp.identity(maxima, bound(c1), tol=1e-9)
    r_low = smp.inequality(-minima, np.zeros(n))
    cols = {"c1": c1, "numerical_max": maxima, "varsigma": bound(c1)}
    ok = r_max.ok(1e-9) and r_low.ok(smp.INEQUALITY_RTOL)
    verdict, cond = decide(ok)
    return Check(
        "theorem2.43",
        ("42", "43"),
        "(43): for |â1−a1| ≤ 1, 0 ≤ |â1−a1|^(c1+1) − |â1−a1|² ≤ ς, ς = b^(b/(1−b)) − b^(1/(1−b)), b = (c1+1)/2 (ς is the maximum)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"numerical max of x^(c1+1) − x² on [0,1] vs ς: scaled residual {residual_text(r_max.worst)} over "
            f"{n} values of c1; ς(0.8) = {float(bound(np.array([0.8]))[0]):.6g}",
            RESIDUAL: "max_{x∈[0,1]}(x^(c1+1) − x²) − ς(c1)",
            MAX_RESIDUAL: r_max.worst,
            TOLERANCE: 1e-9,
            DOMAIN: f"c1 ∈ linspace(0.005, 0.995, {n}); x on a 20001-point grid and a bounded scalar search",
            SAMPLES: n,
            SEED: None,
            COUNTEREXAMPLE: None if ok else smp.at(cols, r_max.index),
        },
        cond,
    )


def check_44(res: Resources, exponent: Callable[[np.ndarray], np.ndarray] = lambda c1: c1 + 1, seed: int = 75) -> Check:
    """(44): |â1−a1| > 1 ⇒ |â1−a1|^(c1+1) − |â1−a1|² < 0."""
    gen = smp.rng(seed)
    x, c1 = 1 + smp.log_uniform(gen, N, 1e-9, 1e4), gen.uniform(0.05, 0.95, N)
    r = smp.inequality(x ** exponent(c1) - x**2, np.zeros(N), tol=0.0)
    return _record(
        "theorem2.44",
        ("44",),
        "(44): for |â1−a1| > 1, |â1−a1|^(c1+1) − |â1−a1|² < 0",
        "sampling",
        r,
        {"x": x, "c1": c1},
        seed,
        "x^(c1+1) − x² (must be < 0)",
        0.0,
        extra={DOMAIN: "x = 1 + 10^U(-9, 4), c1 ∈ U(0.05, 0.95)"},
    )


def check_45(res: Resources, constant: Callable[[np.ndarray], np.ndarray] = varsigma, seed: int = 76) -> Check:
    """(42)-(44) ⇒ (45): (n1/m1)|â1−a1|^(c1+1) − (n1/m1)(â1−a1)â1 ≤ (n1/m1)(ς + a1²)."""
    c = draw(seed)
    d, k = c["ahat"] - c["a1"], c["n1"] / c["m1"]
    r = smp.inequality(k * np.abs(d) ** (c["c1"] + 1) - k * d * c["ahat"], k * (constant(c["c1"]) + c["a1"] ** 2))
    return _record(
        "theorem2.45",
        ("42", "43", "44", "45"),
        "(45): (n1/m1)|â1−a1|^(c1+1) − (n1/m1)(â1−a1)â1 ≤ (n1/m1)(ς + a1²) for â1 ≥ 0",
        "sampling",
        r,
        c,
        seed,
        "left − right of (45) (must be ≤ 0)",
        smp.INEQUALITY_RTOL,
    )


def m3_printed(l1: np.ndarray, eps: np.ndarray, n1: np.ndarray, m1: np.ndarray, c1: np.ndarray) -> np.ndarray:
    """(46): M3 = 2^((c1+1)/2) min{l1, ε, n1 m1^((c1−1)/2)}."""
    return 2 ** ((c1 + 1) / 2) * np.minimum(np.minimum(l1, eps), n1 * m1 ** ((c1 - 1) / 2))


def check_46(res: Resources, m3: Callable[..., np.ndarray] = m3_printed, seed: int = 77) -> Check:
    """(46): −l1|e|^(c1+1) − ε|s|^(c1+1) − (n1/m1)|â1−a1|^(c1+1) ≤ −M3 V3^((c1+1)/2)."""
    c = draw(seed)
    s = c["ez2"]  # s1 itself: any real number
    d, b = c["ahat"] - c["a1"], (c["c1"] + 1) / 2
    v3 = 0.5 * c["e"] ** 2 + 0.5 * s**2 + d**2 / (2 * c["m1"])
    lhs = (
        -c["l1"] * np.abs(c["e"]) ** (c["c1"] + 1) - c["eps"] * np.abs(s) ** (c["c1"] + 1) - c["n1"] / c["m1"] * np.abs(d) ** (c["c1"] + 1)
    )
    r = smp.inequality(lhs, -m3(c["l1"], c["eps"], c["n1"], c["m1"], c["c1"]) * v3**b)
    return _record(
        "theorem2.46",
        ("46",),
        "(46): −l1|e_z1|^(c1+1) − ε|s1|^(c1+1) − (n1/m1)|â1−a1|^(c1+1) ≤ −M3 V3^((c1+1)/2), "
        "M3 = 2^((c1+1)/2) min{l1, ε, n1 m1^((c1−1)/2)}, V3 = ½e_z1² + ½s1² + (â1−a1)²/(2m1)",
        "sampling",
        r,
        {**c, "s1": s},
        seed,
        "left − right (must be ≤ 0)",
        smp.INEQUALITY_RTOL,
        extra={"lemma3": "then (8) applies with ν1 = M3, ν2 = n1(ς + a1²)/m1, p = (c1+1)/2 ∈ (½, 1)"},
    )


def check_48(
    res: Resources, term: Term = g_printed, beta: Beta = beta_printed, reading: tuple[Term, Beta] = (nts_term, beta_reading), seed: int = 78
) -> Check:
    """Remark 2 (47)-(48): on s1 = 0 and β_f = β, V̇2 = −l1|e|^(c1+1) − F1|e|, F1 = 2ζ√(ρ+|atan e|)(1+e²) > 0."""
    c = draw(seed)
    f1 = 2 * c["zeta"] * np.sqrt(c["rho"] + np.abs(np.arctan(c["e"]))) * (1 + c["e"] ** 2)
    target = -c["l1"] * np.abs(c["e"]) ** (c["c1"] + 1) - f1 * np.abs(c["e"])
    results = []
    for g, b in ((term, beta), reading):
        ez2 = -g_values(g, c["e"], c["zeta"], c["rho"])  # (47): s1 = 0
        results.append(smp.identity(c["e"] * (ez2 + b(c) - c["x1d_dot"]), target))  # (33) with β_f = β
    return _record(
        "remark2.48",
        ("31", "33", "47", "48"),
        "Remark 2: on s1 = 0 (47) and β_f = β, V̇2 = −l1|e_z1|^(c1+1) − F1|e_z1| with "
        "F1 = 2ζ√(ρ+|atan e_z1|)(1+e_z1²) > 0, so (48) holds (as an equality)",
        "sampling",
        results[0],
        c,
        seed,
        "identity: V̇2 − (−l1|e|^(c1+1) − F1|e|)",
        smp.IDENTITY_RTOL,
        results[1],
        "both NOTES readings: (47) e_z2 = −2ζ√(ρ+|atan e|)(1+e²) sign e and (31) β = ẋ1d − l1 sig^c1(e_z1)",
    )


def check_49(res: Resources, factor: Callable[[np.ndarray], np.ndarray] = lambda c1: 2 ** ((c1 + 1) / 2), seed: int = 79) -> Check:
    """(48) ⇒ (49): −l1|e|^(c1+1) − F1|e| ≤ −2^((c1+1)/2) l1 V2^((c1+1)/2), V2 = ½e²."""
    c = draw(seed)
    f1 = 2 * c["zeta"] * np.sqrt(c["rho"] + np.abs(np.arctan(c["e"]))) * (1 + c["e"] ** 2)
    lhs = -c["l1"] * np.abs(c["e"]) ** (c["c1"] + 1) - f1 * np.abs(c["e"])
    r = smp.inequality(lhs, -factor(c["c1"]) * c["l1"] * (0.5 * c["e"] ** 2) ** ((c["c1"] + 1) / 2))
    return _record(
        "remark2.49",
        ("48", "49"),
        "(49): (48) gives V̇2 ≤ −2^((c1+1)/2) l1 V2^((c1+1)/2); by Lemma 1 e_z1 (not s1, as the remark "
        "says) reaches 0 in finite time on s1 = 0",
        "sampling",
        r,
        c,
        seed,
        "RHS(48) − RHS(49) (must be ≤ 0)",
        smp.INEQUALITY_RTOL,
    )
