"""G(e), its AD slope against the printed closed forms, and the guarded powers."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
import reference_numpy as ref

from workbench.control.primitives import abs_pow, nts_slope, nts_term, sig

RNG = np.random.default_rng(20211029)


def _slope_function(n: int) -> ca.Function:
    e, zeta, rho = ca.SX.sym("e", n), ca.SX.sym("zeta"), ca.SX.sym("rho")
    return ca.Function("slope", [e, zeta, rho], [nts_slope(e, zeta, rho), nts_term(e, zeta, rho)])


@pytest.mark.parametrize("zeta, rho", [(1e-4, 1e-4), (0.7, 0.3), (2.0, 1e-6)])
def test_ad_slope_matches_closed_forms_17_38(zeta, rho):
    """AD of G against the two-branch closed form of (17)/(38)/(53)/(66), both signs."""
    n = 400
    e = RNG.choice([-1.0, 1.0], n) * 10 ** RNG.uniform(-6, 1.0, n)
    edot = RNG.normal(size=n)
    slope, value = (np.asarray(v).ravel() for v in _slope_function(n)(e, zeta, rho))
    closed = ref.f2_closed_form(e, edot, zeta, rho)
    np.testing.assert_allclose(edot * slope, closed, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(value, ref.G(e, zeta, rho), rtol=1e-13)
    assert (e < 0).sum() > 100 and (e > 0).sum() > 100


def test_slope_at_zero_is_the_papers_zero():
    slope, value = _slope_function(1)(0.0, 1e-4, 1e-4)
    assert float(slope) == 0.0 and float(value) == 0.0
    assert ref.f2_closed_form(np.array([0.0]), np.array([3.0]), 1e-4, 1e-4)[0] == 0.0


def test_guarded_power_values_unchanged():
    x = np.array([-3.0, -1e-12, 0.0, 1e-300, 0.5, 2.0])
    b = 0.37
    xs, bs = ca.SX.sym("x", x.size), ca.SX.sym("b")
    f = ca.Function("f", [xs, bs], [abs_pow(xs, bs), sig(xs, bs)])
    a, s = (np.asarray(v).ravel() for v in f(x, b))
    # exp(b log|x|): within |b log|x|| + 2 ulps of libm's pow (x = 1e-300: b log|x| = -256)
    tol = (np.abs(b * np.log(np.where(x == 0, 1.0, np.abs(x)))) + 2) * np.finfo(float).eps
    assert np.all(np.abs(a - np.abs(x) ** b) <= tol * np.abs(x) ** b)
    assert np.all(np.abs(s - np.abs(x) ** b * np.sign(x)) <= tol * np.abs(x) ** b)
    assert a[x == 0] == 0 and s[x == 0] == 0 and np.all(np.sign(s) == np.sign(x))


def test_guarded_power_has_finite_derivatives_where_the_naive_one_does_not():
    xs, bs = ca.SX.sym("x"), ca.SX.sym("b")
    args = ca.vertcat(xs, bs)
    guarded = ca.Function("g", [xs, bs], [ca.jacobian(sig(xs, bs), args)])
    naive = ca.Function("n", [xs, bs], [ca.jacobian(ca.fabs(xs) ** bs * ca.sign(xs), args)])
    assert np.all(np.isfinite(np.asarray(guarded(0.0, 0.6))))
    assert not np.all(np.isfinite(np.asarray(naive(0.0, 0.6))))
    # away from 0 both are the exact derivative
    np.testing.assert_allclose(np.asarray(guarded(-0.3, 0.6)), np.asarray(naive(-0.3, 0.6)), rtol=1e-14)


def test_site_widths_give_every_primitive_element_its_own_width_and_record_its_argument():
    """With :class:`SiteWidths` each element of each primitive's argument has a width ``delta[k]``; at widths
    ``d`` everywhere every form is the one-width smoothed form, a width changes only its own site, and the
    recorded arguments (also those inside dG/de) are expressions of the caller's symbols."""
    from workbench.control.primitives import SiteWidths, magnitude, nts_slope, sign

    sites = SiteWidths(32)
    x, e, d = ca.SX.sym("x", 3), ca.SX.sym("e", 2), ca.SX.sym("d")
    forms = [sign(x, sites), sig(x, 0.6, sites), magnitude(x, sites), nts_term(e, 0.7, 0.2, sites), nts_slope(e, 0.7, 0.2, sites)]
    one = [sign(x, d), sig(x, 0.6, d), magnitude(x, d), nts_term(e, 0.7, 0.2, d), nts_slope(e, 0.7, 0.2, d)]
    n = sites.count
    assert n == 3 + 3 + 3 + 4 + 4  # nts_term and its slope: |atan e| and sign e per element
    args = ca.Function("args", [x, e], [ca.vertcat(*(ca.vec(a) for a in sites.arguments))])
    assert not args.has_free()
    f = ca.Function("sites", [x, e, sites.delta], forms)
    g = ca.Function("one", [x, e, d], one)
    rng = np.random.default_rng(5)
    xv, ev = 1e-3 * rng.normal(size=3), 1e-3 * rng.normal(size=2)
    widths = np.concatenate([np.full(n, 2e-3), np.zeros(32 - n)])
    for u, v in zip(f(xv, ev, widths), g(xv, ev, 2e-3)):
        np.testing.assert_allclose(np.asarray(u), np.asarray(v), rtol=1e-14)
    wider = widths.copy()
    wider[0] = 1.0  # the first site: sign(x[0])
    changed = [np.asarray(a) - np.asarray(b) for a, b in zip(f(xv, ev, wider), f(xv, ev, widths))]
    assert changed[0][0] != 0 and np.all(changed[0][1:] == 0) and all(np.all(c == 0) for c in changed[1:])
    assert np.allclose(np.asarray(args(xv, ev)).ravel()[:3], xv)
    with pytest.raises(ValueError, match="more than 32"):
        magnitude(ca.SX.sym("y", 32 - n + 1), sites)
