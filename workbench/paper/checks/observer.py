"""ESO error dynamics (21)/(57) derived from the plant-side model (19)/(55) and the observer (20)/(56).

The observer is our :func:`~workbench.control.ntsm_dsc.eso_rhs`, evaluated on
symbols; ``d/dt Z̃ = d/dt Ẑ − d/dt Z`` is formed symbolically and compared
with the printed right-hand side of (21)/(57) at random points.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.control.ntsm_dsc import eso_rhs
from workbench.control.primitives import sig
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

# (Z̃1, Z̃2, Ż2, r_a, r_b, b, L_a, L_b) -> (d/dt Z̃1, d/dt Z̃2), the claimed error dynamics.
ErrorRhs = Callable[..., tuple[ca.SX, ca.SX]]
N = smp.DEFAULT_SAMPLES


def error_rhs_printed(z1: ca.SX, z2: ca.SX, w: ca.SX, ra: ca.SX, rb: ca.SX, b: ca.SX, la: ca.SX, lb: ca.SX) -> tuple[ca.SX, ca.SX]:
    """(21)/(57) as printed: Z̃1' = Z̃2 − r sig^b(Z̃1) − L Z̃1, Z̃2' = −r' sign(Z̃1) − L' Z̃1 − Ż2."""
    return z2 - ra * sig(z1, b) - la * z1, -rb * ca.sign(z1) - lb * z1 - w


@dataclass(frozen=True)
class Channel:
    check_id: str
    equations: tuple[str, ...]
    names: tuple[str, str, str, str, str]  # r_a, r_b, b, L_a, L_b as printed
    states: tuple[str, str]


ALTITUDE = Channel("observer.error_dynamics_21", ("19", "20", "21"), ("r1", "r2", "b1", "L1", "L2"), ("Z1", "Z2"))
ATTITUDE = Channel("observer.error_dynamics_57", ("55", "56", "57"), ("r3i", "r4i", "b3", "L3i", "L4i"), ("Z3i", "Z4i"))


def check_error_dynamics(res: Resources, channel: Channel = ALTITUDE, claimed: ErrorRhs = error_rhs_printed, seed: int = 41) -> Check:
    zhat, dhat, z1, z2, known, w = (ca.SX.sym(n) for n in ("Zhat1", "Zhat2", "Z1", "Z2", "A_plus_Bu", "Z2dot"))
    gains = [ca.SX.sym(n) for n in channel.names]
    zhat_dot, dhat_dot = eso_rhs(zhat, dhat, z1, known, *gains)  # (20)/(56), Z1 measured
    z1_dot, z2_dot = known + z2, w  # (19)/(55)
    derived = ca.vertcat(zhat_dot - z1_dot, dhat_dot - z2_dot)
    printed = ca.vertcat(*claimed(zhat - z1, dhat - z2, w, *gains))
    residual = derived - printed
    f = ca.Function("resid", [zhat, dhat, z1, z2, known, w, *gains], [residual, derived])
    gen = smp.rng(seed)
    cols = {
        "Zhat1": smp.signed_log(gen, N, -6, 2),
        "Zhat2": gen.normal(0, 3, N),
        "Z1": gen.normal(0, 3, N),
        "Z2": gen.normal(0, 3, N),
        "A_plus_Bu": gen.normal(0, 10, N),
        "Z2dot": gen.normal(0, 1, N),
    }
    cols["Zhat1"] = cols["Z1"] + cols["Zhat1"]  # Z̃1 over many decades, both signs
    for n_, (lo, hi) in zip(channel.names, ((1e-3, 10), (1e-3, 10), (0.05, 0.95), (1e-2, 10), (1e-2, 10))):
        cols[n_] = smp.log_uniform(gen, N, lo, hi) if n_[0] != "b" else gen.uniform(lo, hi, N)
    resid, der = smp.batch(f, list(cols.values()))
    scale = 1 + np.abs(der).max(axis=0)
    worst = np.max(np.abs(resid), axis=0) / scale
    k = int(np.argmax(worst))
    ok = bool(worst[k] <= smp.IDENTITY_RTOL)
    verdict, cond = decide(ok)
    s1, s2 = channel.states
    return Check(
        channel.check_id,
        channel.equations,
        f"with {s1} = s measured and Ż{s1[1:]} = A + Bu + {s2}, Ż{s2[1:]} = ḋ (19)/(55), the ESO (20)/(56) gives "
        f"Z̃' = (Z̃2 − r sig^b(Z̃1) − L Z̃1, −r' sign(Z̃1) − L' Z̃1 − Ż2) exactly, Z̃ = Ẑ − Z",
        "symbolic",
        verdict,
        "paper",
        {
            SUMMARY: f"max scaled residual {residual_text(worst[k])} over {N} points (eso_rhs on symbols)",
            RESIDUAL: smp.expression_text(residual),
            MAX_RESIDUAL: float(worst[k]),
            TOLERANCE: smp.IDENTITY_RTOL,
            DOMAIN: "Z, Ẑ2, ḋ, A+Bu normal; Z̃1 = ±10^U(-6, 2); r, L log-uniform, b ∈ (0.05, 0.95)",
            SAMPLES: N,
            SEED: seed,
            COUNTEREXAMPLE: None if ok else smp.at(cols, k),
        },
        cond,
    )


def check_error_dynamics_attitude(res: Resources, claimed: ErrorRhs = error_rhs_printed, seed: int = 42) -> Check:
    return check_error_dynamics(res, ATTITUDE, claimed, seed)


def eso_error_rhs(z1: ca.SX, z2: ca.SX, w: ca.SX, ra: ca.SX, rb: ca.SX, b: ca.SX, la: ca.SX, lb: ca.SX) -> tuple[ca.SX, ca.SX]:
    """The error dynamics *derived* from our eso_rhs and (19): Ẑ − Z with Z1 = 0, Z2 = 0, A + Bu = 0, Ż2 = w.

    (The derivation does not depend on Z, A + Bu: that is check observer.error_dynamics_21.)
    """
    zhat_dot, dhat_dot = eso_rhs(z1, z2, ca.SX(0), ca.SX(0), ra, rb, b, la, lb)
    return zhat_dot, dhat_dot - w
