"""The closed-loop identities (40) and its attitude analogue (from (64)), along OUR model.

ṡ is the chain rule through the sealed closed-loop ODE (``d/dt s = ∂s/∂x · ẋ + ∂s/∂t``),
so this tests that the control law (36)/(64) — as we implement it, see
self.control_law — really gives the printed right-hand side of (40).
"""

from __future__ import annotations

import numpy as np

from workbench.model.plant import TRACKED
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

N = 1500
JUMP_STEP = 1e-12  # e = ±JUMP_STEP: the two sides of e = 0
CHANNEL_STATE = {"z": "z", "phi": "phi", "theta": "theta", "psi": "psi"}


def closed_loop_rhs(lm: LoopModel, s: Samples, sign_ztilde: float, exponent: tuple[str, str]) -> np.ndarray:
    """(40)/(64): −ε sig^c(s) − e − â sign(s) − Z̃, Z̃ = Ẑ2 − Z2 (obs_err: estimate − true lumped disturbance)."""
    eps, c = lm.channel_gain(s, "eps", "eps2"), lm.channel_gain(s, *exponent)
    sv = lm.channel(s, "s")
    return -eps * sig(sv, c) - lm.channel(s, "err") - lm.channel(s, "adaptive") * np.sign(sv) + sign_ztilde * lm.channel(s, "obs_err")


def jump_across_zero(lm: LoopModel, s: Samples, channel: str) -> tuple[float, float]:
    """s_c at e_c = +h minus at e_c = −h (same point otherwise), and 4ζ√ρ there."""
    m = lm.model
    k = 0
    t, x, p = s.t[k], s.x[:, k].copy(), s.p[:, k]
    ref = float(lm.signal(s, f"ref_{channel}")[k])
    i, j = m.state_names.index(CHANNEL_STATE[channel]), m.signal_names.index(f"s_{channel}")
    vals = []
    for side in (JUMP_STEP, -JUMP_STEP):
        x[i] = ref + side
        vals.append(float(np.asarray(m.outputs(t, x, p, np.zeros(0)))[j, 0]))
    zeta, rho = float(lm.gain(s, "zeta")[k]), float(lm.gain(s, "rho")[k])
    return vals[0] - vals[1], 4 * zeta * np.sqrt(rho)


def check_closed_loop(
    res: Resources, channels: tuple[str, ...] = ("z",), sign_ztilde: float = -1.0, exponent: tuple[str, str] = ("c1", "c2"), seed: int = 91
) -> Check:
    lm = res.loop
    s = lm.sample(smp.rng(seed), N)
    rows = [TRACKED.index(c) for c in channels]
    sdot, rhs = lm.channel(s, "s", rate=True)[rows], closed_loop_rhs(lm, s, sign_ztilde, exponent)[rows]
    r = smp.identity(sdot.ravel(), rhs.ravel())
    jumps = [jump_across_zero(lm, s, c) for c in channels]
    jump_ok = all(abs(j - f) <= 1e-6 * f for j, f in jumps)
    has_jump = any(abs(j) > 0 for j, _ in jumps)
    ok = r.ok(smp.IDENTITY_RTOL)
    verdict, cond = decide(
        ok and not has_jump,
        ok and jump_ok,
        "e ≠ 0 (away from e = 0, where G jumps by 4ζ√ρ: ṡ = ė2 + f2' holds only there; across e = 0 the sliding variable is discontinuous)",
    )
    altitude = channels == ("z",)
    eq = ("35", "36", "38", "40") if altitude else ("63", "64", "66")
    k = r.index % s.n
    names = ("z", "phi", "theta", "psi")
    cid = "control_law.40" if altitude else "control_law.64"
    return Check(
        cid,
        eq,
        (
            "substituting (36) into ṡ1 = ė_z2 + f2' gives (40): ṡ1 = −ε sig^c1(s1) − e_z1 − â1 sign(s1) − Z̃2"
            if altitude
            else "substituting (64) into ṡ2i gives the analogue of (40): ṡ2i = −ε2i sig^c2i(s2i) − e_ι1i − â2i sign(s2i) − Z̃4i"
        ),
        "ad-vs-closed-form",
        verdict,
        "paper",
        {
            SUMMARY: f"max scaled residual {residual_text(r.worst)} over {s.n} closed-loop points × {len(channels)} channel(s); "
            f"jump of s across e = 0: {jumps[0][0]:.3g} = 4ζ√ρ",
            RESIDUAL: "(∂s/∂x · ẋ + ∂s/∂t, our sealed ODE) − (−ε sig^c(s) − e − â sign(s) − (Ẑ − Z))",
            MAX_RESIDUAL: r.worst,
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: domain_text(s),
            SAMPLES: s.n * len(channels),
            SEED: seed,
            "channels": list(channels),
            "jump_across_e_zero": [{"channel": c, "jump": exact(j), "four_zeta_sqrt_rho": exact(f)} for c, (j, f) in zip(channels, jumps)],
            "filter_derivative": "β̇_f in (36) is the filter's own right-hand side (32); with it ė_z2 = ẋ2 − β̇_f exactly",
            COUNTEREXAMPLE: None
            if ok
            else {
                "t": exact(s.t[k]),
                "channel": names[rows[r.index // s.n]],
                "x": [exact(v) for v in s.x[:, k]],
                "p": [exact(v) for v in s.p[:, k]],
            },
        },
        cond,
    )


def check_closed_loop_attitude(
    res: Resources, sign_ztilde: float = -1.0, exponent: tuple[str, str] = ("c1", "c2"), seed: int = 92
) -> Check:
    return check_closed_loop(res, ("phi", "theta", "psi"), sign_ztilde, exponent, seed)
