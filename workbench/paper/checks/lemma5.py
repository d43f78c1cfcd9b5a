"""Lemma 4 (10) and Lemma 5 with its proof (11)-(12): V_s = |atan δ|^ϱ1 along the sliding motion s = 0, δ̇ = −G(δ)."""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np
from scipy.integrate import quad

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
from workbench.paper.checks.sliding import Term, g_printed

# The first line of (12) as a function of (|atan δ|, ζ, ρ, ϱ1).
Line = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], np.ndarray]
N = smp.DEFAULT_SAMPLES
RHO1_RANGE = (0.2, 5.0)  # ϱ1 is never restricted in the paper; Lemma 1 needs 1 − 1/ϱ1 ∈ (0, 1)
DOMAIN_TEXT = f"δ = ±10^U(-6, 1.5), ζ log-uniform [1e-4, 2], ρ log-uniform [1e-6, 1], ϱ1 ∈ U{RHO1_RANGE}"


def line1_printed(a: np.ndarray, zeta: np.ndarray, rho: np.ndarray, rho1: np.ndarray) -> np.ndarray:
    """(12), first line, as printed: ϱ1|atan δ|^(ϱ1−1) (−2ζ√ρ + |atan δ|)."""
    return rho1 * a ** (rho1 - 1) * (-2 * zeta * np.sqrt(rho) + a)


def line1_reading(a: np.ndarray, zeta: np.ndarray, rho: np.ndarray, rho1: np.ndarray) -> np.ndarray:
    """(12), first line, with the NOTES reading of (11): ϱ1|atan δ|^(ϱ1−1) (−2ζ√(ρ + |atan δ|))."""
    return rho1 * a ** (rho1 - 1) * (-2 * zeta * np.sqrt(rho + a))


def line2(a: np.ndarray, zeta: np.ndarray, rho: np.ndarray, rho1: np.ndarray) -> np.ndarray:
    """(12), second line: −2ζϱ1√ρ |atan δ|^(ϱ1−1)."""
    return -2 * zeta * rho1 * np.sqrt(rho) * a ** (rho1 - 1)


def _draw(seed: int) -> dict[str, np.ndarray]:
    gen = smp.rng(seed)
    return {
        "delta": smp.signed_log(gen, N, -6, 1.5),
        "zeta": smp.log_uniform(gen, N, 1e-4, 2),
        "rho": smp.log_uniform(gen, N, 1e-6, 1),
        "rho1": gen.uniform(*RHO1_RANGE, N),
    }


def _vdot_along_sliding(term: Term) -> ca.Function:
    """d/dt |atan δ|^ϱ1 along s = δ̇ + G(δ) = 0, by AD."""
    d, z, r, q = (ca.SX.sym(n) for n in ("delta", "zeta", "rho", "rho1"))
    v = ca.fabs(ca.atan(d)) ** q
    return ca.Function("vdot", [d, z, r, q], [ca.jacobian(v, d) * (-term(d, z, r))])


def check_derivative(
    res: Resources,
    printed: tuple[Term, Line] = (g_printed, line1_printed),
    reading: tuple[Term, Line] = (nts_term, line1_reading),
    seed: int = 31,
) -> Check:
    """First line of (12): V̇_s along s = 0 of (11), AD against the printed expression."""
    d = _draw(seed)
    a = np.abs(np.arctan(d["delta"]))
    results = []
    for term, line in (printed, reading):
        (vdot,) = smp.batch(_vdot_along_sliding(term), [d["delta"], d["zeta"], d["rho"], d["rho1"]])
        results.append(smp.identity(vdot[0], line(a, d["zeta"], d["rho"], d["rho1"])))
    lit, cond_r = results
    verdict, cond = decide(
        lit.ok(smp.IDENTITY_RTOL),
        cond_r.ok(smp.IDENTITY_RTOL),
        "the root of (11) covers ρ + |atan δ| (NOTES reading): s = δ̇ + 2ζ√(ρ+|atan δ|)(1+δ²) sign δ "
        "and line 1 = ϱ1|atan δ|^(ϱ1−1)(−2ζ√(ρ+|atan δ|))",
    )
    return Check(
        "lemma5.derivative",
        ("11", "12"),
        "first line of (12): along s = 0, V̇_s = ϱ1|atan δ|^(ϱ1−1)(−2ζ√ρ + |atan δ|) for V_s = |atan δ|^ϱ1",
        "ad-vs-closed-form",
        verdict,
        "paper",
        {
            SUMMARY: f"as printed: residual {residual_text(lit.worst)}; with the √(ρ+|atan δ|) reading: {residual_text(cond_r.worst)}",
            RESIDUAL: "∂|atan δ|^ϱ1/∂δ · (−G(δ)) − line 1 of (12)",
            MAX_RESIDUAL: lit.worst,
            "max_residual_reading": cond_r.worst,
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at(d, lit.index),
        },
        cond,
    )


def check_inequality(res: Resources, line1: Line = line1_printed, reading: Line = line1_reading, seed: int = 32) -> Check:
    """Second line of (12): line 1 ≤ −2ζϱ1√ρ|atan δ|^(ϱ1−1) for every δ ≠ 0 (the sign of the |atan| term)."""
    d = _draw(seed)
    a = np.abs(np.arctan(d["delta"]))
    args = (a, d["zeta"], d["rho"], d["rho1"])
    lit, cond_r = (smp.inequality(line(*args), line2(*args)) for line in (line1, reading))
    verdict, cond = decide(
        lit.ok(smp.INEQUALITY_RTOL),
        cond_r.ok(smp.INEQUALITY_RTOL),
        "the √(ρ + |atan δ|) reading of (11): then line 1 ≤ line 2 because √(ρ+|atan δ|) ≥ √ρ; as "
        "printed, +|atan δ| enters with a positive sign: line 1 − line 2 = ϱ1|atan δ|^ϱ1 > 0 "
        "for every δ ≠ 0",
    )
    return Check(
        "lemma5.inequality",
        ("12",),
        "(12): ϱ1|atan δ|^(ϱ1−1)(−2ζ√ρ + |atan δ|) ≤ −2ζϱ1√ρ|atan δ|^(ϱ1−1)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"as printed: {lit.count}/{N} samples violate it (worst {residual_text(lit.worst)}); reading: "
            f"{cond_r.count} violations",
            RESIDUAL: "line 1 − line 2 of (12) (must be ≤ 0)",
            MAX_RESIDUAL: lit.worst,
            "violations_printed": lit.count,
            "violations_reading": cond_r.count,
            TOLERANCE: smp.INEQUALITY_RTOL,
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at(d, lit.index),
        },
        cond,
    )


def t4_printed(rho1: np.ndarray, m: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """Lemma 5: t4 ≤ (ϱ1/M)|V_s(0)|^(1/ϱ1)."""
    return rho1 / m * v0 ** (1 / rho1)


def lemma1_time(nu: np.ndarray, p: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """(4): V0^(1−p) / (ν(1−p))."""
    return v0 ** (1 - p) / (nu * (1 - p))


def check_lemma1_step(res: Resources, t4: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] = t4_printed, seed: int = 33) -> Check:
    """Third line of (12) and t4: −M|atan δ|^(ϱ1−1) = −M V_s^(1−1/ϱ1); Lemma 1 with p = 1 − 1/ϱ1 gives t4."""
    d = _draw(seed)
    a = np.abs(np.arctan(d["delta"]))
    m = 2 * d["zeta"] * d["rho1"] * np.sqrt(d["rho"])
    vs = a ** d["rho1"]
    r3 = smp.identity(-m * a ** (d["rho1"] - 1), -m * vs ** (1 - 1 / d["rho1"]))
    p = 1 - 1 / d["rho1"]
    rt = smp.identity(t4(d["rho1"], m, vs), lemma1_time(m, p, vs))
    in_lemma1 = (p > 0) & (p < 1)
    algebra = r3.ok(smp.IDENTITY_RTOL) and rt.ok(smp.IDENTITY_RTOL)
    verdict, cond = decide(
        algebra and bool(np.all(in_lemma1)),
        algebra,
        "ϱ1 > 1 (Lemma 1 needs 0 < p = 1 − 1/ϱ1 < 1; the paper never restricts ϱ1). The formula "
        "for t4 itself is the exact settling time of V̇ = −M V^p for any p < 1",
    )
    k = int(np.flatnonzero(~in_lemma1)[0]) if np.any(~in_lemma1) else r3.index
    return Check(
        "lemma5.lemma1_step",
        ("4", "12"),
        "(12) line 3: −2ζϱ1√ρ|atan δ|^(ϱ1−1) = −M V_s^(1−1/ϱ1), M = 2ζϱ1√ρ, and Lemma 1 gives t4 ≤ (ϱ1/M)|V_s(0)|^(1/ϱ1)",
        "symbolic",
        verdict,
        "paper",
        {
            SUMMARY: f"line 3 residual {residual_text(r3.worst)}, t4 vs (4) residual {residual_text(rt.worst)}; "
            f"{int(np.sum(~in_lemma1))}/{N} samples have ϱ1 ≤ 1 (p ≤ 0, outside Lemma 1)",
            RESIDUAL: "line 3 − line 2; t4 − V0^(1−p)/(M(1−p)) with p = 1 − 1/ϱ1",
            MAX_RESIDUAL: max(r3.worst, rt.worst),
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: smp.at(d, k) if verdict != "holds" else None,
        },
        cond,
    )


def check_lemma4_fixed_time(
    res: Resources, bound: Callable[[np.ndarray], np.ndarray] = lambda zeta: np.sqrt(np.pi / 2) / zeta, seed: int = 34
) -> Check:
    """Lemma 4: on s = 0 of (10), δ1 reaches 0 within a time bounded independently of δ1(0) (fixed time).

    The exact time is ∫_0^|δ0| dδ / (2ζ√(atan δ)(1+δ²)), by quadrature; the check compares it with a bound that
    does not depend on δ0 (default √(π/2)/ζ, the limit δ0 → ∞).
    """
    gen = smp.rng(seed)
    n = 60
    d0, zeta = 10 ** gen.uniform(-6, 8, n), smp.log_uniform(gen, n, 1e-4, 10)

    def time(x: float, z: float) -> float:
        # [0, min(x, 1)]: the 1/√δ end point by the algebraic weight; [1, x]: in u = ln δ (smooth, decaying)
        head = quad(
            lambda d: np.sqrt(d / np.arctan(d)) / (2 * z * (1 + d * d)) if d > 0 else 1 / (2 * z),
            0,
            min(x, 1.0),
            weight="alg",
            wvar=(-0.5, 0.0),
            epsrel=1e-12,
        )[0]

        def in_log(u: float) -> float:
            return np.exp(u) / (2 * z * np.sqrt(np.arctan(np.exp(u))) * (1 + np.exp(2 * u)))

        tail = 0.0 if x <= 1 else quad(in_log, 0, np.log(x), epsrel=1e-12, limit=400)[0]
        return head + tail

    t = np.array([time(x, z) for x, z in zip(d0, zeta)])
    r = smp.inequality(t, bound(zeta), tol=1e-8)
    verdict, cond = decide(r.ok(1e-8))
    return Check(
        "lemma4.fixed_time",
        ("9", "10"),
        "Lemma 4: on s = 0 of (10), δ1 reaches 0 in a time bounded independently of δ1(0) (fixed time)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"exact time / (√(π/2)/ζ) ≤ {float(np.max(t / (np.sqrt(np.pi / 2) / zeta))):.6f} for δ0 up to "
            f"{d0.max():.3g}; (11) gives (√(ρ+|atan δ0|) − √ρ)/ζ likewise",
            RESIDUAL: "∫_0^|δ0| dδ/(2ζ√(atan δ)(1+δ²)) − bound (must be ≤ 0)",
            MAX_RESIDUAL: r.worst,
            TOLERANCE: 1e-8,
            DOMAIN: "δ0 = 10^U(-6, 8), ζ log-uniform [1e-4, 10]",
            SAMPLES: n,
            SEED: seed,
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at({"delta0": d0, "zeta": zeta, "time": t}, r.index),
        },
        cond,
    )
