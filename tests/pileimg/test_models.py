"""Tail models: closed form, stable inverse, ODE forms, overhang, derived quantities."""

from __future__ import annotations

import math
from decimal import Decimal, localcontext

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from pileimg.errors import InputError
from pileimg.models import (
    DryTail,
    OverhangError,
    WetTail,
    c_from_c_prime,
    c_prime_from_c,
    dxdh_coef,
    h_of_x_coef,
    r_from_l_e,
    theta_deg,
    turning_points_coef,
    x_of_h_coef,
    zero_crossings_coef,
)

EPS = np.finfo(float).eps
SQRT3 = math.sqrt(3.0)


def x_exact(h: np.ndarray, gamma: float, l_e: float, h_m: float, c: float = 0.0) -> np.ndarray:
    """Correctly rounded eq. (6) (40 significant digits, then rounded to double)."""
    with localcontext() as ctx:
        ctx.prec = 40
        g, le, hm, cc = (Decimal(v) for v in (gamma, l_e, h_m, c))
        return np.array([float((hm - Decimal(v)) / g * (1 - cc * (Decimal(v) + hm)) + le * (hm / Decimal(v)).ln()) for v in h])


def test_closed_form_matches_paper_equation_3():
    m = DryTail(SQRT3, 3.0, 100.0)
    h = np.array([1.0, 10.0, 50.0, 100.0])
    np.testing.assert_allclose(m.x_of_h(h), (100.0 - h) / SQRT3 + 3.0 * np.log(100.0 / h), rtol=1e-15)
    assert m.x_of_h(np.array([100.0]))[0] == 0.0
    assert m.theta_deg == pytest.approx(60.0, rel=1e-14)


def test_wet_closed_form_matches_paper_equation_6_and_reduces_to_dry():
    c = c_from_c_prime(0.39, gamma=SQRT3, eta=0.002)  # paper: c = sqrt(3)/2 c' eta
    assert c == pytest.approx(SQRT3 / 2 * 0.39 * 0.002, rel=1e-15)
    w = WetTail(SQRT3, 1 / 0.35, 80.0, c)
    h = np.geomspace(0.5, 80.0, 9)
    ref = (80.0 - h) / SQRT3 * (1 - c * (h + 80.0)) + (1 / 0.35) * np.log(80.0 / h)
    np.testing.assert_allclose(w.x_of_h(h), ref, rtol=1e-14)
    np.testing.assert_array_equal(WetTail(1.2, 0.7, 5.0, 0.0).x_of_h(h), DryTail(1.2, 0.7, 5.0).x_of_h(h))


def test_coefficient_form_equals_closed_form():
    for m in (DryTail(0.98, 0.15, 20.0), WetTail(SQRT3, 3.0, 100.0, 0.0013)):
        h = np.geomspace(1e-3, m.h_m, 50)
        np.testing.assert_allclose(x_of_h_coef(h, *m.coefficients), m.x_of_h(h), rtol=1e-12, atol=1e-12 * m.h_m)


@pytest.mark.parametrize("gamma", [0.05, 1.0, SQRT3, 50.0])
@pytest.mark.parametrize("ratio", [1e-8, 1e-3, 1.0, 1e3])
def test_dry_inverse_is_stable_over_stiff_range(gamma, ratio):
    h_m = 2.0
    m = DryTail(gamma, ratio * h_m, h_m)
    h = np.geomspace(1e-6, 1.0, 60) * h_m
    x = x_exact(h, gamma, m.l_e, h_m)
    got = m.h_of_x(x)
    assert np.all(np.isfinite(got))
    # Forward error bound from the conditioning of h(x): |dh| <= k eps (|x| + h_m/gamma) / |x'(h)| + k eps h.
    bound = 8 * EPS * (np.abs(x) + h_m / gamma + m.l_e * abs(math.log(h_m))) / np.abs(m.dxdh(h)) + 8 * EPS * h
    assert np.all(np.abs(got - h) <= bound)


def test_naive_lambert_form_would_overflow_but_wright_omega_does_not():
    m = DryTail(SQRT3, 1e-8, 1.0)
    # The Lambert-W form needs exp(h_m / (gamma l_e)) = exp(5.8e7): overflow.
    with np.errstate(over="ignore"):
        assert not np.isfinite(np.exp(m.h_m / (m.gamma * m.l_e)))
    h = np.array([1e-6, 0.3, 0.999])
    np.testing.assert_allclose(m.h_of_x(m.x_of_h(h)), h, rtol=1e-9)


def test_dry_inverse_matches_bracketed_reference_twin():
    m = DryTail(0.98, 0.15, 20.0)
    x = np.array([0.0, 0.1, 1.0, 5.0, 20.0, 40.0])
    # plain scalar bisection-type root search in s = ln h
    ref = [math.exp(brentq(lambda s, xt=xt: float(m.x_of_h(np.array([math.exp(s)]))[0]) - xt,
                           -700.0, math.log(m.h_m) + 1.0, xtol=1e-15, rtol=4 * EPS, maxiter=500)) for xt in x]
    np.testing.assert_allclose(m.h_of_x(x), ref, rtol=1e-13)


@pytest.mark.parametrize("frac", [0.3, 0.9, 0.99, 0.999])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_wet_inverse_near_overhang(frac, sign):
    c = sign * 0.002
    g, le = SQRT3, 3.0
    h_star = WetTail(g, le, 1.0, abs(c)).overhang_limit_h
    w = WetTail(g, le, frac * h_star, c)
    assert w.overhang_h is None
    h = np.geomspace(1e-6, 1.0, 80) * w.h_m
    x = x_exact(h, g, le, w.h_m, c)
    got = w.h_of_x(x)
    bound = 16 * EPS * (np.abs(x) + w.h_m / g * 2) / np.abs(w.dxdh(h)) + 16 * EPS * h
    assert np.all(np.abs(got - h) <= bound)


def test_wet_inverse_without_log_term():
    w = WetTail(1.3, 0.0, 10.0, 0.01)
    h = np.linspace(0.1, 10.0, 30)
    np.testing.assert_allclose(w.h_of_x(w.x_of_h(h)), h, rtol=1e-12)


def test_overhang_is_reported_not_returned():
    h_star = WetTail(SQRT3, 3.0, 1.0, 0.001).overhang_limit_h
    w = WetTail(SQRT3, 3.0, 1.2 * h_star, 0.001)
    assert w.overhang_h == pytest.approx(h_star, rel=1e-14)
    assert abs(w.dxdh(np.array([h_star]))[0]) < 1e-12
    # dx/dh changes sign there
    assert w.dxdh(np.array([0.99 * h_star]))[0] < 0 < w.dxdh(np.array([1.01 * h_star]))[0]
    with pytest.raises(OverhangError, match=r"dx/dh changes sign at h = "):
        w.h_of_x(np.array([1.0]))
    with pytest.raises(OverhangError):
        w.solve_ode(np.array([0.0, 1.0]))
    # On the coefficient level: x beyond the nose of the branch has no solution.
    A, B, C, D = WetTail(SQRT3, 3.0, 0.5 * h_star, 0.001).coefficients
    x_nose = x_of_h_coef(turning_points_coef(B, C, D)[0], A, B, C, D)
    with pytest.raises(OverhangError):
        h_of_x_coef(np.array([x_nose - 1.0]), A, B, C, D)


def test_zero_crossings_find_both_branches():
    h_star = WetTail(SQRT3, 3.0, 1.0, 0.001).overhang_limit_h
    w = WetTail(SQRT3, 3.0, 0.5 * h_star, 0.001)
    roots = zero_crossings_coef(*w.coefficients)
    assert roots.size == 2
    assert roots[0] == pytest.approx(w.h_m, rel=1e-13)
    np.testing.assert_allclose(x_of_h_coef(roots, *w.coefficients), 0.0, atol=1e-10)


@pytest.mark.parametrize("method", ["Radau", "BDF", "LSODA"])
@pytest.mark.parametrize(
    "model",
    [DryTail(SQRT3, 3.0, 100.0), DryTail(0.98, 0.15, 20.0), DryTail(SQRT3, 1e-4, 1.0), WetTail(SQRT3, 3.0, 300.0, 0.001)],
    ids=["lattice", "lead", "stiff", "wet"],
)
def test_ode_form_matches_closed_form(model, method):
    h = np.geomspace(1e-4, 1.0, 25) * model.h_m
    x = model.x_of_h(h)
    got = model.solve_ode(x, method=method)
    # The ODE is solved to rtol 1e-11 in ln h; the map x -> h amplifies by |x / (h x'(h))|.
    cond = np.abs(x / (h * model.dxdh(h))) + 1
    assert np.all(np.abs(got / h - 1) <= 1e-7 * cond)


def test_ode_rhs_is_inverse_of_dxdh():
    for m in (DryTail(SQRT3, 3.0, 100.0), WetTail(0.98, 0.15, 20.0, 0.004)):
        h = np.geomspace(1e-3, m.h_m, 20)
        np.testing.assert_allclose(m.dhdx(h) * m.dxdh(h), 1.0, rtol=1e-13)


def test_paper_ode_form_5_with_lattice_units():
    r, cp, eta = 0.35, 0.39, 0.002
    c = c_from_c_prime(cp, gamma=SQRT3, eta=eta)
    w = WetTail(SQRT3, 1 / r, 100.0, c)
    h = np.geomspace(1.0, 100.0, 7)
    eq5 = -SQRT3 / (1 + SQRT3 * (1 / (r * h) - cp * eta * h))
    np.testing.assert_allclose(w.dhdx(h), eq5, rtol=1e-14)


def test_derived_quantities():
    assert theta_deg(SQRT3) == pytest.approx(60.0, rel=1e-14)
    assert theta_deg(1.0) == pytest.approx(45.0, rel=1e-14)
    assert r_from_l_e(3.0) == pytest.approx(1 / 3)
    assert r_from_l_e(0.6, grain_size=0.2) == pytest.approx(1 / 3)
    c = c_from_c_prime(0.39, gamma=0.98, eta=0.004, grain_size=0.2)
    assert c_prime_from_c(c, gamma=0.98, eta=0.004, grain_size=0.2) == pytest.approx(0.39, rel=1e-15)
    assert DryTail(SQRT3, 3.0, 10.0).r() == pytest.approx(1 / 3)


@pytest.mark.parametrize("bad", [dict(gamma=0.0), dict(gamma=-1.0), dict(l_e=-0.1), dict(h_m=0.0), dict(h_m=math.nan)])
def test_invalid_parameters(bad):
    kw = dict(gamma=1.0, l_e=1.0, h_m=1.0) | bad
    with pytest.raises(InputError):
        DryTail(**kw)


def test_x_of_h_refuses_nonpositive_heights():
    with pytest.raises(InputError, match="h > 0"):
        DryTail(1.0, 1.0, 1.0).x_of_h(np.array([0.5, 0.0]))


@settings(max_examples=40, deadline=None)
@given(
    gamma=st.floats(0.05, 50.0),
    log_ratio=st.floats(-8.0, 3.0),
    h_m=st.floats(1e-2, 1e3),
    frac=st.floats(0.0, 0.95),
)
@example(gamma=1.0, log_ratio=3.0, h_m=1.0, frac=0.0)  # hypothesis found it: x = l_e eps at h = h_m
@example(gamma=0.25, log_ratio=0.0, h_m=0.25, frac=2.225e-309)  # subnormal c: x(h_*) overflowed
def test_inverse_round_trip_and_monotone(gamma, log_ratio, h_m, frac):
    l_e = 10.0**log_ratio * h_m
    c0 = WetTail(gamma, l_e, h_m, 1.0)
    # choose c so that h_m = h_* / frac' (no overhang): h_* solves 2 c h^2 - h - gamma l_e = 0
    c = frac * (h_m + gamma * l_e) / (2 * h_m**2) if frac > 0 else 0.0
    assert c0.gamma == gamma
    m = WetTail(gamma, l_e, h_m, c)
    h = np.geomspace(1e-5, 1.0, 30) * h_m
    x = m.x_of_h(h)
    assert np.all(np.diff(x) < 0)  # single valued tail
    back = m.h_of_x(x)
    # backward error: x(h(x)) reproduces x to rounding of the terms, plus the change of x from
    # rounding h itself (|dx/dh| h = h/gamma (1 + ...) + l_e): near h = h_m the log terms vanish
    # and that l_e eps is all that any float64 inverse can reach
    resid = np.abs(m.x_of_h(back) - x)
    assert np.all(resid <= 64 * EPS * (np.abs(x) + h_m / gamma * (1 + c * 2 * h_m)
                                       + l_e * (1 + abs(math.log(h_m)) + np.abs(np.log(h)))))


@settings(max_examples=25, deadline=None)
@given(gamma=st.floats(0.05, 50.0), log_ratio=st.floats(-8.0, 3.0), scale=st.floats(1e-3, 1e3))
def test_dry_model_scale_equivariance(gamma, log_ratio, scale):
    """Lengths scale together: x(h; s l_e, s h_m)(s h) = s x(h; l_e, h_m)(h)."""
    m = DryTail(gamma, 10.0**log_ratio, 1.0)
    ms = DryTail(gamma, 10.0**log_ratio * scale, scale)
    h = np.geomspace(1e-4, 1.0, 10)
    np.testing.assert_allclose(ms.x_of_h(scale * h), scale * m.x_of_h(h), rtol=1e-12, atol=1e-13 * scale * (1 + 1 / gamma))


def test_turning_points_and_dxdh():
    B, C, D = -0.5, 0.01, -3.0
    roots = turning_points_coef(B, C, D)
    np.testing.assert_allclose(dxdh_coef(roots, B, C, D), 0.0, atol=1e-14)
    assert turning_points_coef(-1.0, 0.0, -1.0).size == 0  # dry, physical: monotone


def test_zero_crossing_found_without_turning_points_far_from_unit_height():
    # Wet fit of dry data: C at round-off level, no turning point, root near h = 8.
    from pileimg.models import zero_crossings_coef

    B, D, C = -1.0 / 0.98, -0.15, -8e-18
    h_m = 8.0
    A = -(B * h_m + C * h_m**2 + D * math.log(h_m))
    roots = zero_crossings_coef(A, B, C, D)
    assert roots.size == 1 and roots[0] == pytest.approx(h_m, rel=1e-12)
    for h_m in (1e-6, 3e-3, 40.0, 5e5):
        A = -(B * h_m + D * math.log(h_m))
        assert zero_crossings_coef(A, B, 0.0, D)[0] == pytest.approx(h_m, rel=1e-10)
