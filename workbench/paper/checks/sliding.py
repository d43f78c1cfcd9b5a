"""The nonsingular terminal sliding term G(e) of (11), (15), (35), (51), (63) and its derivatives.

G is our :func:`~workbench.control.primitives.nts_term` (the NOTES reading
``2ζ√(ρ + |atan e|)(1 + e²) sign e``); its slope is taken by CasADi AD along the
motion (chain rule), never typed in, and compared with the printed closed forms.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from workbench.control.primitives import nts_slope, nts_term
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
    exact,
    point,
    residual_text,
)
from workbench.paper.checks.resources import Resources

Term = Callable[[ca.SX, ca.SX, ca.SX], ca.SX]  # G(e, zeta, rho)
ClosedForm = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]  # f2(e, edot, zeta, rho)

PAPER_ZETA = 1e-4  # §4.1
PAPER_RHO = 1e-4  # §4.1
N = smp.DEFAULT_SAMPLES
TINY = 1e-300  # |e| for one-sided limits at e = 0 (atan(TINY) = TINY, rho + TINY = rho in double)


def f2_printed(e: np.ndarray, edot: np.ndarray, zeta: np.ndarray, rho: np.ndarray) -> np.ndarray:
    """(17) = (38) = (53) = (66) as printed: two branches and 0 at e = 0."""
    e, edot, zeta, rho = np.broadcast_arrays(*(np.asarray(v, float) for v in (e, edot, zeta, rho)))
    a = np.arctan(e)
    neg = zeta * edot * (1 + 4 * e * (a - rho)) / np.sqrt(np.where(e < 0, rho - a, 1.0))
    pos = zeta * edot * (1 + 4 * e * (a + rho)) / np.sqrt(np.where(e > 0, rho + a, 1.0))
    return np.where(e < 0, neg, np.where(e > 0, pos, 0.0))


def g_printed(e: ca.SX, zeta: ca.SX, rho: ca.SX) -> ca.SX:
    """(11)/(15)/(35) literally as extracted: 2ζ√ρ + |atan e|(1 + e²) sign e."""
    return 2 * zeta * ca.sqrt(rho) + ca.fabs(ca.atan(e)) * (1 + e**2) * ca.sign(e)


def g_lemma4(e: ca.SX, zeta: ca.SX, rho: ca.SX) -> ca.SX:
    """(10) of Lemma 4: 2ζ√|atan e|(1 + e²) sign e (no ρ)."""
    return 2 * zeta * ca.sqrt(ca.fabs(ca.atan(e))) * (1 + e**2) * ca.sign(e)


def _draw(seed: int, n: int) -> dict[str, np.ndarray]:
    gen = smp.rng(seed)
    return {
        "e": smp.signed_log(gen, n, -8, 1),
        "edot": gen.normal(0, 2, n),
        "zeta": smp.log_uniform(gen, n, 1e-4, 2),
        "rho": smp.log_uniform(gen, n, 1e-6, 1),
        "t": gen.uniform(0, 30, n),
        "A": gen.uniform(-2, 2, n),
        "w": gen.uniform(0.05, 2, n),
        "B": gen.uniform(-2, 2, n),
    }


DRAW_DOMAIN = "e = ±10^U(-8, 1) (both signs, never 0), ė ~ N(0, 2²), ζ log-uniform [1e-4, 2], ρ log-uniform [1e-6, 1]"


def check_f2_closed_form(res: Resources, closed_form: ClosedForm = f2_printed, term: Term = nts_term, seed: int = 17) -> Check:
    x1, x2, a, z, r = (ca.SX.sym(n) for n in ("x1", "x2", "x2dot", "zeta", "rho"))
    s = x2 + term(x1, z, r)  # (15)/(51)
    sdot = ca.mtimes(ca.jacobian(s, ca.vertcat(x1, x2)), ca.vertcat(x2, a))  # chain rule, (14): x1' = x2
    f2_ad = ca.Function("f2_ad", [x1, x2, a, z, r], [sdot - a])
    d = _draw(seed, N)
    (ad,) = smp.batch(f2_ad, [d["e"], d["edot"], np.zeros(N), d["zeta"], d["rho"]])
    closed = closed_form(d["e"], d["edot"], d["zeta"], d["rho"])
    r_ = smp.identity(ad[0], closed)
    verdict, cond = decide(r_.ok(smp.IDENTITY_RTOL))
    cols = {"x1": d["e"], "x2": d["edot"], "zeta": d["zeta"], "rho": d["rho"]}
    return Check(
        "sliding.f2_closed_form",
        ("15", "16", "17", "51", "52", "53"),
        "f2 of (17)/(53) is ṡ − ẋ2 for s = x2 + G(x1): x2 · dG/dx1 with G = 2ζ√(ρ+|atan x1|)(1+x1²) sign x1, for x1 ≠ 0",
        "ad-vs-closed-form",
        verdict,
        "paper",
        {
            SUMMARY: f"max scaled residual {residual_text(r_.worst)} over {N} samples (x1 ≠ 0, both branches)",
            RESIDUAL: f"(d/dt s via CasADi chain rule) − ẋ2 − f2_(17), G(x1) = {smp.expression_text(term(x1, z, r))}",
            MAX_RESIDUAL: r_.worst,
            "max_abs_residual": abs(r_.raw),
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: DRAW_DOMAIN.replace("e =", "x1 =").replace("ė", "x2"),
            SAMPLES: N,
            SEED: seed,
            "branches": {"x1 < 0": int(np.sum(d["e"] < 0)), "x1 > 0": int(np.sum(d["e"] > 0))},
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at(cols, r_.index),
        },
        cond,
    )


def check_f2prime_closed_form(res: Resources, closed_form: ClosedForm = f2_printed, term: Term = nts_term, seed: int = 18) -> Check:
    """(38)/(66): d/dt G(x1 − x1d(t)) along x1' = x2 equals f2'(e, ė) with ė = x2 − ẋ1d."""
    x1, x2, t, z, r, A, w, B = (ca.SX.sym(n) for n in ("x1", "x2", "t", "zeta", "rho", "A", "w", "B"))
    ref = A * ca.sin(w * t) + B
    g = term(x1 - ref, z, r)
    gdot = ca.jacobian(g, x1) * x2 + ca.jacobian(g, t)
    f = ca.Function("f2p_ad", [x1, x2, t, z, r, A, w, B], [gdot, ca.jacobian(ref, t)])
    d = _draw(seed, N)
    x1v = d["e"] + d["A"] * np.sin(d["w"] * d["t"]) + d["B"]
    e_back = x1v - (d["A"] * np.sin(d["w"] * d["t"]) + d["B"])  # round-off of the shift, used for the closed form
    ad, refdot = smp.batch(f, [x1v, d["edot"], d["t"], d["zeta"], d["rho"], d["A"], d["w"], d["B"]])
    nonzero = e_back != 0
    closed = closed_form(e_back, d["edot"] - refdot[0], d["zeta"], d["rho"])
    r_ = smp.identity(ad[0][nonzero], closed[nonzero])
    verdict, cond = decide(r_.ok(smp.IDENTITY_RTOL))
    cols = {
        k: v[nonzero]
        for k, v in {
            "x1": x1v,
            "x2": d["edot"],
            "t": d["t"],
            "zeta": d["zeta"],
            "rho": d["rho"],
            "A": d["A"],
            "w": d["w"],
            "B": d["B"],
        }.items()
    }
    return Check(
        "sliding.f2prime_closed_form",
        ("35", "38", "63", "66"),
        "f2' of (38)/(66) is d/dt G(e) along the motion, e = x1 − x1d(t), ė = x2 − ẋ1d: ė · dG/de, for e ≠ 0",
        "ad-vs-closed-form",
        verdict,
        "paper",
        {
            SUMMARY: f"max scaled residual {residual_text(r_.worst)} over {int(nonzero.sum())} samples, x1d = A sin(ωt) + B",
            RESIDUAL: "∂G(x1 − x1d(t))/∂x1 · x2 + ∂G/∂t − f2'_(38)(e, x2 − ẋ1d)",
            MAX_RESIDUAL: r_.worst,
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: DRAW_DOMAIN + "; t ∈ [0, 30], A, B ∈ [-2, 2], ω ∈ [0.05, 2]",
            SAMPLES: int(nonzero.sum()),
            SEED: seed,
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at(cols, r_.index),
        },
        cond,
    )


def _g_and_slope(term: Term) -> ca.Function:
    e, z, r = ca.SX.sym("e"), ca.SX.sym("zeta"), ca.SX.sym("rho")
    g = term(e, z, r)
    return ca.Function("g", [e, z, r], [g, ca.jacobian(g, e)])


def _zeta_rho_grid(seed: int, n: int = 200) -> tuple[np.ndarray, np.ndarray]:
    gen = smp.rng(seed)
    zeta = np.concatenate([[PAPER_ZETA], smp.log_uniform(gen, n, 1e-4, 2)])
    rho = np.concatenate([[PAPER_RHO], smp.log_uniform(gen, n, 1e-8, 1)])
    return zeta, rho


def check_g_jump(res: Resources, term: Term = nts_term, f2_at_zero: float = 0.0, seed: int = 19) -> Check:
    """At e = 0: is G continuous, and is the printed f2(0) = 0 the limit of f2 from either side?"""
    zeta, rho = _zeta_rho_grid(seed)
    f = _g_and_slope(term)
    (gp, sp), (gm, sm) = (smp.batch(f, [np.full(zeta.size, v), zeta, rho]) for v in (TINY, -TINY))
    jump = gp[0] - gm[0]
    limits = np.concatenate([sp[0], sm[0]])  # one-sided limits of f2/ẋ (slope of G at 0±)
    continuous = smp.identity(gp[0], gm[0]).ok(smp.IDENTITY_RTOL)
    limit_ok = bool(np.all(np.abs(limits - f2_at_zero) <= smp.IDENTITY_RTOL * (1 + np.abs(limits))))
    bounded = bool(np.all(np.isfinite(limits)))
    verdict, cond = decide(
        continuous and limit_ok,
        bounded,
        "e ≠ 0: at e = 0, G jumps by 4ζ√ρ (sign(0) = 0), so ṡ = ẋ2 + f2 holds only where e ≠ 0; "
        "the printed f2(0) = 0 is neither one-sided limit ζẋ/√ρ. 'Nonsingular' means a bounded "
        "derivative, not continuity",
    )
    paper_jump = float(jump[0])
    return Check(
        "sliding.g_at_zero",
        ("11", "15", "17", "35", "38"),
        "at e = 0 the sliding variable is continuous and f2(0) = 0 (printed branch) is its derivative term, "
        "so ṡ = ẋ2 + f2 holds across e = 0",
        "symbolic",
        verdict,
        "paper",
        {
            SUMMARY: f"G(0+) − G(0−) = {paper_jump:.6g} = 4ζ√ρ at §4.1 gains; one-sided f2/ẋ = {float(sp[0][0]):.6g} "
            f"= ζ/√ρ vs printed {f2_at_zero:g}",
            "jump_paper_gains": exact(paper_jump),
            "four_zeta_sqrt_rho": exact(4 * PAPER_ZETA * np.sqrt(PAPER_RHO)),
            "max_jump_minus_4zeta_sqrt_rho": float(np.max(np.abs(jump - 4 * zeta * np.sqrt(rho)))),
            "one_sided_slope_paper_gains": {
                "0+": exact(sp[0][0]),
                "0-": exact(sm[0][0]),
                "zeta/sqrt(rho)": exact(PAPER_ZETA / np.sqrt(PAPER_RHO)),
            },
            DOMAIN: f"e = ±{TINY:g}; (ζ, ρ) = §4.1 (1e-4, 1e-4) and {zeta.size - 1} log-uniform in [1e-4, 2]×[1e-8, 1]",
            SAMPLES: int(zeta.size),
            SEED: seed,
            COUNTEREXAMPLE: None
            if verdict == "holds"
            else point(
                {"e_plus": TINY, "e_minus": -TINY, "zeta": PAPER_ZETA, "rho": PAPER_RHO, "G(e_plus)": gp[0][0], "G(e_minus)": gm[0][0]}
            ),
        },
        cond,
    )


def check_nonsingular(res: Resources, term: Term = nts_term, rho: tuple[float, ...] | None = None, seed: int = 20) -> Check:
    """(11) 'nonsingular': |dG/de| stays bounded as e → 0 (limit ζ/√ρ); with ρ = 0 ((10) of Lemma 4) it does not."""
    zeta, rho_v = _zeta_rho_grid(seed) if rho is None else (np.full(len(rho), PAPER_ZETA), np.asarray(rho, float))
    f = _g_and_slope(term)
    exps = np.arange(1, 301, 1.0)
    es = np.concatenate([10.0**-exps, -(10.0**-exps)])
    worst_gap, worst_k, sup = -1.0, 0, 0.0
    for k in range(zeta.size):
        _, slope = smp.batch(f, [es, np.full(es.size, zeta[k]), np.full(es.size, rho_v[k])])
        mag = np.abs(slope[0])
        # a finite limit as e -> 0±: the slopes at |e| = 1e-200 and 1e-300 agree (each side)
        pairs = [(mag[199], mag[299]), (mag[499], mag[599])]
        gap = max(abs(a - b) / (1 + a) for a, b in pairs) if np.all(np.isfinite(mag)) else np.inf
        sup = max(sup, float(np.max(mag)) / (zeta[k] / np.sqrt(rho_v[k])) if rho_v[k] > 0 else np.inf)
        if gap > worst_gap:
            worst_gap, worst_k = gap, k
    ok = bool(worst_gap <= smp.IDENTITY_RTOL)
    verdict, cond = decide(ok)
    return Check(
        "sliding.nonsingular",
        ("10", "11", "15", "17"),
        "the sliding term of (11) has a bounded slope near e = 0 (f2 of (17) is nonsingular); its limit is ζ/√ρ",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"dG/de has a finite limit at 0± (largest change from |e| = 1e-200 to 1e-300: {residual_text(worst_gap)}); "
            f"sup |dG/de| / (ζ/√ρ) over 0 < |e| ≤ 0.1 = {sup:.4g}",
            MAX_RESIDUAL: worst_gap,
            TOLERANCE: smp.IDENTITY_RTOL,
            "sup_slope_over_zeta_by_sqrt_rho": sup,
            DOMAIN: "|e| = 10^-k, k = 1..300, both signs; (ζ, ρ) = §4.1 and log-uniform [1e-4, 2]×[1e-8, 1]"
            if rho is None
            else f"|e| = 10^-k, k = 1..300; ζ = {PAPER_ZETA:g}, ρ ∈ {list(rho)}",
            SAMPLES: int(zeta.size * 600),
            SEED: seed,
            "lemma4_note": "with ρ = 0 ((10) of Lemma 4) the slope grows like ζ/√|e|: singular",
            COUNTEREXAMPLE: None if ok else point({"zeta": zeta[worst_k], "rho": rho_v[worst_k], "e": 1e-300}),
        },
        cond,
    )


def check_slope_self(
    res: Resources, slope: Callable[[ca.SX, ca.SX, ca.SX], ca.SX] = nts_slope, closed_form: ClosedForm = f2_printed, seed: int = 21
) -> Check:
    e, z, r = ca.SX.sym("e"), ca.SX.sym("zeta"), ca.SX.sym("rho")
    f = ca.Function("slope", [e, z, r], [slope(e, z, r), ca.jacobian(nts_term(e, z, r), e)])
    d = _draw(seed, N)
    es = np.concatenate([d["e"], [0.0]])
    zs, rs = np.concatenate([d["zeta"], [PAPER_ZETA]]), np.concatenate([d["rho"], [PAPER_RHO]])
    ours, ad = smp.batch(f, [es, zs, rs])
    closed = closed_form(es, np.ones(es.size), zs, rs)
    r1, r2 = smp.identity(ours[0], closed), smp.identity(ours[0], ad[0])
    verdict, cond = decide(r1.ok(smp.IDENTITY_RTOL) and r2.ok(smp.IDENTITY_RTOL))
    worst = r1 if r1.worst >= r2.worst else r2
    return Check(
        "self.nts_slope",
        ("17", "38", "53", "66"),
        "our nts_slope (used for f2 and f2' in the compiled controller) equals AD of nts_term and the printed "
        "closed form (17), including the value 0 at e = 0",
        "ad-vs-closed-form",
        verdict,
        "self",
        {
            SUMMARY: f"vs closed form {residual_text(r1.worst)}, vs jacobian {residual_text(r2.worst)} ({es.size} samples incl. e = 0)",
            MAX_RESIDUAL: max(r1.worst, r2.worst),
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: DRAW_DOMAIN + "; plus e = 0",
            SAMPLES: int(es.size),
            SEED: seed,
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at({"e": es, "zeta": zs, "rho": rs}, worst.index),
        },
        cond,
    )
