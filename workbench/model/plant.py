"""The quadrotor plant, eq. (1) of Niu et al. 2021, symbolic in CasADi.

Six axes with aerodynamic damping, disturbances d1..d6 and inertia
uncertainty dJ1..dJ3.  The true plant solves ``(J_i + dJ_i) yddot_i = ...``;
controllers only know the nominal ``J_i``.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from workbench.model.parameters import NONNEGATIVE, POSITIVE, ParamSpec

STATE_NAMES: tuple[str, ...] = (
    "x",
    "y",
    "z",
    "xdot",
    "ydot",
    "zdot",
    "phi",
    "theta",
    "psi",
    "phidot",
    "thetadot",
    "psidot",
)
CONTROL_NAMES: tuple[str, ...] = ("uF", "u1", "u2", "u3")
DISTURBANCE_NAMES: tuple[str, ...] = ("d1", "d2", "d3", "d4", "d5", "d6", "dJ1", "dJ2", "dJ3")
TRACKED: tuple[str, ...] = ("z", "phi", "theta", "psi")
# The control input that acts on each tracked channel.
CONTROL_OF: dict[str, str] = {"z": "uF", "phi": "u1", "theta": "u2", "psi": "u3"}


def channel_names(prefix: str) -> tuple[str, ...]:
    """One signal name per tracked channel.

    Example::

        >>> channel_names("err")
        ('err_z', 'err_phi', 'err_theta', 'err_psi')
    """
    return tuple(f"{prefix}_{c}" for c in TRACKED)


_S41 = "§4.1"
PLANT_SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("m", 1.1, "kg", POSITIVE, "mass", _S41),
    ParamSpec("g", 9.81, "m/s^2", POSITIVE, "gravity", _S41),
    ParamSpec("l", 1.0, "m", POSITIVE, "arm length (motor to centre of mass)", _S41),
    ParamSpec("c", 1.5, "m", POSITIVE, "force-to-moment factor", _S41),
    *(ParamSpec(f"k{i}", 0.01, "N·s/m", NONNEGATIVE, f"translational damping k{i}", _S41) for i in (1, 2, 3)),
    *(ParamSpec(f"k{i}", 0.012, "N·m·s", NONNEGATIVE, f"rotational damping k{i}", _S41) for i in (4, 5, 6)),
    ParamSpec("J1", 1.22, "kg·m^2", POSITIVE, "roll inertia (nominal)", _S41),
    ParamSpec("J2", 1.22, "kg·m^2", POSITIVE, "pitch inertia (nominal)", _S41),
    ParamSpec("J3", 2.2, "kg·m^2", POSITIVE, "yaw inertia (nominal)", _S41),
)


@dataclass(frozen=True)
class PlantParams:
    """Symbolic plant parameters, attitude entries stacked over the axis index."""

    m: ca.SX
    g: ca.SX
    k_lin: ca.SX  # (k1, k2, k3)
    k_att: ca.SX  # (k4, k5, k6)
    J: ca.SX  # nominal (J1, J2, J3)
    xi1: ca.SX  # damping lever (l, l, 1), eq. (50)
    xi2: ca.SX  # input lever (l, l, c), eq. (50)

    @classmethod
    def from_symbols(cls, s: dict[str, ca.SX]) -> PlantParams:
        one = ca.SX(1.0)
        return cls(
            m=s["m"],
            g=s["g"],
            k_lin=ca.vertcat(s["k1"], s["k2"], s["k3"]),
            k_att=ca.vertcat(s["k4"], s["k5"], s["k6"]),
            J=ca.vertcat(s["J1"], s["J2"], s["J3"]),
            xi1=ca.vertcat(s["l"], s["l"], one),
            xi2=ca.vertcat(s["l"], s["l"], s["c"]),
        )


@dataclass(frozen=True)
class PlantState:
    """Views of the 12 plant states."""

    pos: ca.SX  # x, y, z
    vel: ca.SX
    att: ca.SX  # phi, theta, psi
    rate: ca.SX

    @classmethod
    def split(cls, xp: ca.SX) -> PlantState:
        return cls(pos=xp[0:3], vel=xp[3:6], att=xp[6:9], rate=xp[9:12])


def angular_acceleration(st: PlantState, u_att: ca.SX, pp: PlantParams, d: ca.SX) -> ca.SX:
    """True attitude accelerations: (J + dJ) yddot = -k xi1 ydot + d + xi2 u (eq. 1)."""
    torque = -pp.k_att * pp.xi1 * st.rate + d[3:6] + pp.xi2 * u_att
    return torque / (pp.J + d[6:9])


def plant_rhs(xp: ca.SX, u: ca.SX, pp: PlantParams, d: ca.SX) -> ca.SX:
    """d/dt of the 12 plant states, eq. (1); ``u = (uF, u1, u2, u3)``, ``d`` as DISTURBANCE_NAMES."""
    st = PlantState.split(xp)
    phi, theta, psi = st.att[0], st.att[1], st.att[2]
    cphi, sphi, cth, sth, cpsi, spsi = ca.cos(phi), ca.sin(phi), ca.cos(theta), ca.sin(theta), ca.cos(psi), ca.sin(psi)
    direction = ca.vertcat(
        cphi * sth * cpsi + sphi * spsi,
        cphi * sth * spsi - sphi * cpsi,
        cphi * cth,
    )
    gravity = ca.vertcat(0, 0, pp.g)
    acc = u[0] / pp.m * direction - gravity - pp.k_lin / pp.m * st.vel + d[0:3]
    return ca.vertcat(st.vel, acc, st.rate, angular_acceleration(st, u[1:4], pp, d))
