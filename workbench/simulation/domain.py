"""Where a trajectory leaves the model's domain.

The thrust law divides by cos(phi) cos(theta) (f1 of (14)), so |phi| or
|theta| reaching pi/2 leaves the domain; any non-finite value does too.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import DivergenceError
from workbench.simulation.result import Trajectory

TILT_LIMIT = np.pi / 2  # rad; f1 = cos(phi) cos(theta) / m vanishes there


def beyond_tilt(angle: np.ndarray | float) -> np.ndarray:
    """Where a roll/pitch angle (or a largest ``max(|phi|, |theta|)``, rad) is outside the domain.

    Example::

        >>> beyond_tilt(np.array([0.1, -1.6, 1.5708])).tolist()
        [False, True, True]
    """
    return np.abs(np.asarray(angle)) >= TILT_LIMIT


def outside(values: np.ndarray, phi: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Per grid point (a column of ``values``): outside the domain, a non-finite value or a tilt beyond pi/2.

    Example::

        >>> outside(np.array([[0.0, np.nan, 0.0]]), np.array([0.0, 0.0, 2.0]), np.zeros(3)).tolist()
        [False, True, True]
    """
    return ~np.all(np.isfinite(values), axis=0) | beyond_tilt(phi) | beyond_tilt(theta)


def first_index(mask: np.ndarray) -> int | None:
    """The first True of ``mask``, or None."""
    hits = np.flatnonzero(mask)
    return int(hits[0]) if hits.size else None


def first_exit(tr: Trajectory) -> int | None:
    """Index of the first grid point outside the domain, or None."""
    return first_index(outside(tr.states, tr["phi"], tr["theta"]))


def check_domain(tr: Trajectory) -> None:
    """Raise :class:`DivergenceError` naming the time and the state that left the domain."""
    k = first_exit(tr)
    if k is None:
        return
    state = {n: float(v) for n, v in zip(tr.state_names, tr.states[:, k])}
    culprits = [n for n, v in state.items() if not np.isfinite(v)]
    culprits += [n for n in ("phi", "theta") if np.isfinite(state[n]) and beyond_tilt(state[n])]
    shown = ", ".join(f"{n} = {state[n]:.4g}" for n in culprits[:4])
    raise DivergenceError(
        f"simulation left the domain at t = {tr.t[k]:.4f} s ({shown}; rule: finite states, |phi|, |theta| < pi/2)", float(tr.t[k]), state
    )
