"""The FTDSC baseline (``kind = "ftdsc"``): a RECONSTRUCTION of reference [14]; see :data:`DESCRIPTION`."""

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
from workbench.control.primitives import sig
from workbench.model.parameters import POSITIVE, UNIT_OPEN

# What the baseline is, as the reproduction report prints it (data, so it survives ``python -OO``).
DESCRIPTION = """The FTDSC baseline (``kind = "ftdsc"``): a RECONSTRUCTION of reference [14].

Li, Ban, Gong, Xiao, Trans. Inst. Meas. Control 42 (2020) 2956-2968 is not
available here.  What Niu et al. say of it fixes the structure (docs/paper-readings.md):
the same finite-time virtual control (31)/(60); a first-order low-pass DSC
filter whose error only converges to a neighbourhood (Remark 3) instead of
the finite-time filter; a plain dynamic surface ``s = e2`` (no nonsingular
terminal term); no adaptive term; an observer that is not finite-time: a
linear ESO of the rate channel with bandwidth ``omega`` (poles at ``-omega``).

Per channel (z, phi, theta, psi), with drift ``A0`` and input gain ``B`` of (14)/(50)::

    e1 = y1 - yd                       alpha = yd' - l sig^c(e1)           (31)/(60)
    tau xf' = alpha - xf               e2 = y2 - xf                         first-order DSC filter
    z1' = z2 + 2 omega (y2 - z1) + A0 + B u,   z2' = omega^2 (y2 - z1)      linear ESO
    u = -(1/B) [A0 + z2 - xf' + eps sig^c(e2) + e1]
"""

RECONSTRUCTED = "reconstruction of [14] (not printed; studies/paper.toml)"

PAIRS: tuple[GainPair, ...] = (
    GainPair("l", "l1", "l2", 1.0, (1.0, 1.0, 1.0), POSITIVE, "-", "virtual-control gain", "(31)", "(60)", RECONSTRUCTED, RECONSTRUCTED),
    GainPair("c", "c1", "c2", 0.8, (0.9, 0.9, 0.8), UNIT_OPEN, "-", "virtual-control and reaching exponent", "(31)", "(60)"),
    GainPair(
        "tau",
        "tau1",
        "tau2",
        0.05,
        (0.05, 0.05, 0.05),
        POSITIVE,
        "s",
        "DSC filter time constant",
        "[14]",
        "[14]",
        RECONSTRUCTED,
        RECONSTRUCTED,
    ),
    GainPair("eps", "eps", "eps2", 0.5, (2.0, 5.0, 1.0), POSITIVE, "-", "reaching gain", "(36)", "(64)"),
    GainPair(
        "omega",
        "omega1",
        "omega2",
        3.0,
        (3.0, 3.0, 3.0),
        POSITIVE,
        "rad/s",
        "linear ESO bandwidth",
        "[14]",
        "[14]",
        RECONSTRUCTED,
        RECONSTRUCTED,
    ),
)

STATES = ChannelStates(altitude=("Z1hat", "Z2hat", "beta_f"), attitude=("Z3hat", "Z4hat", "alpha_f"))


class Ftdsc:
    """Finite-time DSC with a first-order filter and a linear ESO (reconstructed baseline)."""

    kind = "ftdsc"
    label = "FTDSC (reconstruction)"
    gain_specs = pair_specs(PAIRS)
    conditions = ()
    state_names = STATES.names
    shared_gains: tuple[str, ...] = ()
    kinks = True  # sig^c in the virtual control and the reaching law

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        k = {p.key: stacked(ctx.gains, p.altitude, p.attitude) for p in PAIRS}
        zhat, dhat, xf = STATES.split(xc)
        y1, y2 = ctx.y1, ctx.y2
        drift, gain = ctx.drift_and_gain()

        e1 = y1 - ctx.ref
        virtual = ctx.ref_dot - k["l"] * sig(e1, k["c"], ctx.smoothing)
        xf_dot = (virtual - xf) / k["tau"]
        e2 = y2 - xf
        u = -(drift + dhat - xf_dot + k["eps"] * sig(e2, k["c"], ctx.smoothing) + e1) / gain

        innovation = y2 - zhat
        zhat_dot = dhat + 2 * k["omega"] * innovation + drift + gain * u
        dhat_dot = k["omega"] ** 2 * innovation
        signals = {
            ESTIMATE: dhat,
            SLIDING: e2,
            "eso_err": -innovation,
            "virtual": virtual,
            "filter_err": xf - virtual,
            "filter_dot": xf_dot,
        }
        return ControlLaw(u=u, state_dot=STATES.pack([zhat_dot, dhat_dot, xf_dot]), signals=signals)
