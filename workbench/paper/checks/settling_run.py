"""Settling-time bounds (30) and (8)/(46) for the §4.1 gains, beside the paper scenario's simulation.

Values the paper does not give, and what is assumed instead: :data:`ASSUMPTIONS`.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

from workbench.paper.checks.bounds import m3_printed, varsigma
from workbench.paper.checks.observer import ErrorRhs, eso_error_rhs
from workbench.paper.checks.record import COUNTEREXAMPLE, DOMAIN, SAMPLES, SEED, SUMMARY, TOLERANCE, Check, Evidence, decide, exact
from workbench.paper.checks.resources import PaperRun, Resources
from workbench.paper.checks.theorem1 import PAPER
from workbench.paper.checks.theorem1_bound import m1_printed, t_f1
from workbench.simulation.rk4 import rk4_step

# the values the paper does not give, as recorded in the check's evidence (data: it survives ``python -OO``)
ASSUMPTIONS = """* μ (Assumption 1): altitude μ = max |ḋ3| of the §4.1 d3 = 0.1 cos 0.2t, i.e. 0.1 · 0.2 = 0.02; attitude: the
  largest |d/dt d̄_j| measured along the run (finite differences of dist_c), since d̄_j contains ΔJ_i ÿ_i.
* θ1 ∈ (0, 1) of (8)/(29): 0.5, the middle of its range.
* a1 (the bound on |Z̃2| in Theorem 2): the largest |Z̃2| along the run, the smallest valid value."""
CHANNELS = ("z", "phi", "theta", "psi")
MU_D3 = 0.1 * 0.2  # max |d/dt 0.1 cos(0.2 t)|, §4.1
THETA1 = 0.5  # chosen: the middle of (0, 1)
FIG6_CLAIM_S = 10.0  # §4.1: "a settling time of less than 10 s"
FIG6_BAND = 0.05  # settled: |Z̃2| within 5 % of its largest value, for good
SIM_RADII = (0.5, 5.0, 50.0)  # initial ‖Z̃‖ of the standalone error simulation
SIM_DT, SIM_T = 5e-3, 60.0  # s


def settle_time(t: np.ndarray, inside: np.ndarray) -> float | None:
    """First time after which ``inside`` holds to the end of the run; None if it does not hold at the end."""
    if not inside[-1]:
        return None
    out = np.flatnonzero(~inside)
    return float(t[0]) if out.size == 0 else float(t[out[-1] + 1])


def entry(t: np.ndarray, inside: np.ndarray, bound: float) -> tuple[str, Evidence]:
    """Does the run enter the set by ``bound`` and stay (the set is invariant in the paper's argument)?

    "fails": entered after the bound, never entered although the bound is inside the run, or left the set
    again after entering it; "inconclusive": not entered yet and the bound lies beyond the run; else "holds".
    """
    idx = np.flatnonzero(inside)
    info: Evidence = {"first_entry_s": None if idx.size == 0 else float(t[idx[0]]), "bound_s": exact(bound), "horizon_s": float(t[-1])}
    if idx.size == 0:
        return ("fails" if bound <= t[-1] else "inconclusive"), info
    left = np.flatnonzero(~inside[idx[0] :])
    if left.size:
        info["left_again_s"] = float(t[idx[0] + left[0]])
    if t[idx[0]] > bound or left.size:
        return "fails", info
    return "holds", info


def _s(t: str | float | None) -> str:
    return "never" if t is None else f"{float(t):.4g} s"


def combine(parts: list[str]) -> str:
    return "fails" if "fails" in parts else "inconclusive" if "inconclusive" in parts else "holds"


def q_lambda_min(la: float, lb: float) -> float:
    """λmin of the printed Q = [[L_a, −1], [L_b, 0]] (real: L_a² ≥ 4 L_b)."""
    return float(np.min(np.linalg.eigvals(np.array([[la, -1.0], [lb, 0.0]])).real))


def _axis(run: PaperRun, name: str, i: int) -> float:
    return run.axis_gain(name, i)


def _eso_gains(run: PaperRun, i: int) -> tuple[float, float, float]:
    if i == 0:
        return run.scalar_gain("r2"), run.scalar_gain("L1"), run.scalar_gain("L2")
    return _axis(run, "r4", i - 1), _axis(run, "L3", i - 1), _axis(run, "L4", i - 1)


def _mu(run: PaperRun, c: str) -> float:
    if c == "z":
        return MU_D3
    tr = run.trajectory
    return float(np.max(np.abs(np.diff(tr[f"dist_{c}"]) / np.diff(tr.t))))


def check_eso_bound(
    res: Resources, bound: Callable[[float, float, float], float] = lambda m1, m2, v0: float(t_f1(np.array(m1), np.array(m2), np.array(v0)))
) -> Check:
    run, rows, bad = res.paper_run, [], []
    tr = run.trajectory
    for i, c in enumerate(CHANNELS):
        rb, la, lb = _eso_gains(run, i)
        mu, lam = _mu(run, c), q_lambda_min(la, lb)
        z = np.hypot(tr[f"eso_err_{c}"], tr[f"obs_err_{c}"])
        m1 = float(m1_printed(np.array(rb), np.array(mu), np.array(THETA1)))
        b = bound(m1, lam, 0.5 * z[0] ** 2)
        radius = 2 * (rb + mu) / (THETA1 * lam)
        part, info = entry(tr.t, z <= radius, b)
        rows.append(
            {
                "channel": c,
                "verdict": part,
                "mu": exact(mu),
                "lambda_min_Q": exact(lam),
                "V1_0": exact(0.5 * z[0] ** 2),
                "t_f1_bound_s": exact(b),
                "radius_theta1": exact(radius),
                "entered_s": info["first_entry_s"],
                **info,
                "entered_printed_radius_s": settle_time(tr.t, z <= 2 * (rb + mu) / lam),
                "largest_norm_after_10s": exact(z[tr.t >= 10].max()),
            }
        )
        if part != "holds":
            bad.append(rows[-1])
    verdict, cond = combine([r["verdict"] for r in rows]), None
    return Check(
        "settling.eso_bound",
        ("29", "30", "57", "58"),
        "(30) for the §4.1 gains (θ1 = 0.5; μ = 0.02 for d3, measured for d̄_j): Z̃ enters ‖Z̃‖ ≤ 2(r+μ)/(θ1λmin(Q)) within t_f1",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: "; ".join(
                f"{r['channel']}: t_f1 {float(r['t_f1_bound_s']):.3g} s, in at {_s(r['entered_s'])}"
                + (f", out again at {_s(r['left_again_s'])}" if "left_again_s" in r else "")
                for r in rows
            ),
            "channels": rows,
            "assumptions": ASSUMPTIONS,
            DOMAIN: "studies/paper.toml, 30 s, dt = 1 ms; Z̃ = (eso_err_c, obs_err_c)",
            SAMPLES: len(rows),
            SEED: None,
            COUNTEREXAMPLE: bad or None,
        },
        cond,
    )


def check_fig6(res: Resources, claim_s: float = FIG6_CLAIM_S) -> Check:
    """§4.1/Fig. 6: the ESOs estimate the disturbances with a settling time below 10 s."""
    tr = res.paper_run.trajectory
    rows: list[Evidence] = []
    for c in CHANNELS:
        err = np.abs(tr[f"obs_err_{c}"])
        rows.append({"channel": c, "settled_s": settle_time(tr.t, err <= FIG6_BAND * err.max()), "largest": exact(err.max())})
    bad = [r for r in rows if r["settled_s"] is None or r["settled_s"] > claim_s]
    verdict, cond = decide(not bad)
    return Check(
        "settling.fig6",
        ("20", "56"),
        f"§4.1 / Fig. 6: the ESOs estimate the disturbances with a settling time below {claim_s:g} s",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: "; ".join(f"{r['channel']} {_s(r['settled_s'])}" for r in rows) + f" (to {FIG6_BAND:.0%} of the peak)",
            "channels": rows,
            TOLERANCE: f"settled: |Z̃2| ≤ {FIG6_BAND:g} × max |Z̃2| for the rest of the run",
            DOMAIN: "studies/paper.toml (our chosen references and initial state), 30 s",
            SAMPLES: len(rows),
            SEED: None,
            COUNTEREXAMPLE: bad or None,
        },
        cond,
    )


def check_theorem2_bound(res: Resources, m3: Callable[..., np.ndarray] = m3_printed) -> Check:
    """(46) + Lemma 3 (8), §4.1 gains: V3 enters {V3^p ≤ ν2/((1−θ1)ν1)} within V3(0)^(1−p)/(M3 θ1 (1−p))."""
    run, rows, bad = res.paper_run, [], []
    tr = run.trajectory
    names = (("l1", "eps", "m1", "n1", "c1"), ("l2", "eps2", "m2", "n2", "c2"))
    for i, c in enumerate(CHANNELS):
        l_, eps, m_, n_, cc = (run.scalar_gain(n) if i == 0 else _axis(run, n, i - 1) for n in names[i > 0])
        a1 = float(np.abs(tr[f"obs_err_{c}"]).max())
        v3 = 0.5 * tr[f"err_{c}"] ** 2 + 0.5 * tr[f"s_{c}"] ** 2 + (tr[f"adaptive_{c}"] - a1) ** 2 / (2 * m_)
        p = (cc + 1) / 2
        nu1 = float(m3(np.array(l_), np.array(eps), np.array(n_), np.array(m_), np.array(cc)))
        nu2 = n_ * (float(varsigma(np.array(cc))) + a1**2) / m_
        region = (nu2 / ((1 - THETA1) * nu1)) ** (1 / p)
        b = v3[0] ** (1 - p) / (nu1 * THETA1 * (1 - p))
        part, info = entry(tr.t, v3 <= region, b)
        first = info["first_entry_s"]
        rows.append(
            {
                "channel": c,
                "verdict": part,
                "a1": exact(a1),
                "M3": exact(nu1),
                "nu2": exact(nu2),
                "V3_0": exact(v3[0]),
                "region_V3": exact(region),
                "entered_s": first,
                **info,
                "largest_V3_after_entry": None if first is None else exact(v3[tr.t >= first].max()),
            }
        )
        if part != "holds":
            bad.append(rows[-1])
    verdict, cond = combine([r["verdict"] for r in rows]), None
    return Check(
        "settling.theorem2",
        ("8", "46", "67"),
        "Theorems 2 and 4 with Lemma 3, §4.1 gains (θ1 = 0.5, a1 = max|Z̃2| of the run): V3 enters "
        "{V3^((c+1)/2) ≤ ν2/((1−θ1)M3)} within V3(0)^(1−p)/(M3θ1(1−p))",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: "; ".join(
                f"{r['channel']}: bound {float(r['bound_s']):.3g} s, in at {_s(r['entered_s'])}"
                + (f", out again at {_s(r['left_again_s'])}" if "left_again_s" in r else "")
                for r in rows
            ),
            "channels": rows,
            "note": "altitude with the printed λ1 = 0.2, λ2 = 0.3: the filter and the loop settle on a "
            "limit cycle (λ1(λ2 + l1λ1) < l1λ2), so V3 need not enter the region",
            DOMAIN: "studies/paper.toml, 30 s, dt = 1 ms",
            SAMPLES: len(rows),
            SEED: None,
            COUNTEREXAMPLE: bad or None,
        },
        cond,
    )


BLOCK = 100  # RK4 steps unrolled in one SX function


def integrate(ode: ca.Function, x0: np.ndarray, dt: float, n: int) -> np.ndarray:
    """Autonomous RK4 trajectory (nx, n + 1) of ``ode(t, x, [], [])``, in unrolled blocks of BLOCK steps."""
    step = rk4_step(ode, dt)
    x = ca.SX.sym("x", x0.size)
    xs, xk = [], x
    for _ in range(BLOCK):
        xk = step(xk, 0.0, ca.SX(0, 1), ca.SX(0, 1))
        xs.append(xk)
    blk = ca.Function("block", [x], [ca.horzcat(*xs)])
    out, cur = [x0[:, None]], x0
    for _ in range(-(-n // BLOCK)):
        chunk = np.asarray(blk(cur))
        out.append(chunk)
        cur = chunk[:, -1]
    return np.hstack(out)[:, : n + 1]


def _initial_errors() -> np.ndarray:
    """(2, k): on the axes and diagonals at each radius; exact floats."""
    dirs = ((1, 0), (0, 1), (-1, 0), (0, -1), (1, 1), (-1, 1), (1, -1), (-1, -1))
    return np.array([[r * a, r * b] for r in SIM_RADII for a, b in dirs], dtype=float).T


def check_eso_simulated(res: Resources, error_rhs: ErrorRhs = eso_error_rhs, worst_case: bool = True) -> Check:
    """Theorem 1's conclusion, simulated: the error system (21) with §4.1 gains; Ż2 = −0.99μ sign(Z̃2) or 0."""
    z0 = _initial_errors()
    k = z0.shape[1]
    t, x = ca.SX.sym("t"), ca.SX.sym("x", 2 * k)
    z1, z2 = x[:k], x[k:]
    w = -0.99 * PAPER["mu"] * ca.sign(z2) if worst_case else ca.SX.zeros(k)  # −Z̃2Ż2 = 0.99μ|Z̃2| pushes ‖Z̃‖ up
    d1, d2 = error_rhs(z1, z2, w, PAPER["r1"], PAPER["r2"], PAPER["b1"], PAPER["L1"], PAPER["L2"])
    empty = ca.SX.sym("p", 0)
    ode = ca.Function("err21", [t, x, empty, empty], [ca.vertcat(d1, d2)])
    n = round(SIM_T / SIM_DT)
    grid = np.arange(n + 1) * SIM_DT
    x0 = np.concatenate([z0[0], z0[1]])
    traj = integrate(ode, x0, SIM_DT, n)
    norms = np.hypot(traj[:k], traj[k:])
    lam = q_lambda_min(PAPER["L1"], PAPER["L2"])
    radius = 2 * (PAPER["r2"] + PAPER["mu"]) / (THETA1 * lam)
    m1 = float(m1_printed(np.array(PAPER["r2"]), np.array(PAPER["mu"]), np.array(THETA1)))
    rows: list[Evidence] = []
    for j in range(k):
        b = float(t_f1(np.array(m1), np.array(lam), np.array(0.5 * norms[j, 0] ** 2)))
        part, info = entry(grid, norms[j] <= radius, b)
        rows.append({"Z0": [exact(z0[0, j]), exact(z0[1, j])], "verdict": part, **info})
    bad = [r for r in rows if r["verdict"] != "holds"]
    verdict = combine([r["verdict"] for r in rows])
    worst = bad[0] if bad else rows[-1]
    return Check(
        "settling.eso_theorem1",
        ("21", "29", "30"),
        "Theorem 1's conclusion for the §4.1 ESO gains (whatever theorem1.vdot_sign says of the proof): from "
        "‖Z̃(0)‖ up to 50√2 the error system (21) enters ‖Z̃‖ ≤ 2(r2+μ)/(θ1λmin(Q)) within t_f1 of (30) and stays",
        "simulation",
        verdict,
        "paper",
        {
            SUMMARY: f"{k - len(bad)}/{k} initial errors enter the θ1-ball (radius {radius:.4g}) within t_f1; e.g. Z̃(0) = "
            f"({worst['Z0'][0]}, {worst['Z0'][1]}): in at {_s(worst['first_entry_s'])}, t_f1 = "
            f"{float(worst['bound_s']):.4g} s",
            "runs": rows,
            DOMAIN: f"(21) with r1 = 2, r2 = 0.02, b1 = 0.9, L1 = 1, L2 = 0.2, μ = 0.02, Ż2 = "
            f"{'−0.99μ sign(Z̃2)' if worst_case else '0'}; Z̃(0) = radius·(±1 or 0, ±1 or 0) for "
            f"radius in {list(SIM_RADII)}; RK4 dt = {SIM_DT:g} s over {SIM_T:g} s; θ1 = {THETA1:g}",
            "why": "the nonlinear term r1 sig^b1(Z̃1) damps Z̃1 only, which slows the Z̃2 mode: a large Z̃2(0) decays "
            "much more slowly than (30) allows (with r1 = 0 the start (0, 5) enters within its bound); and as "
            "V1 = ½‖Z̃‖² is not a Lyapunov function of (21) (theorem1.vdot_sign), a trajectory may also leave the "
            "ball after entering it",
            SAMPLES: k,
            SEED: None,
            COUNTEREXAMPLE: bad[0] if bad else None,
        },
        None,
    )
