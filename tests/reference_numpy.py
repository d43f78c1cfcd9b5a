"""Independent plain-numpy reference of the quadrotor NTSM-DSC closed loop.

Paper: Niu, Ban, Zhang, Gong, Yu, "Nonsingular Terminal Sliding Mode Based
Finite-Time Dynamic Surface Control for a Quadrotor UAV", Algorithms 2021, 14,
315.  Equation numbers below are the paper's.  The formulas are implemented as
printed, with the corrections of the reading notes (``docs/paper-readings.md``):

* the sliding term of (11), (15), (35), (51), (63) is read as
  ``G(e) = 2 zeta sqrt(rho + |arctan e|) (1 + e^2) sign(e)``;
* (31) is read as ``beta = zd_dot - l1 sig^{c1}(e_z1)``;
* the left-hand sides of (20), (32), (37), (56), (61), (65) are time
  derivatives;
* the attitude plant carries the inertia uncertainty, ``(J_i + dJ_i) yddot_i =
  -k_{4+i} xi1_i ydot_i + d_{4+i} + xi2_i u_i``, which the controller does not
  know (it uses the nominal ``f3 = 1/J_i``).

``f2`` / ``f2'`` are evaluated by the printed two-branch closed forms (17),
(38), (53), (66) -- not by differentiating ``G`` -- with value 0 when the
argument is exactly 0.

This module depends on numpy and the standard library only.  It deliberately
shares no code with the ``workbench`` package it is meant to cross-check and
imports nothing from it; the benchmarks time it as their numpy baseline
(``benchmarks/reference.py``).

Closed-loop state layout (32 entries)::

    0..11   x y z xdot ydot zdot phi theta psi phidot thetadot psidot
    12..16  Z1hat Z2hat beta_f varphi1 a1hat               (altitude)
    17..19  Z3hat   [phi, theta, psi]                      (attitude, per axis)
    20..22  Z4hat   [phi, theta, psi]
    23..25  alpha_f [phi, theta, psi]
    26..28  varphi2 [phi, theta, psi]
    29..31  a2hat   [phi, theta, psi]
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

# A gain as the callers give it: a number, or three numbers (phi, theta, psi) for a per-axis gain.
_Gain = float | Sequence[float]


def _scalar(v: _Gain) -> float:
    if isinstance(v, Sequence):
        raise TypeError(f"a scalar gain was expected, got {v!r}")
    return float(v)


__all__ = [
    "ALT_CTRL",
    "ANG",
    "ATT_CTRL",
    "N_PLANT",
    "N_STATE",
    "PLANT",
    "POS",
    "RATE",
    "VEL",
    "ChannelGains",
    "ChannelOutput",
    "Disturbance",
    "FloatArray",
    "G",
    "Reference",
    "adaptive_rhs",
    "altitude_channel",
    "attitude_channel",
    "closed_loop_rhs",
    "controls",
    "eso_rhs",
    "f2_closed_form",
    "filter_rhs",
    "ntsm_dsc_channel",
    "ntsm_dsc_law",
    "pad_state",
    "plant_rhs",
    "rk4_loop",
    "sig",
    "simulate_reference",
]

FloatArray = NDArray[np.float64]
Reference = Callable[[float], tuple[ArrayLike, ArrayLike]]
Disturbance = Callable[[float], ArrayLike]

N_PLANT = 12
N_STATE = 32

# Slices of the closed-loop state vector.
PLANT = slice(0, 12)
POS = slice(0, 3)
VEL = slice(3, 6)
ANG = slice(6, 9)
RATE = slice(9, 12)
ALT_CTRL = slice(12, 17)  # Z1hat, Z2hat, beta_f, varphi1, a1hat
ATT_CTRL = slice(17, 32)  # 5 blocks of 3: Z3hat, Z4hat, alpha_f, varphi2, a2hat

# Keys of the gains dict: (altitude key, attitude key) per role in the
# shared channel structure (ESO gains, virtual law, filter, control, adaptation).
_ROLE_KEYS: tuple[tuple[str, str, str], ...] = (
    # role,     altitude, attitude
    ("r_a", "r1", "r3"),
    ("r_b", "r2", "r4"),
    ("b", "b1", "b3"),
    ("L_a", "L1", "L3"),
    ("L_b", "L2", "L4"),
    ("l", "l1", "l2"),
    ("c", "c1", "c2"),
    ("lam_a", "lambda1", "lambda3"),
    ("lam_b", "lambda2", "lambda4"),
    ("p", "p1", "p3"),
    ("eps", "eps", "eps2"),
    ("m", "m1", "m2"),
    ("n", "n1", "n2"),
)


# ---------------------------------------------------------------------------
# Elementary functions
# ---------------------------------------------------------------------------


def sig(x: ArrayLike, b: ArrayLike) -> FloatArray:
    """``sig^b(x) = |x|^b sign(x)`` (Notation, Section 1).

    ``sign(0) = 0`` and ``sig^b(0) = 0`` for every ``b`` (including ``b = 0``,
    where ``sig^0 = sign``, and negative ``b``, which the filter exponent
    ``p2 = 2 p1 - 1`` produces when ``p1 < 1/2``).
    """
    x_arr = np.asarray(x, dtype=float)
    b_arr = np.asarray(b, dtype=float)
    zero = x_arr == 0.0
    safe_abs = np.where(zero, 1.0, np.abs(x_arr))
    return np.where(zero, 0.0, np.sign(x_arr) * safe_abs**b_arr)


def G(e: ArrayLike, zeta: float, rho: float) -> FloatArray:
    """Sliding term ``G(e) = 2 zeta sqrt(rho + |arctan e|) (1 + e^2) sign(e)``.

    Reading of (11), (15), (35), (51), (63) fixed by docs/paper-readings.md (the printed
    ``2 zeta sqrt(rho) + |arctan e| ...`` is an extraction typo).  ``G(0) = 0``
    because ``sign(0) = 0``; ``G`` jumps by ``4 zeta sqrt(rho)`` across 0.
    """
    e_arr = np.asarray(e, dtype=float)
    return 2.0 * zeta * np.sqrt(rho + np.abs(np.arctan(e_arr))) * (1.0 + e_arr**2) * np.sign(e_arr)


def f2_closed_form(e: ArrayLike, edot: ArrayLike, zeta: float, rho: float) -> FloatArray:
    """Two-branch closed form of (17), (38), (53), (66), vectorised.

    As printed::

        e < 0:  zeta edot (1 + 4 e (arctan e - rho)) / sqrt(rho - arctan e)
        e = 0:  0
        e > 0:  zeta edot (1 + 4 e (arctan e + rho)) / sqrt(rho + arctan e)

    (17) uses ``(e, edot) = (x1, x2)``; (38) ``(e_z1, zdot - zd_dot)``;
    (53) ``(y1i, y2i)``; (66) ``(e1i, y2i - yd_dot_i)``.
    """
    e_arr, edot_arr = np.broadcast_arrays(np.asarray(e, dtype=float), np.asarray(edot, dtype=float))
    atan = np.arctan(e_arr)
    # Each branch is evaluated only with a safe square-root argument; the
    # unused branch's value is discarded by np.where.
    neg_rad = np.where(e_arr < 0.0, rho - atan, 1.0)
    pos_rad = np.where(e_arr > 0.0, rho + atan, 1.0)
    neg = zeta * edot_arr * (1.0 + 4.0 * e_arr * (atan - rho)) / np.sqrt(neg_rad)
    pos = zeta * edot_arr * (1.0 + 4.0 * e_arr * (atan + rho)) / np.sqrt(pos_rad)
    return np.where(e_arr < 0.0, neg, np.where(e_arr > 0.0, pos, 0.0))


# ---------------------------------------------------------------------------
# Shared building blocks of the two channels (altitude / attitude)
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelGains:
    """Gains of one NTSM-DSC channel; arrays broadcast over the attitude axes.

    Altitude (Sections 3.1-3.2): r1 r2 b1 L1 L2 l1 c1 lambda1 lambda2 p1 eps m1 n1.
    Attitude (Sections 3.3-3.4): r3 r4 b3 L3 L4 l2 c2 lambda3 lambda4 p3 eps2 m2 n2.
    """

    r_a: FloatArray
    r_b: FloatArray
    b: FloatArray
    L_a: FloatArray
    L_b: FloatArray
    l: FloatArray  # noqa: E741 -- the paper's symbol
    c: FloatArray
    lam_a: FloatArray
    lam_b: FloatArray
    p: FloatArray
    eps: FloatArray
    m: FloatArray
    n: FloatArray


def _channel_gains(gains: Mapping[str, _Gain], attitude: bool) -> ChannelGains:
    """Collect altitude (scalar) or attitude (length-3) gains from the dict."""
    values: dict[str, FloatArray] = {}
    for role, alt_key, att_key in _ROLE_KEYS:
        if attitude:
            values[role] = np.broadcast_to(np.asarray(gains[att_key], dtype=float), (3,)).copy()
        else:
            values[role] = np.asarray(_scalar(gains[alt_key]))
    return ChannelGains(**values)


def eso_rhs(
    z_hat_a: ArrayLike,
    z_hat_b: ArrayLike,
    s_meas: ArrayLike,
    a_term: ArrayLike,
    b_term: ArrayLike,
    u: ArrayLike,
    g: ChannelGains,
) -> tuple[FloatArray, FloatArray]:
    """Finite-time ESO, (20) (altitude) and (56) (attitude).

    ``Ztilde = Zhat_a - s``;
    ``d/dt Zhat_a = Zhat_b - r_a sig^b(Ztilde) - L_a Ztilde + A + B u``;
    ``d/dt Zhat_b = -r_b sign(Ztilde) - L_b Ztilde``.
    """
    z_tilde = np.asarray(z_hat_a, dtype=float) - np.asarray(s_meas, dtype=float)
    d_a = (
        np.asarray(z_hat_b, dtype=float)
        - g.r_a * sig(z_tilde, g.b)
        - g.L_a * z_tilde
        + np.asarray(a_term, dtype=float)
        + np.asarray(b_term, dtype=float) * np.asarray(u, dtype=float)
    )
    d_b = -g.r_b * np.sign(z_tilde) - g.L_b * z_tilde
    return d_a, d_b


def filter_rhs(out: ArrayLike, varphi: ArrayLike, target: ArrayLike, g: ChannelGains) -> tuple[FloatArray, FloatArray]:
    """Finite-time (Levant/Basin) filter, (32) and (61).

    ``d/dt out = varphi - lam_a sig^p(out - target)``;
    ``d/dt varphi = -lam_b sig^{2p-1}(out - target)``.
    The first right-hand side is the filtered derivative (``betaf_dot`` /
    ``alphaf_dot``) used in (36) / (64).
    """
    err = np.asarray(out, dtype=float) - np.asarray(target, dtype=float)
    d_out = np.asarray(varphi, dtype=float) - g.lam_a * sig(err, g.p)
    d_varphi = -g.lam_b * sig(err, 2.0 * g.p - 1.0)
    return d_out, d_varphi


def adaptive_rhs(a_hat: ArrayLike, s: ArrayLike, g: ChannelGains) -> FloatArray:
    """Adaptive law (37) / (65): ``d/dt a_hat = m |s| - n a_hat``."""
    return g.m * np.abs(np.asarray(s, dtype=float)) - g.n * np.asarray(a_hat, dtype=float)


def ntsm_dsc_law(
    b_term: ArrayLike,
    drift: ArrayLike,
    z_hat_b: ArrayLike,
    filt_dot: ArrayLike,
    f2_prime: ArrayLike,
    s: ArrayLike,
    e1: ArrayLike,
    a_hat: ArrayLike,
    g: ChannelGains,
) -> FloatArray:
    """Control law (36) / (64).

    ``u = -(1/B) [drift + Zhat_b - filt_dot + f2' + eps sig^c(s) + e1 + a_hat sign(s)]``
    with ``B = f1``, ``drift = -g - k3/m x2`` in (36) and ``B = f3 xi2``,
    ``drift = -f3 k xi1 y2`` in (64).
    """
    s_arr = np.asarray(s, dtype=float)
    bracket = (
        np.asarray(drift, dtype=float)
        + np.asarray(z_hat_b, dtype=float)
        - np.asarray(filt_dot, dtype=float)
        + np.asarray(f2_prime, dtype=float)
        + g.eps * sig(s_arr, g.c)
        + np.asarray(e1, dtype=float)
        + np.asarray(a_hat, dtype=float) * np.sign(s_arr)
    )
    return -bracket / np.asarray(b_term, dtype=float)


@dataclass(frozen=True)
class ChannelOutput:
    """Control input and controller-state derivatives of one channel."""

    u: FloatArray
    d_z_hat_a: FloatArray
    d_z_hat_b: FloatArray
    d_filt: FloatArray
    d_varphi: FloatArray
    d_a_hat: FloatArray


def ntsm_dsc_channel(
    y1: ArrayLike,
    y2: ArrayLike,
    yd: ArrayLike,
    yd_dot: ArrayLike,
    ctrl: Sequence[ArrayLike],
    drift: ArrayLike,
    b_term: ArrayLike,
    g: ChannelGains,
    zeta: float,
    rho: float,
) -> ChannelOutput:
    """One NTSM-DSC channel: ESO + virtual law + filter + sliding control.

    Altitude: (15), (17), (18)-(20), (31)-(32), (35)-(38).
    Attitude: (51), (53), (54)-(56), (60)-(61), (63)-(66).
    ``ctrl = (Zhat_a, Zhat_b, filt, varphi, a_hat)``.  ``A = f2 + drift``.
    """
    z_hat_a, z_hat_b, filt, varphi, a_hat = (np.asarray(v, dtype=float) for v in ctrl)
    y1 = np.asarray(y1, dtype=float)
    y2 = np.asarray(y2, dtype=float)
    yd = np.asarray(yd, dtype=float)
    yd_dot = np.asarray(yd_dot, dtype=float)
    drift = np.asarray(drift, dtype=float)

    # ESO quantities on the measured states: (15)/(51), (17)/(53), (18)/(54).
    s_meas = y2 + G(y1, zeta, rho)
    a_term = f2_closed_form(y1, y2, zeta, rho) + drift

    # Virtual control (31 corrected)/(60) and finite-time filter (32)/(61).
    e1 = y1 - yd
    virtual = yd_dot - g.l * sig(e1, g.c)
    d_filt, d_varphi = filter_rhs(filt, varphi, virtual, g)

    # Sliding variable (35)/(63) and f2' (38)/(66).
    e2 = y2 - filt
    s = e2 + G(e1, zeta, rho)
    f2_prime = f2_closed_form(e1, y2 - yd_dot, zeta, rho)

    # Control law (36)/(64), then ESO (20)/(56) and adaptation (37)/(65).
    u = ntsm_dsc_law(b_term, drift, z_hat_b, d_filt, f2_prime, s, e1, a_hat, g)
    d_z_hat_a, d_z_hat_b = eso_rhs(z_hat_a, z_hat_b, s_meas, a_term, b_term, u, g)
    d_a_hat = adaptive_rhs(a_hat, s, g)
    return ChannelOutput(u, d_z_hat_a, d_z_hat_b, d_filt, d_varphi, d_a_hat)


# ---------------------------------------------------------------------------
# Plant and the two controllers
# ---------------------------------------------------------------------------


def _axis_constants(plant: Mapping[str, float]) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per-axis ``J``, ``k_{4+i}``, ``xi1 = [l, l, 1]``, ``xi2 = [l, l, c]`` of (1)/(50)."""
    inertia = np.array([plant["J1"], plant["J2"], plant["J3"]], dtype=float)
    damping = np.array([plant["k4"], plant["k5"], plant["k6"]], dtype=float)
    xi1 = np.array([plant["l"], plant["l"], 1.0], dtype=float)
    xi2 = np.array([plant["l"], plant["l"], plant["c"]], dtype=float)
    return inertia, damping, xi1, xi2


def plant_rhs(x_plant: FloatArray, u: FloatArray, plant: Mapping[str, float], dist: FloatArray) -> FloatArray:
    """Quadrotor dynamics (1); ``u = [uF, u1, u2, u3]``, ``dist = [d1..d6, dJ1..dJ3]``.

    Attitude axis ``i``: ``(J_i + dJ_i) ddot_i = -k_{4+i} xi1_i dot_i + d_{4+i} + xi2_i u_i``.
    """
    m = plant["m"]
    phi, theta, psi = x_plant[ANG]
    vel = x_plant[VEL]
    rates = x_plant[RATE]
    u_f = u[0]
    cphi, sphi = np.cos(phi), np.sin(phi)
    cth, sth = np.cos(theta), np.sin(theta)
    cpsi, spsi = np.cos(psi), np.sin(psi)
    thrust_dir = np.array(
        [
            cphi * sth * cpsi + sphi * spsi,
            cphi * sth * spsi - sphi * cpsi,
            cphi * cth,
        ]
    )
    k_lin = np.array([plant["k1"], plant["k2"], plant["k3"]], dtype=float)
    lin_acc = u_f / m * thrust_dir - k_lin / m * vel + dist[0:3]
    lin_acc[2] -= plant["g"]

    inertia, damping, xi1, xi2 = _axis_constants(plant)
    ang_acc = (-damping * xi1 * rates + dist[3:6] + xi2 * u[1:4]) / (inertia + dist[6:9])

    dx = np.empty(N_PLANT)
    dx[POS] = vel
    dx[VEL] = lin_acc
    dx[ANG] = rates
    dx[RATE] = ang_acc
    return dx


def altitude_channel(x: FloatArray, zd: float, zd_dot: float, gains: Mapping[str, _Gain], plant: Mapping[str, float]) -> ChannelOutput:
    """Altitude ESO (15)-(20) and controller (31)-(38); ``x1 = z``, ``x2 = zdot``.

    ``f1 = cos(phi) cos(theta) / m`` (14), ``drift = -g - k3/m x2``.
    """
    kind = gains.get("kind", "ntsm-dsc")
    if kind != "ntsm-dsc":
        raise ValueError(f"reference implements only kind 'ntsm-dsc', got {kind!r}")
    m = plant["m"]
    phi, theta = x[6], x[7]
    x1, x2 = x[2], x[5]
    f1 = np.cos(phi) * np.cos(theta) / m
    drift = -plant["g"] - plant["k3"] / m * x2
    return ntsm_dsc_channel(
        x1,
        x2,
        zd,
        zd_dot,
        tuple(x[ALT_CTRL]),
        drift,
        f1,
        _channel_gains(gains, attitude=False),
        _scalar(gains["zeta"]),
        _scalar(gains["rho"]),
    )


def attitude_channel(
    x: FloatArray, yd: FloatArray, yd_dot: FloatArray, gains: Mapping[str, _Gain], plant: Mapping[str, float]
) -> ChannelOutput:
    """Attitude ESO (50)-(56) and controller (59)-(66), vectorised over the 3 axes.

    Nominal ``f3 = 1/J_i`` (the controller does not know ``dJ``);
    ``drift = -f3 k_{4+i} xi1_i y2``, ``B = f3 xi2_i``.
    """
    inertia, damping, xi1, xi2 = _axis_constants(plant)
    f3 = 1.0 / inertia
    y1, y2 = x[ANG], x[RATE]
    drift = -f3 * damping * xi1 * y2
    ctrl = tuple(x[ATT_CTRL].reshape(5, 3))
    return ntsm_dsc_channel(
        y1,
        y2,
        yd,
        yd_dot,
        ctrl,
        drift,
        f3 * xi2,
        _channel_gains(gains, attitude=True),
        _scalar(gains["zeta"]),
        _scalar(gains["rho"]),
    )


# ---------------------------------------------------------------------------
# Public API
# ---------------------------------------------------------------------------


def pad_state(x: ArrayLike) -> FloatArray:
    """Return a 32-vector; a 12-vector (plant only) gets zero controller states."""
    x_arr = np.asarray(x, dtype=float).ravel()
    if x_arr.size == N_STATE:
        return x_arr.copy()
    if x_arr.size == N_PLANT:
        return np.concatenate([x_arr, np.zeros(N_STATE - N_PLANT)])
    raise ValueError(f"state must have length {N_PLANT} or {N_STATE}, got {x_arr.size}")


def _evaluate(
    t: float,
    x: ArrayLike,
    gains: Mapping[str, _Gain],
    plant: Mapping[str, float],
    reference: Reference,
) -> tuple[FloatArray, ChannelOutput, ChannelOutput]:
    """Evaluate both controllers at ``(t, x)``."""
    xs = pad_state(x)
    ref_val, ref_der = reference(t)
    ref_val = np.asarray(ref_val, dtype=float)
    ref_der = np.asarray(ref_der, dtype=float)
    alt = altitude_channel(xs, float(ref_val[0]), float(ref_der[0]), gains, plant)
    att = attitude_channel(xs, ref_val[1:4], ref_der[1:4], gains, plant)
    return xs, alt, att


def controls(
    t: float,
    x: ArrayLike,
    gains: Mapping[str, _Gain],
    plant: Mapping[str, float],
    reference: Reference,
    disturbance: Disturbance | None = None,
) -> FloatArray:
    """Control inputs ``[uF, u1, u2, u3]`` of (36) and (64) at one point.

    ``disturbance`` is accepted for API symmetry; the controller never uses it.
    """
    _, alt, att = _evaluate(t, x, gains, plant, reference)
    return np.concatenate([np.atleast_1d(alt.u), att.u]).astype(float)


def closed_loop_rhs(
    t: float,
    x: ArrayLike,
    gains: Mapping[str, _Gain],
    plant: Mapping[str, float],
    reference: Reference,
    disturbance: Disturbance,
) -> FloatArray:
    """Time derivative of the 32-entry closed-loop state (plant (1) + controllers)."""
    xs, alt, att = _evaluate(t, x, gains, plant, reference)
    u = np.concatenate([np.atleast_1d(alt.u), att.u]).astype(float)
    dist = np.asarray(disturbance(t), dtype=float).ravel()
    if dist.size != 9:
        raise ValueError(f"disturbance(t) must have length 9, got {dist.size}")
    dx = np.empty(N_STATE)
    dx[PLANT] = plant_rhs(xs[PLANT], u, plant, dist)
    dx[ALT_CTRL] = [alt.d_z_hat_a, alt.d_z_hat_b, alt.d_filt, alt.d_varphi, alt.d_a_hat]
    dx[ATT_CTRL] = np.concatenate([att.d_z_hat_a, att.d_z_hat_b, att.d_filt, att.d_varphi, att.d_a_hat])
    return dx


def simulate_reference(
    x0: ArrayLike,
    gains: Mapping[str, _Gain],
    plant: Mapping[str, float],
    reference: Reference,
    disturbance: Disturbance,
    duration: float,
    dt: float,
) -> FloatArray:
    """Classical fixed-step RK4 of :func:`closed_loop_rhs`.

    ``t_k = k dt``, ``N = round(duration / dt)``; returns shape ``(N + 1, 32)``
    with row 0 equal to (padded) ``x0``.  The controller is re-evaluated at every
    RK4 stage (continuous-time controller; nothing is held between steps).
    """

    def rhs(t: float, x: FloatArray) -> FloatArray:
        return closed_loop_rhs(t, x, gains, plant, reference, disturbance)

    return rk4_loop(rhs, pad_state(x0), round(duration / dt), dt)


def rk4_loop(rhs: Callable[[float, FloatArray], FloatArray], x0: FloatArray, n_steps: int, dt: float) -> FloatArray:
    """Classical fixed-step RK4 of ``x' = rhs(t, x)`` on ``t_k = k dt``; rows are the states."""
    out = np.empty((n_steps + 1, x0.size))
    out[0] = x0
    for k in range(n_steps):
        t = k * dt
        x = out[k]
        k1 = rhs(t, x)
        k2 = rhs(t + 0.5 * dt, x + 0.5 * dt * k1)
        k3 = rhs(t + 0.5 * dt, x + 0.5 * dt * k2)
        k4 = rhs(t + dt, x + dt * k3)
        out[k + 1] = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return out
