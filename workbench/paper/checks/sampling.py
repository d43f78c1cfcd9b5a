"""Seeded samples, batch evaluation of CasADi expressions and residual summaries.

Every random draw comes from ``numpy.random.default_rng(seed)`` with a seed
named by the check; domains and sample counts go into the evidence.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from workbench.paper.checks.record import point

# Identities evaluated in double precision: residual / (1 + |terms|) below this is round-off.
IDENTITY_RTOL = 1e-9
# Inequalities: a violation larger than this (relative to 1 + |terms|) is a counterexample.
INEQUALITY_RTOL = 1e-10
DEFAULT_SAMPLES = 4000
SEED = 20211029  # the paper's publication date; any fixed seed would do


def rng(seed: int = SEED) -> np.random.Generator:
    return np.random.default_rng(seed)


def sig(x: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``sig^b(x) = |x|^b sign(x)`` on numbers, as the paper writes it (Notation): the checks evaluate the
    printed formulas on samples, unguarded (``0^b`` for ``b < 0`` is not finite here; the controllers use
    the guarded :func:`workbench.control.primitives.sig`).

    Example::

        >>> sig(np.array([-4.0, 0.0, 9.0]), np.array(0.5)).tolist()
        [-2.0, 0.0, 3.0]
    """
    return np.abs(x) ** b * np.sign(x)


def signed_log(gen: np.random.Generator, n: int, lo_exp: float, hi_exp: float) -> np.ndarray:
    """±10^U(lo_exp, hi_exp): both signs, magnitudes over many decades (never exactly 0)."""
    return gen.choice([-1.0, 1.0], n) * 10.0 ** gen.uniform(lo_exp, hi_exp, n)


def log_uniform(gen: np.random.Generator, n: int, lo: float, hi: float) -> np.ndarray:
    return 10.0 ** gen.uniform(np.log10(lo), np.log10(hi), n)


def batch(f: ca.Function, columns: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Evaluate ``f`` (scalar inputs) on ``n`` sample columns at once; one flat array per output."""
    n = int(np.asarray(columns[0]).size)
    out = f.map(n)(*[np.asarray(c, dtype=float).reshape(1, n) for c in columns])
    outs = out if isinstance(out, (list, tuple)) else [out]
    return [np.asarray(o, dtype=float).reshape(-1, n) for o in outs]


def expression_text(expr: ca.SX, limit: int = 600) -> str:
    """A CasADi expression as text (common subexpressions merged, then simplified), cut at ``limit`` characters."""
    text = str(ca.simplify(ca.cse(expr)))
    return text if len(text) <= limit else text[:limit] + " …"


@dataclass(frozen=True)
class Residual:
    """Largest scaled residual of an identity, or largest violation of an inequality ``lhs <= rhs``."""

    worst: float  # largest residual (scaled), or largest violation (scaled, > 0 means violated)
    raw: float  # the unscaled residual / violation at the worst point
    index: int  # sample index of the worst point
    count: int  # number of samples beyond tolerance
    n: int

    def ok(self, tol: float) -> bool:
        return self.count == 0 and self.worst <= tol


def identity(lhs: np.ndarray, rhs: np.ndarray, tol: float = IDENTITY_RTOL) -> Residual:
    lhs, rhs = np.broadcast_arrays(np.asarray(lhs, float), np.asarray(rhs, float))
    diff = np.abs(lhs - rhs)
    scaled = np.where(np.isfinite(diff), diff / (1.0 + np.maximum(np.abs(lhs), np.abs(rhs))), np.inf)
    k = int(np.argmax(scaled))
    return Residual(float(scaled.ravel()[k]), float(diff.ravel()[k]), k, int(np.sum(scaled > tol)), scaled.size)


def inequality(lhs: np.ndarray, rhs: np.ndarray, tol: float = INEQUALITY_RTOL) -> Residual:
    """``lhs <= rhs`` sample-wise; non-finite values count as violations."""
    lhs, rhs = np.broadcast_arrays(np.asarray(lhs, float), np.asarray(rhs, float))
    excess = lhs - rhs
    scaled = np.where(np.isfinite(excess), excess / (1.0 + np.maximum(np.abs(lhs), np.abs(rhs))), np.inf)
    k = int(np.argmax(scaled))
    return Residual(float(scaled.ravel()[k]), float(excess.ravel()[k]), k, int(np.sum(scaled > tol)), scaled.size)


def at(columns: Mapping[str, np.ndarray], k: int) -> dict[str, str]:
    """Sample ``k`` of named columns, printed exactly."""
    return point({name: float(np.asarray(v).ravel()[k if np.asarray(v).size > 1 else 0]) for name, v in columns.items()})
