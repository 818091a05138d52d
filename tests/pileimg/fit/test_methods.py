"""h0 variable projection, orthogonal distance, nonlinear LSQ in h(x) space, bootstrap."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from pileimg.errors import InputError
from pileimg.fit import fit_tail
from pileimg.models import DryTail, WetTail

SQRT3 = math.sqrt(3.0)


def rel(a, b):
    return abs(a / b - 1.0)


def test_scipy_odr_is_not_used():
    """scipy.odr warns on import since SciPy 1.17; the fitter must not import it."""
    import sys

    fit_tail(np.geomspace(1, 10, 20), DryTail(1.0, 1.0, 10.0).x_of_h(np.geomspace(1, 10, 20)), method="odr")
    assert "scipy.odr" not in sys.modules


@pytest.mark.parametrize("model", ["dry", "wet"])
@pytest.mark.parametrize("method", ["linear", "odr", "nls"])
def test_exact_recovery_every_method(model, method):
    m = WetTail(0.98, 0.15, 20.0, 0.004 if model == "wet" else 0.0)
    h = np.geomspace(0.01, 20.0, 150)
    g = np.repeat(["a", "b"], 75)
    x = m.x_of_h(h) + np.where(g == "b", 1.5, 0.0)  # profile b: same shape, shifted
    res = fit_tail(h, x, model=model, groups=g, method=method)
    assert rel(res["gamma"].value, 0.98) < 1e-8
    assert rel(res["l_e"].value, 0.15) < 1e-8
    assert rel(res["h_m[a]"].value, 20.0) < 1e-8
    if model == "wet":
        assert rel(res["c"].value, 0.004) < 1e-7


@pytest.mark.parametrize("h0", [-3.0, 0.7, 2.5])
@pytest.mark.parametrize("model", ["dry", "wet"])
def test_h0_variable_projection_recovers_the_origin(h0, model):
    """Heights measured from a wrong origin: h_data = h_true + h0."""
    m = WetTail(SQRT3, 3.0, 100.0, 0.001 if model == "wet" else 0.0)
    h_true = np.geomspace(0.5, 100.0, 200)
    res = fit_tail(h_true + h0, m.x_of_h(h_true), model=model, fit_h0=True)
    assert abs(res["h0"].value - h0) < 1e-6 * 100
    assert rel(res["l_e"].value, 3.0) < 1e-6
    assert rel(res["gamma"].value, SQRT3) < 1e-6
    assert rel(res["h_m"].value, 100.0) < 1e-6
    np.testing.assert_allclose(res.predict_x(h_true + h0), m.x_of_h(h_true), rtol=1e-8, atol=1e-8)


def test_h0_stderr_matches_full_nonlinear_jacobian():
    rng = np.random.default_rng(11)
    m = DryTail(1.2, 2.0, 50.0)
    h = np.geomspace(0.5, 50.0, 300)
    x = m.x_of_h(h) + rng.normal(0, 0.05, h.size)
    res = fit_tail(h + 1.0, x, fit_h0=True, sigma=0.05)

    def resid(p):
        A, B, D, h0 = p
        s = h + 1.0 - h0
        return (x - (A + B * s + D * np.log(s))) / 0.05

    p0 = [res.coef["A"][0], res.coef["B"], res.coef["D"], res.coef["h0"]]
    ref = least_squares(resid, p0, xtol=1e-15, ftol=1e-15, gtol=1e-15)
    np.testing.assert_allclose(ref.x, p0, rtol=1e-6, atol=1e-9)
    cov = np.linalg.inv(ref.jac.T @ ref.jac)
    assert res["h0"].stderr == pytest.approx(math.sqrt(cov[3, 3]), rel=1e-4)
    assert res["l_e"].stderr == pytest.approx(math.sqrt(cov[2, 2]), rel=1e-4)


def test_odr_handles_errors_in_both_coordinates_better():
    """With large h noise, LSQ in x(h) is biased (errors in variables: l_e attenuated); ODR is not."""
    rng = np.random.default_rng(2)
    m = DryTail(1.7, 3.0, 100.0)
    errs_lin, errs_odr, se_odr = [], [], []
    reps = 10
    for _ in range(reps):
        h_true = np.linspace(10.0, 100.0, 800)
        h = h_true + rng.normal(0, 3.0, h_true.size)
        x = m.x_of_h(h_true) + rng.normal(0, 0.3, h_true.size)
        errs_lin.append(fit_tail(h, x, sigma=0.3)["l_e"].value - 3.0)
        odr = fit_tail(h, x, sigma=0.3, sigma_h=3.0, method="odr")
        errs_odr.append(odr["l_e"].value - 3.0)
        se_odr.append(odr["l_e"].stderr)
    sd_mean = np.mean(se_odr) / math.sqrt(reps)
    assert abs(np.mean(errs_odr)) < 3 * sd_mean
    assert np.mean(errs_lin) < -3 * sd_mean  # the bias ODR removes


def test_odr_with_tiny_h_errors_equals_linear():
    rng = np.random.default_rng(5)
    m = DryTail(SQRT3, 3.0, 100.0)
    h = np.geomspace(1, 100, 300)
    x = m.x_of_h(h) + rng.normal(0, 0.3, h.size)
    a = fit_tail(h, x, sigma=0.3)
    b = fit_tail(h, x, sigma=0.3, sigma_h=1e-6, method="odr")
    for name in ("gamma", "l_e", "h_m"):
        assert b[name].value == pytest.approx(a[name].value, rel=1e-6)
        assert b[name].stderr == pytest.approx(a[name].stderr, rel=1e-4)


def test_nls_in_h_space_with_h_noise():
    rng = np.random.default_rng(6)
    m = WetTail(SQRT3, 3.0, 100.0, 0.001)
    x = np.linspace(0.5, 200.0, 400)
    h_true = m.h_of_x(x)
    h = h_true * (1 + rng.normal(0, 0.01, x.size))
    res = fit_tail(h, x, model="wet", method="nls", sigma_h=0.01 * h_true)
    assert res.method == "nls"
    for name, true in (("gamma", SQRT3), ("l_e", 3.0), ("h_m", 100.0), ("c", 0.001)):
        p = res[name]
        assert abs(p.value - true) < 5 * p.stderr, (name, p)
    assert res.redchi == pytest.approx(1.0, abs=0.25)


def test_bootstrap_points_is_reproducible_and_close_to_covariance():
    rng = np.random.default_rng(9)
    m = DryTail(SQRT3, 3.0, 100.0)
    h = np.geomspace(1, 100, 400)
    x = m.x_of_h(h) + rng.normal(0, 0.3, h.size)
    a = fit_tail(h, x, bootstrap=200, rng=np.random.default_rng(1))
    b = fit_tail(h, x, bootstrap=200, rng=np.random.default_rng(1))
    c = fit_tail(h, x)
    assert a.params == b.params
    assert a.method == "linear+bootstrap" and a.info["bootstrap"]["over"] == "points"
    for name in ("gamma", "l_e", "h_m"):
        assert a[name].value == c[name].value
        assert a[name].stderr == pytest.approx(c[name].stderr, rel=0.3)
        assert a[name].ci95[0] < a[name].value < a[name].ci95[1]


def test_bootstrap_over_profiles_sees_profile_to_profile_scatter():
    """Profiles with their own l_e: the covariance (points independent) is too small, the profile
    bootstrap is not."""
    rng = np.random.default_rng(10)
    hs, xs, gs, les = [], [], [], []
    for i in range(12):
        le = 3.0 * (1 + 0.2 * rng.normal())
        les.append(le)
        h = np.geomspace(1, 100, 100)
        hs.append(h)
        xs.append(DryTail(SQRT3, le, 100.0 + i).x_of_h(h) + rng.normal(0, 0.05, h.size))
        gs.append(np.full(h.size, i))
    h, x, g = map(np.concatenate, (hs, xs, gs))
    cov = fit_tail(h, x, groups=g)
    boot = fit_tail(h, x, groups=g, bootstrap=200, rng=3)
    assert boot.info["bootstrap"]["over"] == "profiles"
    sd_mean = np.std(les, ddof=1) / math.sqrt(len(les))
    assert boot["l_e"].stderr > 3 * cov["l_e"].stderr
    assert boot["l_e"].stderr == pytest.approx(sd_mean, rel=0.5)
    assert all(math.isfinite(boot[f"h_m[{i}]"].stderr) for i in range(12))


def test_fit_h0_only_with_linear():
    h = np.geomspace(1, 10, 20)
    with pytest.raises(InputError, match="fit_h0"):
        fit_tail(h, DryTail(1.0, 1.0, 10.0).x_of_h(h), fit_h0=True, method="odr")


@settings(max_examples=15, deadline=None)
@given(shift=st.floats(-50.0, 50.0), scale=st.floats(0.01, 100.0), seed=st.integers(0, 2**32 - 1))
def test_linear_fit_equivariance(shift, scale, seed):
    """Shifting x shifts only the offset (h_m changes, gamma and l_e do not); scaling all lengths
    scales l_e and h_m and leaves gamma. Fits are deterministic."""
    rng = np.random.default_rng(seed)
    m = DryTail(1.3, 2.0, 40.0)
    h = np.geomspace(0.5, 40.0, 80)
    x = m.x_of_h(h) + rng.normal(0, 0.1, h.size)
    base = fit_tail(h, x)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        shifted = fit_tail(h, x + shift)
        scaled = fit_tail(h * scale, x * scale)
    assert shifted["gamma"].value == pytest.approx(base["gamma"].value, rel=1e-9)
    assert shifted["l_e"].value == pytest.approx(base["l_e"].value, rel=1e-9, abs=1e-9)
    assert shifted["l_e"].stderr == pytest.approx(base["l_e"].stderr, rel=1e-7)
    assert scaled["gamma"].value == pytest.approx(base["gamma"].value, rel=1e-9)
    assert scaled["l_e"].value == pytest.approx(scale * base["l_e"].value, rel=1e-8)
    assert scaled["h_m"].value == pytest.approx(scale * base["h_m"].value, rel=1e-9)
    again = fit_tail(h, x)
    assert again.params == base.params


def test_odr_missing_sigma_defaults_to_the_other():
    rng = np.random.default_rng(12)
    m = DryTail(1.0, 0.5, 10.0)
    h = np.linspace(1.0, 10.0, 80) + rng.normal(0, 0.05, 80)
    x = m.x_of_h(np.linspace(1.0, 10.0, 80)) + rng.normal(0, 0.05, 80)
    both = fit_tail(h, x, method="odr", sigma=0.05, sigma_h=0.05)
    only_h = fit_tail(h, x, method="odr", sigma_h=0.05)
    only_x = fit_tail(h, x, method="odr", sigma=0.05)
    for r in (only_h, only_x):
        assert r.absolute_sigma
        for name in ("gamma", "l_e", "h_m"):
            assert r[name].value == pytest.approx(both[name].value, rel=1e-12)
            assert r[name].stderr == pytest.approx(both[name].stderr, rel=1e-12)
