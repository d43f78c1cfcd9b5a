"""The controller of the paper (``kind = "ntsm-dsc"``), sections 3.1-3.4.

Finite-time ESO (20)/(56), virtual control (31)/(60) as corrected in
docs/paper-readings.md, finite-time filter (32)/(61), nonsingular terminal sliding variable
(35)/(63), control law (36)/(64) and adaptive law (37)/(65).  Altitude and
the three attitude axes have the same structure and run as one code path
over the channel index (z, phi, theta, psi).
"""

from __future__ import annotations

import casadi as ca

from workbench.control.base import (
    ESTIMATE,
    SLIDING,
    ChannelStates,
    ControlContext,
    ControlLaw,
    GainPair,
    pair_specs,
    stacked,
)
from workbench.control.primitives import Width, magnitude, nts_slope, nts_term, sig, sign
from workbench.model.parameters import FILTER_EXPONENT, POSITIVE, UNIT_OPEN, Condition, ParamSpec

CHOSEN = "not given in the paper; mirrors the altitude value (studies/paper.toml)"
CHOSEN_FILTER = (
    "not given in the paper; the linearised outer loop s^3 + l3 s^2 + (l4 + l2 l3) s + l2 l4 is Hurwitz with margin (studies/paper.toml)"
)


PAIRS: tuple[GainPair, ...] = (
    GainPair("ra", "r1", "r3", 2.0, (2.0, 1.0, 0.6), POSITIVE, "-", "ESO nonlinear gain", "(20)", "(56)"),
    GainPair("rb", "r2", "r4", 0.02, (0.05, 0.5, 0.2), POSITIVE, "-", "ESO switching gain", "(20)", "(56)"),
    GainPair("b", "b1", "b3", 0.9, (0.8, 0.8, 0.8), UNIT_OPEN, "-", "ESO exponent", "(20)", "(56)"),
    GainPair("La", "L1", "L3", 1.0, (1.0, 1.0, 1.0), POSITIVE, "1/s", "ESO linear gain", "(20)", "(56)", CHOSEN),
    GainPair("Lb", "L2", "L4", 0.2, (0.2, 0.2, 0.2), POSITIVE, "1/s^2", "ESO linear gain", "(20)", "(56)", CHOSEN),
    GainPair("l", "l1", "l2", 1.0, (1.0, 1.0, 1.0), POSITIVE, "-", "virtual-control gain", "(31)", "(60)", CHOSEN),
    GainPair("c", "c1", "c2", 0.8, (0.9, 0.9, 0.8), UNIT_OPEN, "-", "virtual-control and reaching exponent", "(31)", "(60)"),
    GainPair("lam_a", "lambda1", "lambda3", 0.2, (2.0, 2.0, 2.0), POSITIVE, "-", "filter gain", "(32)", "(61)", CHOSEN_FILTER),
    GainPair("lam_b", "lambda2", "lambda4", 0.3, (1.0, 1.0, 1.0), POSITIVE, "-", "filter gain", "(32)", "(61)", CHOSEN_FILTER),
    GainPair("p", "p1", "p3", 0.6, (0.6, 0.6, 0.6), FILTER_EXPONENT, "-", "filter exponent (p2 = 2 p1 - 1)", "(32)", "(61)", CHOSEN),
    GainPair("eps", "eps", "eps2", 0.5, (2.0, 5.0, 1.0), POSITIVE, "-", "reaching gain", "(36)", "(64)"),
    GainPair("m", "m1", "m2", 0.1, (0.1, 0.1, 0.1), POSITIVE, "-", "adaptive gain", "(37)", "(65)", CHOSEN),
    GainPair("n", "n1", "n2", 0.1, (0.1, 0.1, 0.1), POSITIVE, "1/s", "adaptive leakage", "(37)", "(65)", CHOSEN),
)

SHARED: tuple[ParamSpec, ...] = (
    ParamSpec("zeta", 1e-4, "-", POSITIVE, "NTSM coefficient, all channels", "eq. (15), §4.1"),
    ParamSpec("rho", 1e-4, "-", POSITIVE, "NTSM regulariser, all channels", "eq. (15), §4.1"),
)


STATES = ChannelStates(
    altitude=("Z1hat", "Z2hat", "beta_f", "varphi1", "a1hat"),
    attitude=("Z3hat", "Z4hat", "alpha_f", "varphi2", "a2hat"),
)


def filter_rhs(
    xf: ca.SX, varphi: ca.SX, target: ca.SX, lam_a: ca.SX | float, lam_b: ca.SX | float, p: ca.SX | float, delta: Width = None
) -> tuple[ca.SX, ca.SX]:
    """Finite-time filter (32)/(61): ``xf`` tracks ``target``, ``xf'`` its derivative; exponent ``2p - 1`` derived."""
    err = xf - target
    return varphi - lam_a * sig(err, p, delta), -lam_b * sig(err, 2 * p - 1, delta)


def eso_rhs(
    zhat: ca.SX, dhat: ca.SX, measured: ca.SX, known: ca.SX, ra: ca.SX, rb: ca.SX, b: ca.SX, La: ca.SX, Lb: ca.SX, delta: Width = None
) -> tuple[ca.SX, ca.SX]:
    """Finite-time ESO (20)/(56) of ``measured' = known + d``: ``zhat`` tracks ``measured``, ``dhat`` the disturbance."""
    err = zhat - measured
    return dhat - ra * sig(err, b, delta) - La * err + known, -rb * sign(err, delta) - Lb * err


class NtsmDsc:
    """NTSM + finite-time DSC with finite-time ESO (the proposed scheme)."""

    kind = "ntsm-dsc"
    label = "proposed (ntsm-dsc)"
    gain_specs = SHARED + pair_specs(PAIRS)
    conditions = (
        Condition("L1^2 >= 4*L2", ("L1", "L2"), lambda a, b: a * a >= 4 * b, "eq. (22)"),
        Condition("L3^2 > 4*L4", ("L3", "L4"), lambda a, b: a * a > 4 * b, "eq. (58)", per_axis=True),
    )
    state_names = STATES.names
    shared_gains = tuple(spec.name for spec in SHARED)  # G(e) of every channel
    kinks = True  # sign(), sig^b and |x| in the ESO, the filter, the reaching and the adaptive laws

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        k = {p.key: stacked(ctx.gains, p.altitude, p.attitude) for p in PAIRS}
        zeta, rho, dl = ctx.gains["zeta"], ctx.gains["rho"], ctx.smoothing
        zhat, dhat, xf, varphi, ahat = STATES.split(xc)
        y1, y2 = ctx.y1, ctx.y2
        drift, gain = ctx.drift_and_gain()

        # ESO variable (15)/(51) from measured states and its model part (18)/(54)
        s_meas = y2 + nts_term(y1, zeta, rho, dl)
        model = y2 * nts_slope(y1, zeta, rho, dl) + drift  # A1 = f2 + drift
        ztil = zhat - s_meas

        # virtual control (31)/(60) and finite-time filter (32)/(61)
        e1 = y1 - ctx.ref
        e1_dot = y2 - ctx.ref_dot
        virtual = ctx.ref_dot - k["l"] * sig(e1, k["c"], dl)
        ferr = xf - virtual
        xf_dot, varphi_dot = filter_rhs(xf, varphi, virtual, k["lam_a"], k["lam_b"], k["p"], dl)

        # sliding variable (35)/(63), f2' (38)/(66), control law (36)/(64)
        s = y2 - xf + nts_term(e1, zeta, rho, dl)
        f2_prime = e1_dot * nts_slope(e1, zeta, rho, dl)
        bracket = drift + dhat - xf_dot + f2_prime + k["eps"] * sig(s, k["c"], dl) + e1 + ahat * sign(s, dl)
        u = -bracket / gain

        # ESO (20)/(56) and adaptive law (37)/(65)
        zhat_dot, dhat_dot = eso_rhs(zhat, dhat, s_meas, model + gain * u, k["ra"], k["rb"], k["b"], k["La"], k["Lb"], dl)
        ahat_dot = k["m"] * magnitude(s, dl) - k["n"] * ahat

        signals = {
            ESTIMATE: dhat,
            SLIDING: s,
            "eso_err": ztil,
            "virtual": virtual,
            "filter_err": ferr,
            "filter_dot": xf_dot,
            "adaptive": ahat,
        }
        return ControlLaw(u=u, state_dot=STATES.pack([zhat_dot, dhat_dot, xf_dot, varphi_dot, ahat_dot]), signals=signals)
