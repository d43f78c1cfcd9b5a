"""Independent plain-numpy reference of the reconstructed FTDSC baseline closed loop.

The FTDSC scheme of the paper's reference [14] is not available; the package's
``kind = "ftdsc"`` controller is a RECONSTRUCTION (see ``studies/paper.toml``,
section ``[baseline]``).  This module implements that reconstruction from its
written equations, for the four channels ``c in (z, phi, theta, psi)`` at once
(one vectorised code path; ``y1 = [z, phi, theta, psi]``, ``y2`` their rates,
``yd, yd_dot`` the reference and its derivative)::

    drift   A0 = -g - k3/m zdot                  (altitude)
            A0 = -(1/J_i) k_{4+i} xi1_i rate_i    (attitude axis i; nominal J)
    gain    B  = cos(phi) cos(theta) / m          (altitude)
            B  = (1/J_i) xi2_i                    (attitude), xi1 = [l, l, 1], xi2 = [l, l, c]
    e1      = y1 - yd
    alpha   = yd_dot - l sig^c(e1)                (virtual control)
    xf'     = (alpha - xf) / tau                  (first-order DSC filter)
    e2      = y2 - xf
    u       = -(1/B) (A0 + z2 - xf' + eps sig^c(e2) + e1)
    z1'     = z2 + 2 omega (y2 - z1) + A0 + B u   (linear ESO on y2)
    z2'     = omega^2 (y2 - z1)

Gains: altitude scalars ``l1 c1 tau1 eps omega1``; per attitude axis
(length 3, ``[phi, theta, psi]``, or a scalar broadcast) ``l2 c2 tau2 eps2 omega2``.

The plant (1) and ``sig`` are reused from
``tests/reference_numpy.py`` (itself independent of ``workbench``); this
module imports nothing from the ``workbench`` package it cross-checks.

Closed-loop state layout (24 entries)::

    0..11   x y z xdot ydot zdot phi theta psi phidot thetadot psidot
    12..14  Z1hat Z2hat beta_f                 (altitude: z1, z2, xf)
    15..17  Z3hat   [phi, theta, psi]          (attitude z1)
    18..20  Z4hat   [phi, theta, psi]          (attitude z2)
    21..23  alpha_f [phi, theta, psi]          (attitude xf)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
import reference_numpy as ref
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Reference = Callable[[float], tuple[ArrayLike, ArrayLike]]
Disturbance = Callable[[float], ArrayLike]

N_PLANT = 12
N_STATE = 24

PLANT = slice(0, 12)
# Plant indices of the four channels' outputs and rates: z, phi, theta, psi.
Y1_INDEX = np.array([2, 6, 7, 8])
Y2_INDEX = np.array([5, 9, 10, 11])
# Controller-state indices, per role, over the four channels (altitude first).
Z1_INDEX = np.array([12, 15, 16, 17])  # Z1hat, Z3hat[phi, theta, psi]
Z2_INDEX = np.array([13, 18, 19, 20])  # Z2hat, Z4hat[phi, theta, psi]
XF_INDEX = np.array([14, 21, 22, 23])  # beta_f, alpha_f[phi, theta, psi]

# Gain names per role: (altitude scalar, attitude per-axis).
GAIN_KEYS: dict[str, tuple[str, str]] = {
    "l": ("l1", "l2"),
    "c": ("c1", "c2"),
    "tau": ("tau1", "tau2"),
    "eps": ("eps", "eps2"),
    "omega": ("omega1", "omega2"),
}


@dataclass(frozen=True)
class ChannelGains:
    """FTDSC gains as 4-vectors over ``(z, phi, theta, psi)``."""

    l: FloatArray  # noqa: E741 -- the paper's symbol
    c: FloatArray
    tau: FloatArray
    eps: FloatArray
    omega: FloatArray


def channel_gains(gains: Mapping[str, object]) -> ChannelGains:
    """Stack the altitude scalar and the three attitude values of every role."""
    kind = gains.get("kind", "ftdsc")
    if kind != "ftdsc":
        raise ValueError(f"reference implements only kind 'ftdsc', got {kind!r}")
    values: dict[str, FloatArray] = {}
    for role, (alt_key, att_key) in GAIN_KEYS.items():
        alt = float(gains[alt_key])  # type: ignore[arg-type]
        att = np.broadcast_to(np.asarray(gains[att_key], dtype=float), (3,))
        values[role] = np.concatenate([[alt], att]).astype(float)
    return ChannelGains(**values)


def drift_and_gain(x: FloatArray, plant: Mapping[str, float]) -> tuple[FloatArray, FloatArray]:
    """``A0`` and ``B`` of the four channels at plant state ``x`` (nominal inertia)."""
    m = plant["m"]
    inertia = np.array([plant["J1"], plant["J2"], plant["J3"]], dtype=float)
    damping = np.array([plant["k4"], plant["k5"], plant["k6"]], dtype=float)
    xi1 = np.array([plant["l"], plant["l"], 1.0])
    xi2 = np.array([plant["l"], plant["l"], plant["c"]], dtype=float)
    phi, theta = x[6], x[7]
    rates = x[9:12]
    a0 = np.concatenate([[-plant["g"] - plant["k3"] / m * x[5]], -damping * xi1 * rates / inertia])
    b = np.concatenate([[np.cos(phi) * np.cos(theta) / m], xi2 / inertia])
    return a0, b


@dataclass(frozen=True)
class ControllerOutput:
    """Controls ``[uF, u1, u2, u3]`` and controller-state derivatives, each over the 4 channels."""

    u: FloatArray
    d_z1: FloatArray
    d_z2: FloatArray
    d_xf: FloatArray


def ftdsc_controller(
    x: FloatArray,
    yd: FloatArray,
    yd_dot: FloatArray,
    gains: Mapping[str, object],
    plant: Mapping[str, float],
) -> ControllerOutput:
    """Virtual control, DSC filter, control law and linear ESO of all four channels."""
    g = channel_gains(gains)
    y1, y2 = x[Y1_INDEX], x[Y2_INDEX]
    z1, z2, xf = x[Z1_INDEX], x[Z2_INDEX], x[XF_INDEX]
    a0, b = drift_and_gain(x, plant)

    e1 = y1 - yd
    alpha = yd_dot - g.l * ref.sig(e1, g.c)
    xf_dot = (alpha - xf) / g.tau
    e2 = y2 - xf
    u = -(a0 + z2 - xf_dot + g.eps * ref.sig(e2, g.c) + e1) / b

    eso_err = y2 - z1
    d_z1 = z2 + 2.0 * g.omega * eso_err + a0 + b * u
    d_z2 = g.omega**2 * eso_err
    return ControllerOutput(u=u, d_z1=d_z1, d_z2=d_z2, d_xf=xf_dot)


def pad_state(x: ArrayLike) -> FloatArray:
    """Return a 24-vector; a 12-vector (plant only) gets zero controller states."""
    x_arr = np.asarray(x, dtype=float).ravel()
    if x_arr.size == N_STATE:
        return x_arr.copy()
    if x_arr.size == N_PLANT:
        return np.concatenate([x_arr, np.zeros(N_STATE - N_PLANT)])
    raise ValueError(f"state must have length {N_PLANT} or {N_STATE}, got {x_arr.size}")


def _evaluate(
    t: float, x: ArrayLike, gains: Mapping[str, object], plant: Mapping[str, float], reference: Reference
) -> tuple[FloatArray, ControllerOutput]:
    xs = pad_state(x)
    ref_val, ref_der = reference(t)
    yd = np.asarray(ref_val, dtype=float).ravel()
    yd_dot = np.asarray(ref_der, dtype=float).ravel()
    if yd.size != 4 or yd_dot.size != 4:
        raise ValueError("reference(t) must return two length-4 arrays (z, phi, theta, psi)")
    return xs, ftdsc_controller(xs, yd, yd_dot, gains, plant)


def controls(
    t: float,
    x: ArrayLike,
    gains: Mapping[str, object],
    plant: Mapping[str, float],
    reference: Reference,
    disturbance: Disturbance | None = None,
) -> FloatArray:
    """Controls ``[uF, u1, u2, u3]`` at one point (``disturbance`` is unused by the controller)."""
    return _evaluate(t, x, gains, plant, reference)[1].u


def closed_loop_rhs(
    t: float,
    x: ArrayLike,
    gains: Mapping[str, object],
    plant: Mapping[str, float],
    reference: Reference,
    disturbance: Disturbance,
) -> FloatArray:
    """Time derivative of the 24-entry closed-loop state (plant (1) + FTDSC)."""
    xs, out = _evaluate(t, x, gains, plant, reference)
    dist = np.asarray(disturbance(t), dtype=float).ravel()
    if dist.size != 9:
        raise ValueError(f"disturbance(t) must have length 9, got {dist.size}")
    dx = np.empty(N_STATE)
    dx[PLANT] = ref.plant_rhs(xs[PLANT], out.u, plant, dist)
    dx[Z1_INDEX] = out.d_z1
    dx[Z2_INDEX] = out.d_z2
    dx[XF_INDEX] = out.d_xf
    return dx


def simulate_reference(
    x0: ArrayLike,
    gains: Mapping[str, object],
    plant: Mapping[str, float],
    reference: Reference,
    disturbance: Disturbance,
    duration: float,
    dt: float,
) -> FloatArray:
    """Classical fixed-step RK4 of :func:`closed_loop_rhs`.

    ``t_k = k dt``, ``N = round(duration / dt)``; returns shape ``(N + 1, 24)``
    with row 0 equal to (padded) ``x0``.  The controller is evaluated at every stage.
    """

    def rhs(t: float, x: FloatArray) -> FloatArray:
        return closed_loop_rhs(t, x, gains, plant, reference, disturbance)

    return ref.rk4_loop(rhs, pad_state(x0), round(duration / dt), dt)
