"""Fixed-step classical RK4 over the whole horizon as one CasADi Function.

The closed-loop ODE (controller included) is evaluated at every RK4 stage;
the step is folded over the horizon with ``mapaccum``, so one call returns
the trajectory on the grid ``t_k = k dt, k = 0..N`` and every named signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from workbench.model.closed_loop import ClosedLoop
from workbench.simulation.result import Trajectory

# |duration/dt - N| below this counts as a whole number of steps (float round-off).
_STEP_TOLERANCE = 1e-9


@dataclass(frozen=True)
class Horizon:
    """Simulation grid ``t_k = k dt``, ``k = 0..N``."""

    duration: float
    dt: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise ValueError("dt must be a positive number")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError("duration must be a positive number")
        ratio = self.duration / self.dt
        if abs(ratio - round(ratio)) > _STEP_TOLERANCE * max(1.0, ratio):
            raise ValueError(f"duration must be a whole multiple of dt ({ratio:.6g} steps)")

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.dt))

    @property
    def grid(self) -> np.ndarray:
        return np.arange(self.steps + 1) * self.dt


def rk4_step(ode: ca.Function, dt: float) -> ca.Function:
    """One classical RK4 step ``x(t) -> x(t + dt)`` of ``ode(t, x, p, w)``."""
    nx, npar, nw = ode.size1_in(1), ode.size1_in(2), ode.size1_in(3)
    x, t, p, w = ca.SX.sym("x", nx), ca.SX.sym("t"), ca.SX.sym("p", npar), ca.SX.sym("w", nw)
    k1 = ode(t, x, p, w)
    k2 = ode(t + dt / 2, x + dt / 2 * k1, p, w)
    k3 = ode(t + dt / 2, x + dt / 2 * k2, p, w)
    k4 = ode(t + dt, x + dt * k3, p, w)
    x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4_step", [x, t, p, w], [x_next], ["x", "t", "p", "w"], ["x_next"])


@dataclass(frozen=True)
class Simulation:
    """``simulate(x0, p, w) -> (X, Y)``: states and signals on the whole grid."""

    model: ClosedLoop
    horizon: Horizon
    function: ca.Function = field(init=False)

    def __post_init__(self) -> None:
        m, h = self.model, self.horizon
        step = rk4_step(m.ode, h.dt)
        rollout = step.mapaccum("rollout", h.steps)
        x0 = ca.MX.sym("x0", m.nx)
        p = ca.MX.sym("p", m.layout.size)
        w = ca.MX.sym("w", m.scenario.w.numel())
        grid = h.grid
        X = ca.horzcat(x0, rollout(x0, ca.DM(grid[:-1]).T, p, w))
        Y = m.outputs.map(h.steps + 1)(ca.DM(grid).T, X, p, w)
        f = ca.Function("simulate", [x0, p, w], [X, Y], ["x0", "p", "w"], ["X", "Y"])
        assert not f.has_free()
        object.__setattr__(self, "function", f)

    def run(self, x0: np.ndarray, p: np.ndarray, w: np.ndarray | None = None) -> Trajectory:
        """Evaluate the compiled simulation and name its rows."""
        out = self.function(x0=x0, p=p, w=np.zeros(0) if w is None else w)
        return Trajectory(
            t=self.horizon.grid,
            states=np.asarray(out["X"]),
            signals=np.asarray(out["Y"]),
            state_names=self.model.state_names,
            signal_names=self.model.signal_names,
        )
