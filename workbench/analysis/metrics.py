"""Tracking metrics of Table 1 as CasADi Functions of the simulated signals.

Errors are ``state - reference`` over all N+1 grid points; z in metres,
angles in degrees (the units of Table 1).  Being symbolic, the metrics are
differentiable through the whole simulation.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.model.closed_loop import channel_names
from workbench.model.plant import TRACKED
from workbench.simulation.rk4 import Simulation

METRICS: tuple[str, ...] = ("rmse", "mae")
# Table 1 reports z in m and the angles in degrees.
DISPLAY_SCALE: dict[str, float] = {"z": 1.0, "phi": 180 / np.pi, "theta": 180 / np.pi, "psi": 180 / np.pi}
DISPLAY_UNIT: dict[str, str] = {"z": "m", "phi": "deg", "theta": "deg", "psi": "deg"}


def tracking_errors(signal_names: tuple[str, ...], Y: ca.MX | ca.DM) -> ca.MX | ca.DM:
    """Rows err_z, err_phi, ... of ``Y`` in display units (4 x N+1)."""
    rows = [signal_names.index(n) for n in channel_names("err")]
    scale = ca.DM([DISPLAY_SCALE[c] for c in TRACKED])
    return ca.diag(scale) @ Y[rows, :]


@dataclass(frozen=True)
class TrackingMetrics:
    """``metrics(x0, p, w) -> (rmse, mae)``, each a 4-vector over (z, phi, theta, psi)."""

    simulation: Simulation
    function: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        sim = self.simulation.function
        x0, p, w = (ca.MX.sym(n, sim.size_in(n)) for n in ("x0", "p", "w"))
        Y = sim(x0=x0, p=p, w=w)["Y"]
        E = tracking_errors(self.simulation.model.signal_names, Y)
        n = E.shape[1]
        rmse = ca.sqrt(ca.sum2(E**2) / n)
        mae = ca.sum2(ca.fabs(E)) / n
        f = ca.Function("metrics", [x0, p, w], [rmse, mae], ["x0", "p", "w"], list(METRICS))
        assert not f.has_free()
        object.__setattr__(self, "function", f)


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
