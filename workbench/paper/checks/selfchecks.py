"""Self-checks: our compiled closed loop against an independent numpy re-derivation of the printed laws.

The re-derivation uses the printed closed form of f2' (38)/(66) (not AD) and
reads states, gains and references off the sampled points; the compiled
model's signals and state derivatives must agree to round-off.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from workbench.model.parameters import ParameterError
from workbench.paper.checks import sampling as smp
from workbench.paper.checks.loop import LoopModel, Samples, domain_text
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
    residual_text,
)
from workbench.paper.checks.resources import Resources
from workbench.paper.checks.sampling import sig
from workbench.paper.checks.sliding import f2_printed

N = 1500
MIN_ACCEPTED = N // 2  # fewer accepted points than this (too many near switching surfaces): inconclusive
Parts = Mapping[str, np.ndarray]  # named (4, n) arrays of one re-derivation
Law = Callable[[Parts], np.ndarray]


def g_reading(e: np.ndarray, zeta: np.ndarray, rho: np.ndarray) -> np.ndarray:
    return 2 * zeta * np.sqrt(rho + np.abs(np.arctan(e))) * (1 + e**2) * np.sign(e)


# (role, altitude gain, attitude gain) as the controller stacks them per channel
GAIN_ROLES: tuple[tuple[str, str, str], ...] = (
    ("l", "l1", "l2"),
    ("c", "c1", "c2"),
    ("la", "lambda1", "lambda3"),
    ("lb", "lambda2", "lambda4"),
    ("p", "p1", "p3"),
    ("eps", "eps", "eps2"),
    ("m", "m1", "m2"),
    ("n", "n1", "n2"),
    ("ra", "r1", "r3"),
    ("rb", "r2", "r4"),
    ("b", "b1", "b3"),
    ("La", "L1", "L3"),
    ("Lb", "L2", "L4"),
)


def parts(lm: LoopModel, s: Samples) -> dict[str, np.ndarray]:
    """Every term of (31)-(38)/(59)-(66) per channel, from states, gains and the references."""
    st = {n: lm.state(s, n) for n in lm.model.state_names}
    g = {k: lm.channel_gain(s, a, b) for k, a, b in GAIN_ROLES}

    def stack(alt: str, att: str) -> np.ndarray:
        return np.vstack([st[alt][None, :], *(st[f"{att}[{a}]"][None, :] for a in ("phi", "theta", "psi"))])

    y1 = np.vstack([st[n] for n in ("z", "phi", "theta", "psi")])
    y2 = np.vstack([st[n] for n in ("zdot", "phidot", "thetadot", "psidot")])
    ref, dref = lm.channel(s, "ref"), lm.channel(s, "dref")
    zeta, rho = lm.gain(s, "zeta"), lm.gain(s, "rho")
    e, edot = y1 - ref, y2 - dref
    beta = dref - g["l"] * sig(e, g["c"])  # (31) as read in NOTES, (60)
    xf, varphi, dhat, ahat = stack("beta_f", "alpha_f"), stack("varphi1", "varphi2"), stack("Z2hat", "Z4hat"), stack("a1hat", "a2hat")
    ferr = xf - beta
    xf_dot = varphi - g["la"] * sig(ferr, g["p"])  # (32)/(61)
    sv = y2 - xf + g_reading(e, zeta, rho)  # (35)/(63)
    f2p = f2_printed(e, edot, zeta, rho)  # (38)/(66), printed closed form
    P = {n: lm.gain(s, n) for n in ("m", "g", "k3", "l", "c")}
    J = np.vstack([lm.gain(s, f"J{i}") for i in (1, 2, 3)])
    k_att = np.vstack([lm.gain(s, f"k{i}") for i in (4, 5, 6)])
    xi1 = np.vstack([np.ones_like(P["l"]) * P["l"], P["l"], np.ones_like(P["l"])])
    xi2 = np.vstack([P["l"], P["l"], P["c"]])
    drift = np.vstack([-P["g"] - P["k3"] / P["m"] * y2[0], -k_att * xi1 * y2[1:] / J])  # (14), (50)
    gain = np.vstack([np.cos(y1[1]) * np.cos(y1[2]) / P["m"], xi2 / J])
    return {
        "e": e,
        "beta": beta,
        "ferr": ferr,
        "xf_dot": xf_dot,
        "varphi": varphi,
        "s": sv,
        "f2p": f2p,
        "drift": drift,
        "gain": gain,
        "dhat": dhat,
        "ahat": ahat,
        **g,
    }


def law_printed(q: Parts) -> np.ndarray:
    """(36)/(64): u = −(1/B)[drift + Ẑ − β̇_f + f2' + ε sig^c(s) + e + â sign(s)]."""
    bracket = q["drift"] + q["dhat"] - q["xf_dot"] + q["f2p"] + q["eps"] * sig(q["s"], q["c"]) + q["e"] + q["ahat"] * np.sign(q["s"])
    return -bracket / q["gain"]


def _record(
    cid: str, eqs: tuple[str, ...], claim: str, r: smp.Residual, s: Samples, seed: int, residual: str, method: str = "sampling"
) -> Check:
    ok = r.ok(smp.IDENTITY_RTOL)
    verdict, cond = decide(ok)
    if ok and s.n < MIN_ACCEPTED:
        verdict = "inconclusive"
    k = r.index % s.n
    ev = {
        SUMMARY: f"max scaled residual {residual_text(r.worst)} over {r.n} values ({s.n} closed-loop points)",
        RESIDUAL: residual,
        MAX_RESIDUAL: r.worst,
        TOLERANCE: smp.IDENTITY_RTOL,
        DOMAIN: domain_text(s),
        SAMPLES: s.n,
        SEED: seed,
        COUNTEREXAMPLE: None
        if ok
        else {"row": int(r.index // s.n), "t": exact(s.t[k]), "x": [exact(v) for v in s.x[:, k]], "p": [exact(v) for v in s.p[:, k]]},
    }
    return Check(cid, eqs, claim, method, verdict, "self", ev, cond)


def check_control_law(res: Resources, law: Law = law_printed, seed: int = 101) -> Check:
    lm = res.loop
    s = lm.sample(smp.rng(seed), N)
    u = np.vstack([lm.signal(s, n) for n in ("uF", "u1", "u2", "u3")])
    r = smp.identity(u.ravel(), law(parts(lm, s)).ravel())
    return _record(
        "self.control_law",
        ("31", "32", "35", "36", "38", "60", "61", "63", "64", "66"),
        "our compiled control (uF, u1, u2, u3) equals (36)/(64) re-derived in numpy from the printed laws "
        "(closed form f2' of (38)/(66), NOTES readings of (31)/(35))",
        r,
        s,
        seed,
        "u_compiled − u_(36)/(64) re-derived",
    )


def check_eso_in_loop(res: Resources, exponent: tuple[str, str] = ("b1", "b3"), seed: int = 102) -> Check:
    """Along our ODE: d/dt Z̃1 = Z̃2 − r1 sig^b1(Z̃1) − L1 Z̃1 with Z̃1 = Ẑ1 − s_x(measured), Z̃2 = Ẑ2 − (lumped d)."""
    lm = res.loop
    s = lm.sample(smp.rng(seed), N)
    q = parts(lm, s)
    z1, z2 = lm.channel(s, "eso_err"), lm.channel(s, "obs_err")
    rhs1 = z2 - q["ra"] * sig(z1, lm.channel_gain(s, *exponent)) - q["La"] * z1
    dhat_dot = np.vstack([s.xdot[lm.model.state_names.index(n)] for n in ("Z2hat", "Z4hat[phi]", "Z4hat[theta]", "Z4hat[psi]")])
    r = smp.identity(
        np.concatenate([lm.channel(s, "eso_err", rate=True).ravel(), dhat_dot.ravel()]),
        np.concatenate([rhs1.ravel(), (-q["rb"] * np.sign(z1) - q["Lb"] * z1).ravel()]),
    )
    return _record(
        "self.eso_in_loop",
        ("15", "19", "20", "21", "50", "51", "55", "56", "57"),
        "along our closed-loop ODE the ESO error obeys (21)/(57): Z̃1 = Ẑ1 − s(measured y1, y2), "
        "Z̃2 = Ẑ2 − (d3 or f3(d_j − ΔJ_i ÿ_i)); so the plant gives (19)/(55) exactly and the ESO is (20)/(56)",
        r,
        s,
        seed,
        "rate of eso_err (chain rule) − (21) first row; Ẑ2' − (−r2 sign Z̃1 − L2 Z̃1)",
        "ad-vs-closed-form",
    )


def check_states_in_loop(res: Resources, p2: Callable[[np.ndarray], np.ndarray] = lambda p: 2 * p - 1, seed: int = 103) -> Check:
    """Virtual control (31)/(60), filter (32)/(61) with p2 = 2p1 − 1 and adaptive law (37)/(65) in our ODE."""
    lm = res.loop
    s = lm.sample(smp.rng(seed), N)
    q = parts(lm, s)
    idx = lm.model.state_names.index

    def rows(a: str, b: str) -> np.ndarray:
        return np.vstack([s.xdot[idx(a)], *(s.xdot[idx(f"{b}[{x}]")] for x in ("phi", "theta", "psi"))])

    ours = [lm.channel(s, "virtual"), rows("beta_f", "alpha_f"), rows("varphi1", "varphi2"), rows("a1hat", "a2hat")]
    printed = [q["beta"], q["xf_dot"], -q["lb"] * sig(q["ferr"], p2(q["p"])), q["m"] * np.abs(q["s"]) - q["n"] * q["ahat"]]
    r = smp.identity(np.concatenate([o.ravel() for o in ours]), np.concatenate([p.ravel() for p in printed]))
    return _record(
        "self.controller_states",
        ("31", "32", "37", "60", "61", "65"),
        "our virtual control, filter states (with p2 = 2p1 − 1) and adaptive law equal (31)/(60) (NOTES reading), (32)/(61) and (37)/(65)",
        r,
        s,
        seed,
        "[virtual, β̇_f, φ̇, â̇] compiled − printed",
    )


GAIN_CASES: tuple[tuple[str, dict[str, float], bool], ...] = (
    ("§4.1 defaults", {}, True),
    ("(22) equality L1² = 4L2", {"L1": 2.0, "L2": 1.0}, True),
    ("(22) violated", {"L1": 1.0, "L2": 0.3}, False),
    ("(58) equality L3² = 4L4 (strict '>' refused)", {"L3": 2.0, "L4": 1.0}, False),
    ("p1 = 1/2 (Levant)", {"p1": 0.5}, True),
    ("p1 < 1/2 (filter undefined)", {"p1": 0.4}, False),
    ("c1 = 1", {"c1": 1.0}, False),
)


def check_gain_rules(res: Resources, cases: tuple[tuple[str, dict[str, float], bool], ...] = GAIN_CASES) -> Check:
    """Our parameter layout accepts and refuses gains as (22), (58) and the filter domain say."""
    layout = res.loop.model.layout
    rows, wrong = [], []
    for label, gains, expected in cases:
        try:
            layout.vector(gains)
            accepted = True
        except ParameterError:
            accepted = False
        rows.append({"case": label, "gains": gains, "accepted": accepted, "expected": expected})
        if accepted != expected:
            wrong.append(label)
    verdict, cond = decide(not wrong)
    return Check(
        "self.gain_rules",
        ("22", "32", "58", "61"),
        "our gain validation enforces (22) L1² ≥ 4L2, (58) L3² > 4L4, 1/2 ≤ p1, p3 < 1 and 0 < c < 1",
        "symbolic",
        verdict,
        "self",
        {
            SUMMARY: f"{len(cases) - len(wrong)}/{len(cases)} cases accepted/refused as expected",
            "cases": rows,
            SAMPLES: len(cases),
            COUNTEREXAMPLE: wrong or None,
        },
        cond,
    )
