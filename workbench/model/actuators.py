"""The four rotors: mixer, per-rotor thrust limits and first-order motor lag.

"+" frame: rotor 1 on +x, 2 on +y, 3 on -x, 4 on -y; :func:`allocation` maps thrusts to force and
torques, :func:`rotor_thrusts` inverts it for a commanded ``u``, :func:`generalised_inputs` maps back.
"""

from __future__ import annotations

import casadi as ca

from workbench.model.parameters import NONNEGATIVE, POSITIVE, Condition, ParamSpec

ROTORS = 4
# Sign of each rotor's thrust in the roll, pitch and yaw torques (columns: rotors 1..4), "+" frame.
ROLL_SIGNS = (0, 1, 0, -1)
PITCH_SIGNS = (-1, 0, 1, 0)
YAW_SIGNS = (1, -1, 1, -1)

ROTOR_NAMES = tuple(f"rotor{i + 1}" for i in range(ROTORS))
ROTOR_CMD_NAMES = tuple(f"rotor_cmd{i + 1}" for i in range(ROTORS))
LAG_STATE_NAMES = tuple(f"thrust{i + 1}" for i in range(ROTORS))

_SRC = "[actuators]"
LIMIT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("T_min", 0.0, "N", NONNEGATIVE, "lowest thrust of one rotor (rotors push, never pull)", _SRC),
    ParamSpec("T_max", 6.0, "N", POSITIVE, "highest thrust of one rotor", _SRC),
)
LAG_SPEC = ParamSpec("tau_motor", 0.02, "s", POSITIVE, "first-order time constant of a motor's thrust", _SRC)
LIMIT_CONDITIONS: tuple[Condition, ...] = (Condition("T_min < T_max", ("T_min", "T_max"), lambda lo, hi: lo < hi, _SRC),)


def _signs() -> ca.DM:
    """``S``: the sign pattern of ``B = diag(1, l, l, c) S``; its rows are orthogonal."""
    return ca.DM([(1,) * ROTORS, ROLL_SIGNS, PITCH_SIGNS, YAW_SIGNS])


def _levers(arm: ca.SX, c: ca.SX) -> ca.SX:
    """``diag(B S^-1)``: 1 for the force, ``l`` for roll and pitch, ``c`` for yaw."""
    return ca.vertcat(1, arm, arm, c)


def allocation(arm: ca.SX, c: ca.SX) -> ca.SX:
    """``B(l, c)``: rotor thrusts (4) -> (F, tau_roll, tau_pitch, tau_yaw), eq. (1) geometry.

    ``F = T1 + T2 + T3 + T4``, ``tau_roll = l (T2 - T4)``, ``tau_pitch = l (T3 - T1)``,
    ``tau_yaw = c (T1 - T2 + T3 - T4)`` (1 and 3 spin one way, 2 and 4 the other); the plant's
    torques are ``xi2 * u`` with ``xi2 = (l, l, c)``.

    >>> import casadi as ca
    >>> ca.DM(allocation(ca.SX(1.0), ca.SX(1.5))).shape
    (4, 4)
    """
    return ca.diag(_levers(arm, c)) @ ca.SX(_signs())


def rotor_thrusts(u: ca.SX, arm: ca.SX, c: ca.SX) -> ca.SX:
    """Thrusts that produce ``u = (uF, u1, u2, u3)``: ``B^-1 (uF, l u1, l u2, c u3)``.

    >>> import casadi as ca
    >>> [round(float(v), 6) for v in ca.DM(rotor_thrusts(ca.SX([4.0, 0, 0, 0]), ca.SX(1.0), ca.SX(1.5))).full().ravel()]
    [1.0, 1.0, 1.0, 1.0]
    """
    S = _signs()
    norms = ca.sum2(S * S)  # the rows are orthogonal: S^-1 = S^T diag(1 / |row|^2)
    wrench = ca.vertcat(u[0], ca.vertcat(arm, arm, c) * u[1:4])
    return ca.SX(S.T) @ (wrench / (_levers(arm, c) * norms))


def generalised_inputs(thrusts: ca.SX, arm: ca.SX, c: ca.SX) -> ca.SX:
    """``u = (uF, u1, u2, u3)`` the plant of eq. (1) sees from the four thrusts.

    >>> import casadi as ca
    >>> [float(v) for v in ca.DM(generalised_inputs(ca.SX([1.0, 2.0, 1.0, 0.0]), ca.SX(1.0), ca.SX(1.5))).full().ravel()]
    [4.0, 2.0, 0.0, 0.0]
    """
    wrench = allocation(arm, c) @ thrusts
    return ca.vertcat(wrench[0], wrench[1:4] / ca.vertcat(arm, arm, c))


def saturate(thrusts: ca.SX, t_min: ca.SX, t_max: ca.SX) -> ca.SX:
    """Each rotor's thrust clipped to ``[t_min, t_max]`` (exact derivative 0 or 1 off the corners).

    >>> import casadi as ca
    >>> [float(v) for v in ca.DM(saturate(ca.SX([-1.0, 2.0, 9.0, 3.0]), ca.SX(0.0), ca.SX(6.0))).full().ravel()]
    [0.0, 2.0, 6.0, 3.0]
    """
    return ca.fmin(ca.fmax(thrusts, t_min), t_max)
