"""Where a trajectory leaves the model's domain.

The thrust law divides by cos(phi) cos(theta) (f1 of (14)), so |phi| or
|theta| reaching pi/2 leaves the domain; any non-finite value does too.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import DivergenceError
from workbench.simulation.result import Trajectory

TILT_LIMIT = np.pi / 2  # rad; f1 = cos(phi) cos(theta) / m vanishes there


def first_exit(tr: Trajectory) -> int | None:
    """Index of the first grid point outside the domain, or None."""
    bad = ~np.all(np.isfinite(tr.states), axis=0)
    bad |= np.abs(tr["phi"]) >= TILT_LIMIT
    bad |= np.abs(tr["theta"]) >= TILT_LIMIT
    hits = np.flatnonzero(bad)
    return int(hits[0]) if hits.size else None


def check_domain(tr: Trajectory) -> None:
    """Raise :class:`DivergenceError` naming the time and the state that left the domain."""
    k = first_exit(tr)
    if k is None:
        return
    state = {n: float(v) for n, v in zip(tr.state_names, tr.states[:, k])}
    culprits = [n for n, v in state.items() if not np.isfinite(v)]
    culprits += [n for n in ("phi", "theta") if np.isfinite(state[n]) and abs(state[n]) >= TILT_LIMIT]
    shown = ", ".join(f"{n} = {state[n]:.4g}" for n in culprits[:4])
    raise DivergenceError(f"simulation left the domain at t = {tr.t[k]:.4f} s ({shown}; rule: finite states, "
                          f"|phi|, |theta| < pi/2)", float(tr.t[k]), state)
