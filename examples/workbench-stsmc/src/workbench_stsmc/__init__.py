"""A super-twisting sliding-mode controller (``kind = "stsmc"``): a workbench plug-in.

It uses only the workbench's public API (``workbench.control``) and is found through its
entry point (``pyproject.toml``).  Per channel (z, phi, theta, psi), with the drift ``A0``
and input gain ``B`` of the workbench's model (``ctx.drift_and_gain()``)::

    e1 = y1 - yd,  e2 = y2 - yd',  s = e2 + lam e1                 sliding surface
    w  = -a sig^(1/2)(s) - kl s + v,   v' = -b sign(s)              super-twisting (Levant 1993)
    u  = (w - A0 - lam e2 + yd'') / B

so that ``s' = w + d``: on ``s = 0`` the integral term ``v`` cancels the lumped disturbance
``d``, and ``-v`` is the disturbance estimate (the signal ``est``).  Levant's recommended
gains ``a = 1.5 sqrt(L)``, ``b = 1.1 L`` for ``|d'| <= L`` meet ``a^2 >= 2 b``; the plug-in
declares that ratio as its condition (a conservative design rule, not a convergence proof).
"""

from __future__ import annotations

import casadi as ca

from workbench.control import (
    ESTIMATE,
    POSITIVE,
    SLIDING,
    ChannelStates,
    Condition,
    ControlContext,
    ControlLaw,
    ParamSpec,
    sig,
)

__version__ = "0.1.0"

SOURCE = "workbench-stsmc example; Levant 1993 super-twisting"
SQRT_HALF = 0.5  # the super-twisting exponent of |s|

ALTITUDE: tuple[ParamSpec, ...] = (
    ParamSpec("lam_z", 1.0, "1/s", POSITIVE, "altitude surface slope", SOURCE),
    ParamSpec("a_z", 1.5, "m^0.5/s^1.5", POSITIVE, "altitude super-twisting root gain", SOURCE),
    ParamSpec("b_z", 1.0, "m/s^3", POSITIVE, "altitude super-twisting integral gain", SOURCE),
    ParamSpec("kl_z", 1.0, "1/s", POSITIVE, "altitude linear reaching gain", SOURCE),
)
ATTITUDE: tuple[ParamSpec, ...] = (
    ParamSpec("lam_att", (2.0, 2.0, 2.0), "1/s", POSITIVE, "attitude surface slope", SOURCE, per_axis=True),
    ParamSpec("a_att", (1.5, 1.5, 1.5), "rad^0.5/s^1.5", POSITIVE, "attitude super-twisting root gain", SOURCE, per_axis=True),
    ParamSpec("b_att", (1.0, 1.0, 1.0), "rad/s^3", POSITIVE, "attitude super-twisting integral gain", SOURCE, per_axis=True),
    ParamSpec("kl_att", (2.0, 2.0, 2.0), "1/s", POSITIVE, "attitude linear reaching gain", SOURCE, per_axis=True),
)
RATIO = "a^2 >= 2*b (Levant's a = 1.5 sqrt(L), b = 1.1 L meet it)"

STATES = ChannelStates(altitude=("v_z",), attitude=("v_att",))


class SuperTwisting:
    """Super-twisting sliding-mode control of altitude and attitude, with a linear reaching term."""

    kind = "stsmc"
    label = "super-twisting SMC (plug-in)"
    gain_specs = ALTITUDE + ATTITUDE
    conditions = (
        Condition("a_z^2 >= 2*b_z", ("a_z", "b_z"), lambda a, b: a * a >= 2 * b, RATIO),
        Condition("a_att^2 >= 2*b_att", ("a_att", "b_att"), lambda a, b: a * a >= 2 * b, RATIO, per_axis=True),
    )
    state_names = STATES.names

    def law(self, ctx: ControlContext, xc: ca.SX) -> ControlLaw:
        g = ctx.gains
        lam, a, b, kl = (ca.vertcat(g[f"{q}_z"], g[f"{q}_att"]) for q in ("lam", "a", "b", "kl"))
        (v,) = STATES.split(xc)
        drift, gain = ctx.drift_and_gain()
        ref_ddot = ca.jacobian(ctx.ref_dot, ctx.t)

        e1 = ctx.y1 - ctx.ref
        e2 = ctx.y2 - ctx.ref_dot
        s = e2 + lam * e1
        w = -a * sig(s, SQRT_HALF) - kl * s + v
        u = (w - drift - lam * e2 + ref_ddot) / gain
        v_dot = -b * ca.sign(s)
        return ControlLaw(u=u, state_dot=STATES.pack([v_dot]), signals={ESTIMATE: -v, SLIDING: s})
