"""Guarded nonsmooth primitives and the nonsingular terminal term G(e).

``|x|^b`` with ``b < 1`` has an infinite derivative in ``x`` and a NaN
derivative in ``b`` (``0 * log 0``) at ``x = 0``, and controller arguments
are exactly 0 at t = 0.  The guarded forms below keep every value (``|0|^b = 0``;
elsewhere ``exp(b log|x|)``, within ``|b log|x|| + 2`` ulps of ``|x|**b``) and select
a zero derivative branch at exactly ``x = 0``, so every gradient with respect to
gains stays finite.
"""

from __future__ import annotations

import casadi as ca


def abs_pow(x: ca.SX, b: ca.SX | float) -> ca.SX:
    """``|x|^b`` for ``b >= 0``, with finite derivatives at ``x = 0``."""
    a = ca.fabs(x)
    nonzero = a > 0
    base = ca.if_else(nonzero, a, 1.0)
    # exp(b log a) rather than a**b: equal to a few ulps, and terms of one base share the log
    # (sig^p and sig^(2p-1) of the filter (32)); libm's pow costs about one log plus one exp.
    return ca.if_else(nonzero, ca.exp(b * ca.log(base)), 0.0)


def sig(x: ca.SX, b: ca.SX | float) -> ca.SX:
    """``sig^b(x) = |x|^b sign(x)`` with ``sign(0) = 0`` (paper's notation)."""
    return abs_pow(x, b) * ca.sign(x)


def nts_term(e: ca.SX, zeta: ca.SX, rho: ca.SX) -> ca.SX:
    """G(e) = 2 zeta sqrt(rho + |atan e|) (1 + e^2) sign(e), the term of (15), (35), (51), (63).

    Reading of docs/paper-readings.md: the printed ``2ζ√ρ + |arctan e|`` is taken as
    ``2ζ√(ρ + |arctan e|)``, the form consistent with (17), (38).
    """
    return 2 * zeta * ca.sqrt(rho + ca.fabs(ca.atan(e))) * (1 + e**2) * ca.sign(e)


def nts_slope(e: ca.SX, zeta: ca.SX, rho: ca.SX) -> ca.SX:
    """dG/de at every entry of ``e``, by CasADi AD of :func:`nts_term` (never typed in by hand).

    f2 of (17)/(53) is ``x2 * dG/de(x1)``, f2' of (38)/(66) is ``edot * dG/de(e)``.
    At ``e = 0`` AD gives 0, the value the paper assigns there.
    """
    n = e.numel()
    es, zs, rs = ca.SX.sym("e", n), ca.SX.sym("zeta"), ca.SX.sym("rho")
    slope = ca.diag(ca.jacobian(nts_term(es, zs, rs), es))
    f = ca.Function("dG_de", [es, zs, rs], [slope], ["e", "zeta", "rho"], ["dG_de"])
    assert not f.has_free()
    return f(e, zeta, rho)
