"""Guarded nonsmooth primitives, the nonsingular terminal term G(e) and their smoothed surrogates.

``|x|^b`` with ``b < 1`` has an infinite derivative in ``x`` and a NaN
derivative in ``b`` (``0 * log 0``) at ``x = 0``, and controller arguments
are exactly 0 at t = 0.  The guarded forms below keep every value (``|0|^b = 0``;
elsewhere ``exp(b log|x|)``, within ``|b log|x|| + 2`` ulps of ``|x|**b``) and select
a zero derivative branch at exactly ``x = 0``, so every gradient with respect to
gains stays finite.

Smoothing.  Every primitive takes an optional width ``delta`` (an SX entry of ``p``, the
``numerics`` group of a smoothed :class:`~workbench.loop.closed_loop.ClosedLoop`).  With
``delta = None`` the expression is the nominal one, unchanged.  With a width:

- ``|x|     -> sqrt(x^2 + delta^2)``
- ``sign(x) -> x / sqrt(x^2 + delta^2)``
- ``sig^b(x) = |x|^b sign(x) -> x (x^2 + delta^2)^((b - 1)/2)``: 0 at 0, slope ``delta^(b-1)`` there
  instead of infinite, and within a relative ``(1 - b) delta^2 / (2 x^2)`` of ``sig^b`` for ``|x| >> delta``.

In place of one width the primitives take a :class:`SiteWidths`: every element of every primitive's
argument gets its own width, an entry of the symbol vector ``delta``, and its argument is recorded
(the linearised sensitivity estimate, :mod:`workbench.sensitivity.linearised`).
"""

from __future__ import annotations

import casadi as ca


class SiteWidths:
    """One smoothing width per element of every primitive's argument (entries of ``delta``, at most
    ``capacity``), each argument recorded in the order of ``delta``.

    >>> sites = SiteWidths(4)
    >>> x = ca.SX.sym("x")
    >>> magnitude(x, sites), sites.count
    (SX(sqrt((sq(x)+sq(delta_site_0)))), 1)
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.delta = ca.SX.sym("delta_site", capacity)
        self.arguments: list[ca.SX] = []

    @property
    def count(self) -> int:
        """How many widths are handed out."""
        return sum(a.numel() for a in self.arguments)

    def widths(self, x: ca.SX) -> ca.SX:
        """The next ``x.numel()`` entries of ``delta`` in the shape of ``x``, recording ``x``."""
        start = self.count
        if start + x.numel() > self.capacity:
            raise ValueError(f"more than {self.capacity} smoothed sites")
        self.arguments.append(x)
        return ca.reshape(self.delta[start : start + x.numel()], x.shape)


Width = ca.SX | SiteWidths | None  # None: nominal; an SX: the smoothing width; SiteWidths: one per site


def _width(delta: Width, x: ca.SX) -> ca.SX | None:
    """The smoothing width of ``delta`` for argument ``x`` (None for the nominal form and constants)."""
    if isinstance(delta, SiteWidths):
        x = ca.SX(x)
        return None if x.is_constant() else delta.widths(x)
    return delta


def abs_pow(x: ca.SX, b: ca.SX | float) -> ca.SX:
    """``|x|^b`` for ``b >= 0``, with finite derivatives at ``x = 0``.

    >>> float(ca.evalf(abs_pow(ca.SX(-4.0), 0.5)))
    2.0
    """
    a = ca.fabs(x)
    nonzero = a > 0
    base = ca.if_else(nonzero, a, 1.0)
    # exp(b log a) rather than a**b: equal to a few ulps, and terms of one base share the log
    # (sig^p and sig^(2p-1) of the filter (32)); libm's pow costs about one log plus one exp.
    return ca.if_else(nonzero, ca.exp(b * ca.log(base)), 0.0)


def magnitude(x: ca.SX, delta: Width = None) -> ca.SX:
    """``|x|``, or ``sqrt(x^2 + delta^2)`` with a smoothing width.

    >>> float(ca.evalf(magnitude(ca.SX(3.0), ca.SX(4.0))))
    5.0
    """
    width = _width(delta, x)
    return ca.fabs(x) if width is None else ca.sqrt(x * x + width * width)


def sign(x: ca.SX, delta: Width = None) -> ca.SX:
    """``sign(x)`` (``sign(0) = 0``), or ``x / sqrt(x^2 + delta^2)`` with a smoothing width.

    >>> float(ca.evalf(sign(ca.SX(3.0), ca.SX(4.0))))
    0.6
    """
    width = _width(delta, x)
    return ca.sign(x) if width is None else x / magnitude(x, width)


def sig(x: ca.SX, b: ca.SX | float, delta: Width = None) -> ca.SX:
    """``sig^b(x) = |x|^b sign(x)`` with ``sign(0) = 0`` (paper's notation); smoothed with a width.

    >>> float(ca.evalf(sig(ca.SX(-4.0), 0.5)))
    -2.0
    """
    width = _width(delta, x)
    if width is None:
        return abs_pow(x, b) * ca.sign(x)
    return x * ca.exp((b - 1) / 2 * ca.log(x * x + width * width))


def nts_term(e: ca.SX, zeta: ca.SX, rho: ca.SX, delta: Width = None) -> ca.SX:
    """G(e) = 2 zeta sqrt(rho + |atan e|) (1 + e^2) sign(e), the term of (15), (35), (51), (63).

    Reading of docs/paper-readings.md: the printed ``2ζ√ρ + |arctan e|`` is taken as
    ``2ζ√(ρ + |arctan e|)``, the form consistent with (17), (38).

    >>> float(ca.evalf(nts_term(ca.SX(0.0), 1.0, 1.0)))
    0.0
    """
    return 2 * zeta * ca.sqrt(rho + magnitude(ca.atan(e), delta)) * (1 + e**2) * sign(e, delta)


def nts_slope(e: ca.SX, zeta: ca.SX, rho: ca.SX, delta: Width = None) -> ca.SX:
    """dG/de at every entry of ``e``, by CasADi AD of :func:`nts_term` (never typed in by hand).

    f2 of (17)/(53) is ``x2 * dG/de(x1)``, f2' of (38)/(66) is ``edot * dG/de(e)``.
    At ``e = 0`` AD gives 0, the value the paper assigns there.

    >>> float(ca.evalf(nts_slope(ca.SX(0.0), 1.0, 1.0)))
    0.0
    """
    if isinstance(delta, SiteWidths):  # AD in place: the sites' arguments are recorded in terms of e
        es = ca.SX.sym("e", e.numel())
        start = len(delta.arguments)
        slope = ca.diag(ca.jacobian(nts_term(es, zeta, rho, delta), es))
        delta.arguments[start:] = [ca.substitute(a, es, ca.vec(e)) for a in delta.arguments[start:]]
        return ca.reshape(ca.substitute(slope, es, ca.vec(e)), e.shape)
    n, width = e.numel(), _width(delta, e)
    es, zs, rs, ds = ca.SX.sym("e", n), ca.SX.sym("zeta"), ca.SX.sym("rho"), ca.SX.sym("delta")
    slope = ca.diag(ca.jacobian(nts_term(es, zs, rs, None if width is None else ds), es))
    f = ca.Function("dG_de", [es, zs, rs, ds], [slope], ["e", "zeta", "rho", "delta"], ["dG_de"])
    assert not f.has_free()
    return f(e, zeta, rho, 0.0 if width is None else width)
