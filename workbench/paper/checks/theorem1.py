"""Theorem 1 (altitude ESO), its proof step by step: (22)-(30).

Each check asks whether one line follows from the previous one for all states
and admissible gains, sampling Z̃1, Z̃2, Ż2 (|Ż2| < μ) and the gains.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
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
    exact,
    point,
    residual_text,
)
from workbench.paper.checks.resources import Resources

QMatrix = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (L1, L2) -> (n, 2, 2)
Columns = dict[str, np.ndarray]
N = 20000
# §4.1 ESO gains (20); μ is never given: the §4.1 d3 = 0.1 cos(0.2 t) has max |ḋ3| = 0.1 · 0.2.
PAPER = {"r1": 2.0, "r2": 0.02, "b1": 0.9, "L1": 1.0, "L2": 0.2, "mu": 0.1 * 0.2}
DOMAIN_TEXT = (
    "first sample = §4.1 gains (μ = 0.02 assumed); then Z̃1, Z̃2 = ±10^U(-4, 3), Ż2 = μ·U(-1, 1), "
    "L1 log-uniform [0.05, 20], L2 = L1²/4 · U(0.01, 1] (10 % exactly L1²/4), r1, r2 log-uniform "
    "[1e-3, 10], b1 ∈ U(0.05, 0.95), μ log-uniform [1e-3, 1]"
)


def q_printed(l1: np.ndarray, l2: np.ndarray) -> np.ndarray:
    """Q of (24) as printed: [[L1, −1], [L2, 0]]."""
    l1, l2 = np.broadcast_arrays(np.asarray(l1, float), np.asarray(l2, float))
    return np.stack([np.stack([l1, -np.ones_like(l1)], -1), np.stack([l2, np.zeros_like(l1)], -1)], -2)


def draw(seed: int, n: int = N) -> Columns:
    gen = smp.rng(seed)
    l1 = smp.log_uniform(gen, n, 0.05, 20)
    frac = np.where(gen.uniform(size=n) < 0.1, 1.0, gen.uniform(0.01, 1.0, n))
    cols = {
        "Z1": smp.signed_log(gen, n, -4, 3),
        "Z2": smp.signed_log(gen, n, -4, 3),
        "w": gen.uniform(-1, 1, n),
        "r1": smp.log_uniform(gen, n, 1e-3, 10),
        "r2": smp.log_uniform(gen, n, 1e-3, 10),
        "b1": gen.uniform(0.05, 0.95, n),
        "L1": l1,
        "L2": l1**2 / 4 * frac,
        "mu": smp.log_uniform(gen, n, 1e-3, 1),
    }
    for k, v in PAPER.items():
        cols[k][0] = v
    cols["w"] = cols["w"] * cols["mu"] * (1 - 1e-12)  # |Ż2| < μ, Assumption 1
    return cols


def quad(q: np.ndarray, z1: np.ndarray, z2: np.ndarray) -> np.ndarray:
    """Z̃ᵀ Q Z̃ sample-wise."""
    z = np.stack([z1, z2], -1)
    return np.einsum("ni,nij,nj->n", z, q, z)


def norm(c: Columns) -> np.ndarray:
    return np.hypot(c["Z1"], c["Z2"])


def line2(c: Columns) -> np.ndarray:
    """(24) line 2: Z̃1[Z̃2 − r1 sig^b1(Z̃1) − L1 Z̃1] + Z̃2[−r2 sign(Z̃1) − L2 Z̃1 − Ż2]."""
    z1, z2 = c["Z1"], c["Z2"]
    return z1 * (z2 - c["r1"] * np.abs(z1) ** c["b1"] * np.sign(z1) - c["L1"] * z1) + z2 * (-c["r2"] * np.sign(z1) - c["L2"] * z1 - c["w"])


def line3(c: Columns) -> np.ndarray:
    """(24) line 3: Z̃1Z̃2 − r1|Z̃1|^(b1+1) − L1Z̃1² + r2|Z̃2| − L2Z̃1Z̃2 + μ|Z̃2|."""
    z1, z2 = c["Z1"], c["Z2"]
    return (
        z1 * z2 - c["r1"] * np.abs(z1) ** (c["b1"] + 1) - c["L1"] * z1**2 + c["r2"] * np.abs(z2) - c["L2"] * z1 * z2 + c["mu"] * np.abs(z2)
    )


def line4(c: Columns, q: QMatrix = q_printed) -> np.ndarray:
    """(24) line 4: −Z̃ᵀQZ̃ + (r2 + μ)‖Z̃‖."""
    return -quad(q(c["L1"], c["L2"]), c["Z1"], c["Z2"]) + (c["r2"] + c["mu"]) * norm(c)


def lambda_min(q: QMatrix, c: Columns) -> np.ndarray:
    """Smallest (real part of the) eigenvalue of Q, as (27) uses it."""
    return np.min(np.linalg.eigvals(q(c["L1"], c["L2"])).real, axis=-1)


def _vdot(error_rhs: ErrorRhs) -> ca.Function:
    z1, z2, w, r1, r2, b1, l1, l2 = (ca.SX.sym(n) for n in ("Z1", "Z2", "w", "r1", "r2", "b1", "L1", "L2"))
    zdot = ca.vertcat(*error_rhs(z1, z2, w, r1, r2, b1, l1, l2))
    z = ca.vertcat(z1, z2)
    v1 = 0.5 * ca.dot(z, z)  # (23)
    return ca.Function("V1dot", [z1, z2, w, r1, r2, b1, l1, l2], [ca.mtimes(ca.jacobian(v1, z), zdot)])


def vdot(c: Columns, error_rhs: ErrorRhs = eso_error_rhs) -> np.ndarray:
    (v,) = smp.batch(_vdot(error_rhs), [c[k] for k in ("Z1", "Z2", "w", "r1", "r2", "b1", "L1", "L2")])
    return v[0]


def step_record(
    cid: str,
    eqs: tuple[str, ...],
    claim: str,
    method: str,
    r: smp.Residual,
    tol: float,
    c: Columns,
    residual: str,
    seed: int,
    extra: dict | None = None,
    condition: tuple[bool, str] | None = None,
) -> Check:
    """A record for an identity (``residual`` starting with "identity") or an inequality ``lhs <= rhs``."""
    ok = r.ok(tol)
    verdict, cond = decide(ok, *(condition or (None, None)))
    summary = (
        f"max scaled residual {residual_text(r.worst)} over {r.n} samples"
        if residual.startswith("identity")
        else f"{r.count}/{r.n} samples violate it (worst scaled {residual_text(r.worst)})"
    )
    ev = {
        SUMMARY: summary,
        RESIDUAL: residual,
        MAX_RESIDUAL: r.worst,
        "violations": r.count,
        TOLERANCE: tol,
        DOMAIN: DOMAIN_TEXT,
        SAMPLES: r.n,
        SEED: seed,
        COUNTEREXAMPLE: None if ok else smp.at(c, r.index),
    }
    ev.update(extra or {})
    return Check(cid, eqs, claim, method, verdict, "paper", ev, cond)


def check_line2(res: Resources, error_rhs: ErrorRhs = eso_error_rhs, seed: int = 51) -> Check:
    c = draw(seed)
    r = smp.identity(vdot(c, error_rhs), line2(c))
    return step_record(
        "theorem1.24_line2",
        ("21", "23", "24"),
        "(24) lines 1-2: V̇1 = Z̃1 Ż̃1 + Z̃2 Ż̃2 with (21) substituted (V̇1 by AD along the error dynamics derived from our ESO)",
        "ad-vs-closed-form",
        r,
        smp.IDENTITY_RTOL,
        c,
        "identity: AD of ½Z̃ᵀZ̃ along (21) − line 2 of (24)",
        seed,
    )


def check_line3(res: Resources, bound: Callable[[Columns], np.ndarray] = line3, seed: int = 52) -> Check:
    c = draw(seed)
    r = smp.inequality(line2(c), bound(c))
    return step_record(
        "theorem1.24_line3",
        ("24",),
        "(24) line 2 ≤ line 3: −r2 Z̃2 sign(Z̃1) ≤ r2|Z̃2| and −Z̃2Ż2 ≤ μ|Z̃2|; the term −L2 Z̃1Z̃2 is kept",
        "sampling",
        r,
        smp.INEQUALITY_RTOL,
        c,
        "line 2 − line 3 (must be ≤ 0)",
        seed,
    )


def check_line4(res: Resources, q: QMatrix = q_printed, seed: int = 53) -> Check:
    c = draw(seed)
    r = smp.inequality(line3(c), line4(c, q))
    quadratic = c["Z1"] * c["Z2"] - c["L1"] * c["Z1"] ** 2 - c["L2"] * c["Z1"] * c["Z2"]
    rq = smp.identity(quadratic, -quad(q(c["L1"], c["L2"]), c["Z1"], c["Z2"]))
    worst = r if not r.ok(smp.INEQUALITY_RTOL) else rq
    tol = smp.INEQUALITY_RTOL if worst is r else smp.IDENTITY_RTOL
    return step_record(
        "theorem1.24_line4",
        ("24",),
        "(24) line 3 ≤ line 4 = −Z̃ᵀQZ̃ + (r2+μ)‖Z̃‖ with Q = [[L1, −1], [L2, 0]]: the quadratic part Z̃1Z̃2 − L1Z̃1² − L2Z̃1Z̃2 equals −Z̃ᵀQZ̃",
        "sampling",
        worst,
        tol,
        c,
        "line 3 − line 4 (must be ≤ 0); quadratic part + Z̃ᵀQZ̃ (must be 0)",
        seed,
        {"quadratic_part_residual": rq.worst, "inequality_violations": r.count},
    )


def check_charpoly(res: Resources, q: QMatrix = q_printed, seed: int = 54) -> Check:
    c = draw(seed)
    lam = smp.rng(seed + 1).normal(0, 5, N)
    qm = q(c["L1"], c["L2"])
    det = (lam - qm[:, 0, 0]) * (lam - qm[:, 1, 1]) - qm[:, 0, 1] * qm[:, 1, 0]
    r = smp.identity(det, lam**2 - c["L1"] * lam + c["L2"])
    c = {**c, "lambda": lam}
    return step_record(
        "theorem1.25",
        ("25",),
        "(25): |λI − Q| = λ² − L1 λ + L2",
        "symbolic",
        r,
        smp.IDENTITY_RTOL,
        c,
        "identity: det(λI − Q) − (λ² − L1λ + L2)",
        seed,
    )


def check_eigen_positive(res: Resources, q: QMatrix = q_printed, seed: int = 55) -> Check:
    """(26): under L1² ≥ 4L2 all eigenvalues of Q are real and positive."""
    c = draw(seed)
    eig = np.linalg.eigvals(q(c["L1"], c["L2"]))
    scale = 1 + np.abs(eig).max(axis=1)
    real_pos = (np.abs(eig.imag).max(axis=1) <= 1e-6 * scale) & (eig.real.min(axis=1) > 0)
    bad = np.flatnonzero(~real_pos)
    r = smp.Residual(float(-eig.real.min(axis=1).min()), 0.0, int(bad[0]) if bad.size else 0, int(bad.size), N)
    outside = {"L1": np.array([1.0]), "L2": np.array([0.3])}  # L1² < 4 L2: complex pair with Re = L1/2
    eo = np.linalg.eigvals(q(outside["L1"], outside["L2"]))[0]
    ok = bad.size == 0
    verdict, cond = decide(ok)
    return Check(
        "theorem1.26",
        ("22", "25", "26"),
        "(26): L1² ≥ 4L2 makes all eigenvalues of Q real positive constants",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"{N - bad.size}/{N} admissible gain pairs give real positive eigenvalues (equality: double root L1/2)",
            "violations": int(bad.size),
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            "without_26": f"L1 = 1, L2 = 0.3 (L1² < 4L2): eigenvalues {eo[0]:.4g}, {eo[1]:.4g} — real part "
            f"L1/2 > 0 still; (26) only makes them real",
            COUNTEREXAMPLE: None if ok else smp.at(c, r.index),
        },
        cond,
    )


def check_rayleigh(res: Resources, q: QMatrix = q_printed, seed: int = 56) -> Check:
    """(27): λmin(Q)‖Z̃‖² ≤ Z̃ᵀQZ̃ ≤ λmax(Q)‖Z̃‖² — for a non-symmetric Q?"""
    c = draw(seed)
    qm = q(c["L1"], c["L2"])
    eig = np.linalg.eigvals(qm).real
    form, n2 = quad(qm, c["Z1"], c["Z2"]), norm(c) ** 2
    lo, hi = smp.inequality(eig.min(axis=1) * n2, form), smp.inequality(form, eig.max(axis=1) * n2)
    sym = np.linalg.eigvalsh(0.5 * (qm + np.swapaxes(qm, 1, 2)))
    sym_ok = smp.inequality(sym[:, 0] * n2, form).ok(smp.INEQUALITY_RTOL) and smp.inequality(form, sym[:, 1] * n2).ok(smp.INEQUALITY_RTOL)
    worst = lo if lo.worst >= hi.worst else hi
    ok = lo.ok(smp.INEQUALITY_RTOL) and hi.ok(smp.INEQUALITY_RTOL)
    verdict, cond = decide(ok)
    pq = q(np.array([PAPER["L1"]]), np.array([PAPER["L2"]]))[0]
    pe, ps = np.linalg.eigvals(pq).real, np.linalg.eigvalsh(0.5 * (pq + pq.T))
    return Check(
        "theorem1.27",
        ("24", "27"),
        "(27): λmin(Q)‖Z̃‖² ≤ Z̃ᵀQZ̃ ≤ λmax(Q)‖Z̃‖² for the (non-symmetric) Q of (24)",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"lower bound violated at {lo.count}/{N}, upper at {hi.count}/{N} samples; e.g. Z̃ = (0, 1): "
            f"Z̃ᵀQZ̃ = 0 < λmin(Q) = {pe.min():.6g} (§4.1)",
            RESIDUAL: "λmin(Q)‖Z̃‖² − Z̃ᵀQZ̃ and Z̃ᵀQZ̃ − λmax(Q)‖Z̃‖² (must be ≤ 0)",
            MAX_RESIDUAL: worst.worst,
            "violations_lower": lo.count,
            "violations_upper": hi.count,
            TOLERANCE: smp.INEQUALITY_RTOL,
            DOMAIN: DOMAIN_TEXT,
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: point(
                {
                    "L1": PAPER["L1"],
                    "L2": PAPER["L2"],
                    "Z1": 0.0,
                    "Z2": 1.0,
                    "ZtQZ": float(np.array([0.0, 1.0]) @ pq @ np.array([0.0, 1.0])),
                    "lambda_min_Q": pe.min(),
                }
            )
            if not ok
            else None,
            "worst_sample": None if ok else smp.at(c, worst.index),
            "symmetric_part": f"with the eigenvalues of (Q+Qᵀ)/2 the bounds hold (Rayleigh; {'' if sym_ok else 'NOT '}"
            f"confirmed on all samples), but for §4.1 they are {ps[0]:.6g}, {ps[1]:.6g}: "
            f"λmin((Q+Qᵀ)/2) = (L1 − √(L1² + (L2−1)²))/2 ≤ 0 for every L1, L2",
            "symmetric_part_eigenvalues_paper": [exact(v) for v in ps],
        },
        cond,
    )
