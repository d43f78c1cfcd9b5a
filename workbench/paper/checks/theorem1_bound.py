"""Theorem 1, second half: what (22)/(26) guarantee, (28), the sign of V̇1, (29), the residual set, (30)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from workbench.paper.checks import sampling as smp
from workbench.paper.checks.observer import ErrorRhs, eso_error_rhs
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
    point,
)
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.theorem1 import (
    DOMAIN_TEXT,
    PAPER,
    N,
    QMatrix,
    draw,
    lambda_min,
    norm,
    q_printed,
    step_record,
    vdot,
)

M1Form = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]  # (r2, mu, theta1) -> M1


def m1_printed(r2: np.ndarray, mu: np.ndarray, theta1: np.ndarray) -> np.ndarray:
    """(29): M1 = √2 (r2 + μ)(1 − θ1)/θ1."""
    return np.sqrt(2) * (r2 + mu) * (1 - theta1) / theta1


def t_f1(m1: np.ndarray, m2: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """(30): (2/M2) ln((M2 √V1(0) + M1)/M1)."""
    return 2 / m2 * np.log((m2 * np.sqrt(v0) + m1) / m1)


def lemma2_time(nu1: np.ndarray, nu2: np.ndarray, p: np.ndarray | float, v0: np.ndarray) -> np.ndarray:
    """(6): ln((ν1 V0^(1−p) + ν2)/ν2) / (ν1 (1 − p))."""
    return np.log((nu1 * v0 ** (1 - p) + nu2) / nu2) / (nu1 * (1 - p))


def check_gain_condition(res: Resources, q: QMatrix = q_printed, seed: int = 57) -> Check:
    """(22)/(26): does L1² ≥ 4L2 give what (27)-(28) use, Z̃ᵀQZ̃ ≥ λ‖Z̃‖² with λ > 0?"""
    c = draw(seed)
    qm = q(c["L1"], c["L2"])
    sym_min = np.linalg.eigvalsh(0.5 * (qm + np.swapaxes(qm, 1, 2)))[:, 0]
    k = int(np.argmax(sym_min))
    ok = bool(np.all(sym_min > 0))
    verdict, cond = decide(ok)
    # the linear part of (21) is Z̃' = −Q Z̃: Hurwitz for every L1, L2 > 0, with or without (22)
    gen = smp.rng(seed + 1)
    l1, l2 = smp.log_uniform(gen, N, 0.05, 20), smp.log_uniform(gen, N, 1e-3, 100)
    hurwitz = np.linalg.eigvals(-q(l1, l2)).real.max(axis=1) < 0
    pq = q(np.array([PAPER["L1"]]), np.array([PAPER["L2"]]))[0]
    w, v = np.linalg.eigh(0.5 * (pq + pq.T))
    z = v[:, 0]
    return Check(
        "theorem1.gain_condition",
        ("22", "26", "27", "28"),
        "the gain condition (22)/(26) L1² ≥ 4L2 guarantees what the proof uses from Q: Z̃ᵀQZ̃ ≥ λ‖Z̃‖² with λ > 0",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"(Q+Qᵀ)/2 is indefinite at {int(np.sum(sym_min < 0))}/{N} admissible samples (largest λmin "
            f"{sym_min[k]:.3g}; det = −(L2−1)²/4 ≤ 0 always); −Q is Hurwitz for all L1, L2 > 0 regardless of (22)",
            RESIDUAL: "λmin((Q+Qᵀ)/2) (must be > 0)",
            MAX_RESIDUAL: float(-sym_min.max()),
            "largest_lambda_min_sym": float(sym_min[k]),
            "hurwitz_fraction_any_L1_L2": float(hurwitz.mean()),
            "hurwitz_domain": f"{N} pairs L1 log-uniform [0.05, 20], L2 log-uniform [1e-3, 100] (most violate (22))",
            "what_22_gives": "real eigenvalues of Q (both positive); it is neither necessary for the linear error "
            "dynamics to be stable nor sufficient for a decreasing V1 = ½‖Z̃‖²",
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: None
            if ok
            else point({"L1": PAPER["L1"], "L2": PAPER["L2"], "Z1": z[0], "Z2": z[1], "ZtQZ": float(z @ pq @ z), "lambda_min_sym": w[0]}),
        },
        cond,
    )


def check_28(res: Resources, seed: int = 58, half: float = 0.5) -> Check:
    c = draw(seed)
    lam, nz, r2mu = lambda_min(q_printed, c), norm(c), c["r2"] + c["mu"]
    lhs = -lam * nz**2 + r2mu * nz
    rhs = -half * (lam * nz - 2 * r2mu) * nz - half * lam * nz**2
    r = smp.identity(lhs, rhs)
    return step_record(
        "theorem1.28",
        ("28",),
        "(28): −λmin‖Z̃‖² + (r2+μ)‖Z̃‖ = [−½(λmin‖Z̃‖ − 2(r2+μ))]‖Z̃‖ − ½λmin‖Z̃‖²",
        "symbolic",
        r,
        smp.IDENTITY_RTOL,
        c,
        "identity: left − right of (28)",
        seed,
    )


def check_vdot_sign(res: Resources, error_rhs: ErrorRhs = eso_error_rhs, q: QMatrix = q_printed, seed: int = 59) -> Check:
    """Conclusion of (24)-(28) on the true error dynamics: V̇1 ≤ 0 whenever ‖Z̃‖ ≥ 2(r2+μ)/λmin(Q)?"""
    c = draw(seed)
    lam = lambda_min(q, c)
    outside = norm(c) >= 2 * (c["r2"] + c["mu"]) / lam
    v = vdot(c, error_rhs)
    r = smp.inequality(np.where(outside, v, -1.0), np.zeros(N))
    ok = r.ok(smp.INEQUALITY_RTOL)
    # the §4.1 counterexample, by hand: Z̃ = (1, 10), Ż2 = −0.99 μ
    p = {
        **{k: np.array([v_]) for k, v_ in PAPER.items()},
        "Z1": np.array([1.0]),
        "Z2": np.array([10.0]),
        "w": np.array([-0.99 * PAPER["mu"]]),
    }
    vp = float(vdot(p, error_rhs)[0])
    radius = float(2 * (PAPER["r2"] + PAPER["mu"]) / lambda_min(q, p)[0])
    verdict, cond = decide(ok)
    return Check(
        "theorem1.vdot_sign",
        ("21", "24", "27", "28"),
        "from (24)-(28): along the error dynamics (21), V̇1 ≤ 0 whenever ‖Z̃‖ ≥ 2(r2+μ)/λmin(Q)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"V̇1 > 0 at {r.count}/{int(outside.sum())} samples outside the ball; §4.1: Z̃ = (1, 10), "
            f"Ż2 = −0.99μ gives V̇1 = {vp:.6g} > 0 with ‖Z̃‖ = {np.hypot(1, 10):.4g} ≥ {radius:.4g}",
            RESIDUAL: "V̇1 (AD along (21)) at samples with ‖Z̃‖ ≥ 2(r2+μ)/λmin(Q) (must be ≤ 0)",
            MAX_RESIDUAL: r.worst,
            "violations": r.count,
            "outside_samples": int(outside.sum()),
            TOLERANCE: smp.INEQUALITY_RTOL,
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: None
            if ok
            else point(
                {
                    "L1": 1.0,
                    "L2": 0.2,
                    "r1": 2.0,
                    "r2": 0.02,
                    "b1": 0.9,
                    "mu": 0.02,
                    "Z1": 1.0,
                    "Z2": 10.0,
                    "Z2dot": -0.99 * 0.02,
                    "V1dot": vp,
                }
            ),
            "worst_sample": None if ok else smp.at(c, r.index),
            "why": "Z̃ᵀQZ̃ = L1Z̃1² + (L2−1)Z̃1Z̃2 is indefinite, so for |Z̃1| ≪ |Z̃2| the term (1−L2)Z̃1Z̃2 dominates; "
            "V1 = ½‖Z̃‖² is not a Lyapunov function of (21) (the ESO may still converge: see "
            "settling.eso_theorem1)",
        },
        cond,
    )


def _theorem1_scalars(seed: int) -> dict[str, np.ndarray]:
    gen = smp.rng(seed)
    lam, c = smp.log_uniform(gen, N, 1e-3, 10), smp.log_uniform(gen, N, 1e-3, 10)
    theta = gen.uniform(1e-3, 1 - 1e-3, N)
    r0 = 2 * c / (theta * lam) * 10 ** gen.uniform(0, 3, N)  # ‖Z̃‖ where (29) is claimed: ≥ 2(r2+μ)/(θ1 λmin)
    return {"lambda_min": lam, "r2_plus_mu": c, "theta1": theta, "norm": r0}


def check_29(res: Resources, m1: M1Form = m1_printed, seed: int = 60) -> Check:
    """(28) ⇒ (29) for ‖Z̃‖ ≥ 2(r2+μ)/(θ1 λmin): RHS(28) ≤ −M1 V1^½ − M2 V1."""
    s = _theorem1_scalars(seed)
    lam, c, th, nz = s["lambda_min"], s["r2_plus_mu"], s["theta1"], s["norm"]
    v1 = 0.5 * nz**2
    rhs28 = -0.5 * (lam * nz - 2 * c) * nz - 0.5 * lam * nz**2
    rhs29 = -m1(c, np.zeros(N), th) * np.sqrt(v1) - lam * v1
    r = smp.inequality(rhs28, rhs29)
    return step_record(
        "theorem1.29",
        ("28", "29"),
        "(29): if ‖Z̃‖ ≥ 2(r2+μ)/(θ1 λmin), the bound (28) implies V̇1 ≤ −M1 V1^½ − M2 V1 with M1 = √2(r2+μ)(1−θ1)/θ1, M2 = λmin(Q)",
        "sampling",
        r,
        smp.INEQUALITY_RTOL,
        s,
        "RHS(28) − RHS(29) (must be ≤ 0)",
        seed,
        {DOMAIN: "λmin, r2+μ log-uniform [1e-3, 10], θ1 ∈ U(0.001, 0.999), ‖Z̃‖ = 2(r2+μ)/(θ1λmin)·10^U(0,3)"},
    )


def check_residual_set(
    res: Resources, radius_factor: Callable[[np.ndarray], np.ndarray] = lambda th: 1.0 + 0 * th, seed: int = 61
) -> Check:
    """After (29): Z̃ enters {‖Z̃‖ ≤ 2(r2+μ)/λmin} within t_f1 of (30)? Tested on the extremal system of (28)."""
    s = _theorem1_scalars(seed)
    lam, c, th, w0 = s["lambda_min"], s["r2_plus_mu"], s["theta1"], s["norm"]
    m1 = m1_printed(c, np.zeros(N), th)
    bound = t_f1(m1, lam, 0.5 * w0**2)

    def reach(radius: np.ndarray) -> np.ndarray:
        # (28) with equality, V = ½W²: Ẇ = −λW + c, W(t) = c/λ + (W0 − c/λ) e^(−λt)
        return np.log((w0 - c / lam) / (radius - c / lam)) / lam

    stated = reach(2 * c / lam * radius_factor(th))
    with_theta = reach(2 * c / (th * lam))
    lit, cnd = smp.inequality(stated, bound), smp.inequality(with_theta, bound)
    verdict, cond = decide(
        lit.ok(1e-9),
        cnd.ok(1e-9),
        "the set is {‖Z̃‖ ≤ 2(r2+μ)/(θ1 λmin(Q))}, where (29) stops holding — larger by 1/θ1 than "
        "the printed one (and the whole argument still rests on (27), see theorem1.27)",
    )
    return Check(
        "theorem1.residual_set",
        ("28", "29", "30"),
        "from (29) and Lemma 2: Z̃ enters {‖Z̃‖ ≤ 2(r2+μ)/λmin(Q)} within t_f1 of (30)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"on Ẇ = −λW + (r2+μ) (equality in (28)) the printed set is reached after t_f1 at {lit.count}/{N} "
            f"samples; the θ1-set never ({cnd.count})",
            RESIDUAL: "(time to reach the set) − t_f1 (must be ≤ 0), exact solution of the comparison system",
            MAX_RESIDUAL: lit.worst,
            "violations_printed_set": lit.count,
            "violations_theta1_set": cnd.count,
            DOMAIN: "λmin, r2+μ log-uniform [1e-3, 10], θ1 ∈ U(0.001, 0.999), ‖Z̃(0)‖ = 2(r2+μ)/(θ1λmin)·10^U(0,3)",
            SAMPLES: N,
            SEED: seed,
            TOLERANCE: 1e-9,
            COUNTEREXAMPLE: None if verdict == "holds" else smp.at({**s, "t_reach": stated, "t_f1": bound}, lit.index),
        },
        cond,
    )


def check_30(res: Resources, p: float = 0.5, seed: int = 62) -> Check:
    """(30) is Lemma 2's (6) with ν1 = M2, ν2 = M1, p = ½."""
    gen = smp.rng(seed)
    m1, m2, v0 = (smp.log_uniform(gen, N, 1e-4, 1e2) for _ in range(3))
    r = smp.identity(t_f1(m1, m2, v0), lemma2_time(m2, m1, p, v0))
    return step_record(
        "theorem1.30",
        ("6", "29", "30"),
        "(30): (29) and Lemma 2 (6) with ν1 = M2, ν2 = M1, p = ½ give t_f1 ≤ (2/M2) ln((M2√V1(0) + M1)/M1)",
        "symbolic",
        r,
        smp.IDENTITY_RTOL,
        {"M1": m1, "M2": m2, "V0": v0},
        "identity: (30) − (6)",
        seed,
        {DOMAIN: "M1, M2, V1(0) log-uniform [1e-4, 1e2]"},
    )
