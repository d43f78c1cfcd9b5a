"""Tracking metrics of Table 1 as CasADi Functions of the simulated signals.

Errors are ``state - reference`` over all N+1 grid points; z in metres,
angles in degrees (the units of Table 1).  Being symbolic, the metrics are
differentiable through the whole simulation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast, overload

import casadi as ca
import numpy as np

from workbench.loop.closed_loop import ClosedLoop
from workbench.model.plant import CONTROL_OF, TRACKED, channel_names
from workbench.simulation.rk4 import Simulation

METRICS: tuple[str, ...] = ("rmse", "mae", "effort", "chatter")
METRIC_UNITS: dict[str, str] = {"rmse": "m | deg", "mae": "m | deg", "effort": "N | N·m", "chatter": "N/s | N·m/s"}
# Table 1 reports z in m and the angles in degrees.
DISPLAY_SCALE: dict[str, float] = {"z": 1.0, "phi": 180 / np.pi, "theta": 180 / np.pi, "psi": 180 / np.pi}
DISPLAY_UNIT: dict[str, str] = {"z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}


@overload
def tracking_errors(signal_names: tuple[str, ...], Y: ca.MX) -> ca.MX: ...
@overload
def tracking_errors(signal_names: tuple[str, ...], Y: ca.DM | np.ndarray) -> ca.DM: ...
def tracking_errors(signal_names: tuple[str, ...], Y: ca.MX | ca.DM | np.ndarray) -> ca.MX | ca.DM:
    """Rows err_z, err_phi, ... of ``Y`` in display units (4 x N+1): symbolic for MX, a DM for numbers.

    Example::

        >>> import numpy as np
        >>> names = ("err_z", "err_phi", "err_theta", "err_psi")
        >>> np.asarray(tracking_errors(names, np.ones((4, 2))))[:, 0].round(2).tolist()
        [1.0, 57.3, 57.3, 57.3]
    """
    rows = [signal_names.index(n) for n in channel_names("err")]
    scale = ca.DM([DISPLAY_SCALE[c] for c in TRACKED])
    # DM @ ndarray is a DM at run time (casadi converts the array); numpy's stubs cannot say so
    return cast("ca.MX | ca.DM", ca.diag(scale) @ Y[rows, :])


@dataclass(frozen=True)
class TrackingMetrics:
    """``metrics(x0, p, w) -> (rmse, mae, effort, chatter)``, each a 4-vector over (z, phi, theta, psi).

    rmse, mae: Table 1's, of ``state - reference`` (m, deg).  effort: RMS of each
    channel's control about hover, ``uF - m g`` and the torques ``u1..u3`` (N, N·m).
    chatter: total variation of each control per second, ``sum |u_{k+1} - u_k| / T``.
    """

    simulation: Simulation
    function: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        sim = self.simulation.function
        x0, p, w = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p", "w"))
        out = self.symbolic(x0, p, w)
        f = ca.Function("metrics", [x0, p, w], [out[k] for k in (*METRICS, "tilt")], ["x0", "p", "w"], [*METRICS, "tilt"])
        assert not f.has_free()
        object.__setattr__(self, "function", f)

    def symbolic(self, x0: ca.MX, p: ca.MX, w: ca.MX, V: ca.MX | None = None) -> dict[str, ca.MX]:
        """The metrics (and ``tilt``, and the simulated ``X``, ``Y``) as MX expressions, for graphs built on them: a cost, a gradient.
        Inline rather than a nested Function call, whose reverse derivative would run the forward
        simulation a second time inside (about twice the cost of a refinement gradient)."""
        X, Y = self.simulation.symbolic(x0, p, w, V)  # one simulation for both X and Y (V: default nominal)
        return metric_expressions(self.simulation.model, self.simulation.horizon.duration, X, Y, p)


def metric_expressions(model: ClosedLoop, duration: float, X: ca.MX, Y: ca.MX, p: ca.MX) -> dict[str, ca.MX]:
    """The metrics of :class:`TrackingMetrics` (and ``tilt``, ``X``, ``Y``) of a simulated ``X``, ``Y`` of
    ``model`` over ``duration`` at parameters ``p`` (the hover thrust of ``effort`` is ``m g`` of ``p``)."""
    E = tracking_errors(model.signal_names, Y)
    n = E.shape[1]
    rmse = ca.sqrt(ca.sum2(E**2) / n)
    mae = ca.sum2(ca.fabs(E)) / n
    U = Y[[model.signal_names.index(CONTROL_OF[c]) for c in TRACKED], :]
    gains = model.layout.symbols(p)
    hover = ca.vertcat(gains["m"] * gains["g"], 0, 0, 0)
    effort = ca.sqrt(ca.sum2((U - ca.repmat(hover, 1, n)) ** 2) / n)
    chatter = ca.sum2(ca.fabs(U[:, 1:] - U[:, :-1])) / duration
    att = X[[model.state_names.index("phi"), model.state_names.index("theta")], :]
    tilt = ca.mmax(ca.fabs(att))  # domain indicator: the thrust law needs |phi|, |theta| < pi/2
    return dict(zip((*METRICS, "tilt", "X", "Y"), (rmse, mae, effort, chatter, tilt, X, Y)))


def metrics_from_errors(E: np.ndarray) -> dict[str, dict[str, float]]:
    """Same metrics from a numeric 4 x N+1 error array (display units)."""
    E = np.asarray(E, dtype=float)
    return {
        "rmse": dict(zip(TRACKED, np.sqrt(np.mean(E**2, axis=1)).tolist())),
        "mae": dict(zip(TRACKED, np.mean(np.abs(E), axis=1).tolist())),
    }


def residual_errors(t: np.ndarray, E: np.ndarray, settled_fraction: float = 1 / 3) -> dict[str, float]:
    """max |error| over the last ``settled_fraction`` of the run (display units): the error after the transient."""
    tail = np.asarray(E)[:, t >= t[-1] * (1 - settled_fraction)]
    return dict(zip(TRACKED, np.max(np.abs(tail), axis=1).tolist()))
