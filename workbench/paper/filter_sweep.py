"""Why the printed altitude filter gains fail: a sweep of (lambda1, lambda2).

Linearising the altitude outer loop (e1' = beta_f once s1 = 0 and zeta ~ 0,
beta = -l1 e1, filter (32) with p1 -> 1) gives the characteristic polynomial
``s^3 + lambda1 s^2 + (lambda2 + l1 lambda1) s + l1 lambda2``, Hurwitz iff
``lambda1 (lambda2 + l1 lambda1) > l1 lambda2`` (Routh).  The sweep measures
the residual altitude error of the full nonlinear loop over a grid, in one
batched evaluation, to set beside that boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.simulation.batch import Batch, Progress
from workbench.study.build import Experiment

SETTLED_FRACTION = 1 / 3  # the last third of the horizon counts as "after the transient"


def routh_margin(lambda1: np.ndarray, lambda2: np.ndarray, l1: float) -> np.ndarray:
    """lambda1 (lambda2 + l1 lambda1) - l1 lambda2: > 0 iff the linearised loop is stable."""
    return lambda1 * (lambda2 + l1 * lambda1) - l1 * lambda2


@dataclass(frozen=True)
class FilterSweep:
    lambda1: np.ndarray  # grid axes
    lambda2: np.ndarray
    residual: np.ndarray  # max |e_z| over the last third, (len(lambda2), len(lambda1)), m
    l1: float

    def stable_linear(self) -> np.ndarray:
        L1, L2 = np.meshgrid(self.lambda1, self.lambda2)
        return routh_margin(L1, L2, self.l1) > 0

    def agreement(self, tolerance: float) -> float:
        """Fraction of grid points where 'residual < tolerance' matches the Routh prediction."""
        return float(np.mean((self.residual < tolerance) == self.stable_linear()))


def sweep_filter_gains(
    exp: Experiment, lambda1: np.ndarray, lambda2: np.ndarray, threads: int | None = None, progress: Progress | None = None
) -> FilterSweep:
    slots = exp.model.layout.slot_names()
    i1, i2 = slots.index("lambda1"), slots.index("lambda2")
    L1, L2 = np.meshgrid(lambda1, lambda2)
    P = np.repeat(exp.p[:, None], L1.size, axis=1)
    P[i1], P[i2] = L1.ravel(), L2.ravel()
    W = np.repeat(exp.w[:, None], L1.size, axis=1)
    S = Batch(exp.simulation, ("err_z",)).evaluate(exp.x0, P, W, threads=threads, progress=progress)
    n = S.shape[-1]
    tail = np.abs(S[:, 0, int(n * (1 - SETTLED_FRACTION)) :])
    residual = np.where(np.all(np.isfinite(tail), axis=1), tail.max(axis=1), np.inf).reshape(L1.shape)
    return FilterSweep(lambda1=np.asarray(lambda1), lambda2=np.asarray(lambda2), residual=residual, l1=float(exp.p[slots.index("l1")]))
