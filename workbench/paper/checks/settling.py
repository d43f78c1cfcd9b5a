"""Settling-time bounds (4), (6), (8) of Lemmas 1-3 and their use in (12), (30), (46), (49).

The lemmas are checked on their comparison systems V̇ = −h(V), whose exact
settling time ∫ dV / h(V) is computed by numerical quadrature (not by the
formula under test).  The bounds are then evaluated for the §4.1 gains beside
what the paper scenario's simulation shows.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
from scipy.integrate import quad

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
)
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.settling_run import settle_time
from workbench.paper.checks.theorem1_bound import lemma2_time

N = 200
QUAD_RTOL = 1e-10
Bound = Callable[..., np.ndarray]


def lemma1_bound(nu: np.ndarray, p: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """(4): t1 ≤ V0^(1−p) / (ν1 (1 − p))."""
    return v0 ** (1 - p) / (nu * (1 - p))


def lemma3_bound(nu1: np.ndarray, p: np.ndarray, theta: np.ndarray, v0: np.ndarray) -> np.ndarray:
    """(8): t3 ≤ V0^(1−p) / (ν1 θ1 (1 − p))."""
    return v0 ** (1 - p) / (nu1 * theta * (1 - p))


def _lemma_draw(seed: int) -> dict[str, np.ndarray]:
    gen = smp.rng(seed)
    return {
        "nu1": smp.log_uniform(gen, N, 1e-2, 1e2),
        "nu2": smp.log_uniform(gen, N, 1e-2, 1e2),
        "p": gen.uniform(0.02, 0.98, N),
        "V0": smp.log_uniform(gen, N, 1e-3, 1e3),
        "theta1": gen.uniform(0.02, 0.98, N),
    }


LEMMA_DOMAIN = "ν1, ν2 log-uniform [1e-2, 1e2], p, θ1 ∈ U(0.02, 0.98), V0 log-uniform [1e-3, 1e3]"


TAIL = 1e-17  # the log-substituted quadrature starts where V^(1−p) has fallen to TAIL · V0^(1−p)


def _time_log(v_over_h: Callable[[float], float], v0: float, p: float) -> float:
    """∫_0^V0 dV/h(V) = ∫ (V/h(V)) d(ln V), the integrand given as a function of u = ln V.

    V/h(V) ~ V^(1−p) as V → 0, so the integral from −∞ to the lower limit is below TAIL of the total.
    """
    hi = float(np.log(v0))
    lo = hi + float(np.log(TAIL)) / (1 - p)
    return quad(v_over_h, lo, hi, epsrel=QUAD_RTOL, limit=500)[0]


def _lemma_record(
    cid: str,
    eqs: tuple[str, ...],
    claim: str,
    exact_t: np.ndarray,
    bound: np.ndarray,
    d: dict[str, np.ndarray],
    seed: int,
    tight: bool,
    extra: dict | None = None,
) -> Check:
    r = smp.inequality(exact_t, bound, tol=1e-8)
    verdict, cond = decide(r.ok(1e-8))
    ratio = exact_t / bound
    ev = {
        SUMMARY: f"exact settling time / bound ∈ [{ratio.min():.6g}, {ratio.max():.6g}] over {N} samples"
        + (" (tight)" if tight and verdict == "holds" else ""),
        RESIDUAL: "(∫ dV/h(V), quadrature) − bound (must be ≤ 0)",
        MAX_RESIDUAL: r.worst,
        TOLERANCE: 1e-8,
        DOMAIN: LEMMA_DOMAIN,
        SAMPLES: N,
        SEED: seed,
        COUNTEREXAMPLE: None if verdict == "holds" else smp.at({**d, "exact": exact_t, "bound": bound}, r.index),
    }
    ev.update(extra or {})
    return Check(cid, eqs, claim, "sampling", verdict, "paper", ev, cond)


def _lemma1_ratio(u: float, nu: float, p: float) -> float:
    return float(np.exp((1 - p) * u) / nu)


def _lemma2_ratio(u: float, a: float, b: float, p: float) -> float:
    return float(np.exp((1 - p) * u) / (a * np.exp((1 - p) * u) + b))


def check_lemma1(res: Resources, bound: Bound = lemma1_bound, seed: int = 111) -> Check:
    d = _lemma_draw(seed)
    # h(V) = ν1 V^p: V/h = exp((1−p) u)/ν1
    t = np.array([_time_log(partial(_lemma1_ratio, nu=nu, p=p), v0, p) for nu, p, v0 in zip(d["nu1"], d["p"], d["V0"])])
    return _lemma_record(
        "settling.lemma1",
        ("3", "4"),
        "Lemma 1: V̇ ≤ −ν1 V^p, 0 < p < 1, settles within (4) t1 ≤ V0^(1−p)/(ν1(1−p))",
        t,
        bound(d["nu1"], d["p"], d["V0"]),
        d,
        seed,
        True,
        {"p_at_least_1": "for p = 1 the comparison time ∫ dV/(ν1 V) diverges: 0 < p < 1 is needed"},
    )


def check_lemma2(res: Resources, bound: Bound = lemma2_time, seed: int = 112) -> Check:
    d = _lemma_draw(seed)
    # h(V) = ν1 V + ν2 V^p: V/h = w/(ν1 w + ν2), w = exp((1−p) u)
    t = np.array([_time_log(partial(_lemma2_ratio, a=a, b=b, p=p), v0, p) for a, b, p, v0 in zip(d["nu1"], d["nu2"], d["p"], d["V0"])])
    return _lemma_record(
        "settling.lemma2",
        ("5", "6"),
        "Lemma 2: V̇ ≤ −ν1V − ν2V^p settles within (6) t2 ≤ ln((ν1V0^(1−p) + ν2)/ν2)/(ν1(1−p))",
        t,
        bound(d["nu1"], d["nu2"], d["p"], d["V0"]),
        d,
        seed,
        True,
        {"reading": "(5) with V̇ on the left, see notes.lemma_vdot"},
    )


def check_lemma3(res: Resources, bound: Bound = lemma3_bound, seed: int = 113) -> Check:
    """Lemma 3: V̇ ≤ −ν1V^p + ν2 reaches {V^p ≤ ν2/((1−θ1)ν1)} within (8)."""
    d = _lemma_draw(seed)
    vstar = (d["nu2"] / ((1 - d["theta1"]) * d["nu1"])) ** (1 / d["p"])
    d["V0"] = vstar * (1 + smp.log_uniform(smp.rng(seed + 1), N, 1e-3, 1e4))  # start outside the region
    t = np.array(
        [
            quad(lambda v, a=a, b=b, p=p: 1 / (a * v**p - b), lo, v0, epsrel=QUAD_RTOL, limit=200)[0]
            for a, b, p, lo, v0 in zip(d["nu1"], d["nu2"], d["p"], vstar, d["V0"])
        ]
    )
    return _lemma_record(
        "settling.lemma3",
        ("7", "8"),
        "Lemma 3: V̇ ≤ −ν1V^p + ν2 reaches a neighbourhood of 0 within (8) t3 ≤ V0^(1−p)/(ν1θ1(1−p))",
        t,
        bound(d["nu1"], d["p"], d["theta1"], d["V0"]),
        d,
        seed,
        False,
        {
            "neighbourhood": "the lemma does not name it; the bound is the time to reach V^p ≤ ν2/((1−θ1)ν1), where V̇ ≤ −θ1ν1V^p",
            DOMAIN: LEMMA_DOMAIN + "; V0 = V*(1 + 10^U(-3, 4)) outside V* = (ν2/((1−θ1)ν1))^(1/p)",
        },
    )


def _seconds(t: str | None) -> str:
    return "never" if t is None else f"{float(t):.3g} s"


def g_value(e: float, zeta: float, rho: float) -> float:
    return 2 * zeta * np.sqrt(rho + abs(np.arctan(e))) * (1 + e * e)


def check_t4(
    res: Resources, bound: Callable[[float, float, float], float] = lambda d0, zeta, rho: abs(np.arctan(d0)) / (2 * zeta * np.sqrt(rho))
) -> Check:
    """Lemma 5's t4 for the §4.1 gains: exact time of δ̇ = −G(δ) from δ0 = e(0) of the paper scenario."""
    run = res.paper_run
    zeta, rho = run.scalar_gain("zeta"), run.scalar_gain("rho")
    rows: list[Evidence] = []
    bad: list[Evidence] = []
    for c in ("z", "phi", "theta", "psi"):
        d0 = float(run.trajectory[f"err_{c}"][0])
        t_exact = quad(lambda e: 1 / g_value(e, zeta, rho), 0.0, abs(d0), epsrel=QUAD_RTOL, limit=400)[0]
        b = float(bound(d0, zeta, rho))
        rows.append({"channel": c, "delta0": exact(d0), "exact_time_s": exact(t_exact), "t4_bound_s": exact(b)})
        if t_exact > b * (1 + 1e-9):
            bad.append(rows[-1])
    verdict, cond = decide(not bad)
    return Check(
        "settling.t4",
        ("4", "11", "12"),
        "Lemma 5 for the §4.1 gains (ζ = ρ = 1e-4): on s = 0, δ reaches 0 within t4 = (ϱ1/M)|V_s(0)|^(1/ϱ1) "
        "= |atan δ0|/(2ζ√ρ) (independent of ϱ1)",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: "; ".join(f"{r['channel']}: {float(r['exact_time_s']):.4g} s ≤ t4 {float(r['t4_bound_s']):.4g} s" for r in rows[:2])
            + " … (the sliding term alone is extremely slow at ζ = 1e-4)",
            "channels": rows,
            DOMAIN: "δ0 = e(0) of studies/paper.toml per channel; exact time ∫_0^|δ0| dδ/G(δ) by quadrature",
            SAMPLES: len(rows),
            SEED: None,
            COUNTEREXAMPLE: bad or None,
        },
        cond,
    )


def check_remark2(res: Resources, factor: Callable[[float], float] = lambda c: 2 ** ((c + 1) / 2)) -> Check:
    """(49) with Lemma 1: e reaches 0 on s = 0, β_f = β within V2(0)^((1−c)/2) / (2^((c+1)/2) l (1−c)/2)."""
    run = res.paper_run
    zeta, rho = run.scalar_gain("zeta"), run.scalar_gain("rho")
    tr = run.trajectory
    rows: list[Evidence] = []
    bad: list[Evidence] = []
    for i, c in enumerate(("z", "phi", "theta", "psi")):
        l_ = run.scalar_gain("l1") if i == 0 else run.axis_gain("l2", i - 1)
        cc = run.scalar_gain("c1") if i == 0 else run.axis_gain("c2", i - 1)
        e0 = float(tr[f"err_{c}"][0])
        v0, p = 0.5 * e0**2, (cc + 1) / 2
        bound = v0 ** (1 - p) / (factor(cc) * l_ * (1 - p))
        t_exact = quad(lambda e, l_=l_, cc=cc: 1 / (l_ * e**cc + g_value(e, zeta, rho)), 0.0, abs(e0), epsrel=QUAD_RTOL, limit=400)[0]
        err = np.abs(tr[f"err_{c}"])
        settled = settle_time(tr.t, err <= 0.01 * abs(e0))
        rows.append(
            {
                "channel": c,
                "e0": exact(e0),
                "reduced_exact_time_s": exact(t_exact),
                "bound_49_s": exact(bound),
                "simulated_time_to_1pct_s": None if settled is None else exact(settled),
                "simulated_max_abs_s_after_5s": exact(np.abs(tr[f"s_{c}"][tr.t > 5]).max()),
                "simulated_max_abs_filter_err_after_5s": exact(np.abs(tr[f"filter_err_{c}"][tr.t > 5]).max()),
            }
        )
        if t_exact > bound * (1 + 1e-9):
            bad.append(rows[-1])
    verdict, cond = decide(not bad)
    sim = ", ".join(f"{r['channel']} {_seconds(r['simulated_time_to_1pct_s'])} (bound {float(r['bound_49_s']):.3g} s)" for r in rows)
    return Check(
        "settling.remark2",
        ("48", "49"),
        "Remark 2 / (49) with Lemma 1, §4.1 gains: on s1 = 0 with β_f = β, e_z1 reaches 0 within "
        "V2(0)^((1−c1)/2)/(2^((c1+1)/2) l1 (1−c1)/2)",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: f"reduced dynamics within the bound on all channels; full paper run, time to 1 % of e(0): {sim}",
            "channels": rows,
            DOMAIN: "e(0) of studies/paper.toml; reduced dynamics ė = −l sig^c(e) − G(e) (s = 0, "
            "β_f = β), exact time by quadrature; beside it the full simulation (30 s, 1 ms)",
            "note": "in the full run s and β_f − β are not 0 (see the max after 5 s): with the printed λ1 = 0.2, λ2 = 0.3 "
            "the altitude loop settles on a limit cycle, so (49)'s hypotheses fail there",
            SAMPLES: len(rows),
            SEED: None,
            COUNTEREXAMPLE: bad or None,
        },
        cond,
    )
