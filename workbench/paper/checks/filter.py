"""The finite-time filter (32)/(61): where it is defined, and whether β_f − β reaches 0 exactly.

Our :func:`~workbench.control.ntsm_dsc.filter_rhs` is evaluated on symbols and
integrated with the package's RK4 step.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from workbench.control.ntsm_dsc import filter_rhs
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
    Evidence,
    decide,
    exact,
    point,
)
from workbench.paper.checks.resources import Resources
from workbench.simulation.rk4 import rk4_step

# gains and exponent may be numbers (the checks integrate the filter alone at fixed gains) or symbols
FilterRhs = Callable[[ca.SX, ca.SX, ca.SX, ca.SX | float, ca.SX | float, ca.SX | float], tuple[ca.SX, ca.SX]]
PRINTED_P_RANGE = (0.0, 1.0)  # (32): 0 < p1 < 1
# Tracking test of the filter: β = sin t (β̈ ≠ 0); gains (p, λ1, λ2) with λ2 > max|β̈| = 1 (Levant's condition).
TRACK_CASES: tuple[tuple[float, float, float], ...] = ((0.5, 2.1, 2.2), (0.6, 2.0, 3.0))
TRACK_DURATION = 20.0  # s
TRACK_LATE = 10.0  # s: the error is measured on [10, 20] s
TRACK_STEPS: tuple[float, float] = (1e-3, 5e-4)  # s; halving dt separates a numerical band from a true residual
EXACT_BAND = 1e-4  # a late error below this that also shrinks with dt counts as 0
SHRINK = 1.5  # ... shrinking: max error at dt divided by max error at dt/2 at least this


def _phi_dot(rhs: FilterRhs) -> ca.Function:
    e, p = ca.SX.sym("e"), ca.SX.sym("p")
    xf_dot, varphi_dot = rhs(e, ca.SX(0), ca.SX(0), ca.SX(1), ca.SX(1), p)  # target 0: xf − β = e; λ1 = λ2 = 1
    return ca.Function("phidot", [e, p], [varphi_dot, xf_dot])


def check_exponent_domain(
    res: Resources, rhs: FilterRhs = filter_rhs, p_range: tuple[float, float] = PRINTED_P_RANGE, seed: int = 81
) -> Check:
    """(32)/(61) with p2 = 2p1 − 1: is sig^p2(β_f − β) bounded near the fixed point for every admissible p1?"""
    gen = smp.rng(seed)
    lo, hi = p_range
    ps = np.concatenate([[0.5, 0.6], gen.uniform(lo, hi, 400)])
    ps = ps[(ps > lo) & (ps < hi) | ((ps == lo) & (lo > 0))]
    exps = np.arange(1, 301, 1.0)
    es = np.concatenate([10.0**-exps, -(10.0**-exps)])
    f = _phi_dot(rhs)
    unbounded = np.zeros(ps.size, dtype=bool)
    growth = np.zeros(ps.size)
    for i, p in enumerate(ps):
        (phid, _) = smp.batch(f, [es, np.full(es.size, p)])
        mag = np.abs(phid[0])
        growth[i] = float(np.max(mag) / max(mag[0], 1.0)) if np.all(np.isfinite(mag)) else np.inf
        unbounded[i] = growth[i] > 1 + 1e-9
    half = ps >= 0.5
    lit_ok, cond_ok = not unbounded.any(), not unbounded[half].any()
    verdict, cond = decide(
        lit_ok,
        cond_ok,
        "p1 ≥ 1/2 (so p2 = 2p1 − 1 ≥ 0); p1 = 1/2 gives sig^0 = sign: Levant's first-order robust "
        "exact differentiator; 0 < p1 < 1/2, allowed by (32), makes φ̇1 unbounded at β_f = β",
    )
    k = int(np.flatnonzero(unbounded)[0]) if unbounded.any() else 0
    lv, _ = smp.batch(f, [np.array([-0.3, 0.2]), np.full(2, 0.5)])
    levant = smp.identity(lv[0], -np.sign([-0.3, 0.2]))
    return Check(
        "filter.exponent_domain",
        ("32", "61"),
        "the filter (32)/(61) with 0 < p1 < 1, p2 = 2p1 − 1 has a bounded right-hand side near β_f = β",
        "sampling",
        verdict,
        "paper",
        {
            SUMMARY: f"|λ2 sig^p2(β_f−β)| unbounded as β_f − β → 0 for {int(unbounded.sum())}/{ps.size} sampled p1 "
            f"(all p1 < 1/2); bounded for every p1 ≥ 1/2",
            RESIDUAL: "max over |e| ∈ [1e-300, 0.1] of |φ̇1(e)| / max(|φ̇1(0.1)|, λ2) (bounded if ≤ 1)",
            MAX_RESIDUAL: float(np.max(growth)),
            DOMAIN: f"p1 ∈ {{0.5, 0.6}} ∪ U{p_range} (400 draws); β_f − β = ±10^-k, k = 1..300; λ1 = λ2 = 1",
            SAMPLES: int(ps.size * es.size),
            SEED: seed,
            "levant_check_p1_half": f"φ̇1 = −λ2 sign(β_f − β) at p1 = 1/2: residual {levant.worst:.1e}",
            COUNTEREXAMPLE: None if lit_ok else point({"p1": ps[k], "p2": 2 * ps[k] - 1, "e": 1e-300, "phi1_dot_growth": growth[k]}),
        },
        cond,
    )


def _late_error(rhs: FilterRhs, p: float, lam_a: float, lam_b: float, dt: float) -> float:
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 2)
    xf_dot, varphi_dot = rhs(x[0], x[1], ca.sin(t), lam_a, lam_b, p)
    empty = ca.SX.sym("p", 0)
    ode = ca.Function("filter", [t, x, empty, empty], [ca.vertcat(xf_dot, varphi_dot)])
    n = round(TRACK_DURATION / dt)
    grid = np.arange(n + 1) * dt
    traj = np.asarray(rk4_step(ode, dt).mapaccum("roll", n)([0.0, 0.0], grid[None, :-1], np.zeros(0), np.zeros(0)))
    late = grid[1:] >= TRACK_LATE
    return float(np.max(np.abs(traj[0, late] - np.sin(grid[1:][late]))))


def check_exact_convergence(
    res: Resources, rhs: FilterRhs = filter_rhs, cases: tuple[tuple[float, float, float], ...] = TRACK_CASES
) -> Check:
    """(32): 'β_f converges to β after finite time, |β_f − β| = 0' — for a signal with β̈ ≠ 0."""
    rows: list[Evidence] = []
    for p, la, lb in cases:
        e1, e2 = (_late_error(rhs, p, la, lb, dt) for dt in TRACK_STEPS)
        exact_ = e2 < EXACT_BAND and e1 / max(e2, 1e-300) >= SHRINK
        rows.append(
            {
                "p1": p,
                "lambda1": la,
                "lambda2": lb,
                "late_max_error_dt": exact(e1),
                "late_max_error_dt_half": exact(e2),
                "reaches_zero": bool(exact_),
            }
        )
    lit_ok = all(r["reaches_zero"] for r in rows)
    half_ok = all(r["reaches_zero"] for r in rows if r["p1"] == 0.5) and any(r["p1"] == 0.5 for r in rows)
    verdict, cond = decide(
        lit_ok,
        half_ok,
        "p1 = 1/2 (Levant's differentiator, λ2 large enough for |β̈|), or β̈ ≡ 0: for p1 > 1/2 the "
        "right-hand side is continuous, and β_f ≡ β on an interval forces φ1 ≡ β̇ and "
        "φ̇1 = −λ2 sig^p2(0) = 0, i.e. β̈ ≡ 0 — the error only enters a neighbourhood of 0",
    )
    bad = next((r for r in rows if not r["reaches_zero"]), None)
    tr = res.paper_run.trajectory
    late = tr.t >= tr.t[-1] - 10.0
    in_run = {c: exact(np.abs(tr[f"filter_err_{c}"][late]).max()) for c in ("z", "phi", "theta", "psi")}
    return Check(
        "filter.exact_convergence",
        ("32", "61"),
        "β_f reaches β in finite time and stays (|β_f − β| = 0 afterwards), for the printed 0 < p1 < 1, p2 = 2p1 − 1",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: "; ".join(
                f"p1 = {r['p1']:g}: late |β_f − β| {float(r['late_max_error_dt']):.2e} (dt) / "
                f"{float(r['late_max_error_dt_half']):.2e} (dt/2)"
                for r in rows
            ),
            "cases": rows,
            "paper_run_late_max_abs_filter_err": in_run,
            "paper_run_note": "studies/paper.toml, last 10 s: the altitude filter (printed λ1 = 0.2, λ2 = 0.3) is on a "
            "limit cycle; the attitude filters (chosen λ3 = 2, λ4 = 1, slow α̈) stay within ~1e-7",
            DOMAIN: f"β = sin t, β_f(0) = φ1(0) = 0, RK4, dt ∈ {list(TRACK_STEPS)}, error max over "
            f"t ∈ [{TRACK_LATE:g}, {TRACK_DURATION:g}] s",
            TOLERANCE: f"reaches 0: late error < {EXACT_BAND:g} and shrinks ≥ {SHRINK:g}× when dt halves",
            SAMPLES: len(rows) * 2,
            SEED: None,
            COUNTEREXAMPLE: bad,
        },
        cond,
    )
