"""The default fitter: weighted linear least squares in x(h) form."""

from __future__ import annotations

import json
import math
from decimal import Decimal, localcontext

import numpy as np
import pytest
from scipy.optimize import curve_fit

from pileimg import make_profile_table
from pileimg.errors import FitError, InputError
from pileimg.fit import FitResult, FitWarning, UncertaintyWarning, fit_profiles, fit_tail
from pileimg.models import DryTail, WetTail

SQRT3 = math.sqrt(3.0)


def x_exact(h, gamma, l_e, h_m, c=0.0):
    """Exact data: eq. (6) correctly rounded to double (40-digit decimal arithmetic)."""
    with localcontext() as ctx:
        ctx.prec = 40
        g, le, hm, cc = (Decimal(v) for v in (gamma, l_e, h_m, c))
        return np.array([float((hm - Decimal(v)) / g * (1 - cc * (Decimal(v) + hm)) + le * (hm / Decimal(v)).ln()) for v in h])


def rel(a, b):
    return abs(a / b - 1.0)


def assert_all_finite(res: FitResult):
    for p in res.params.values():
        assert math.isfinite(p.value) and math.isfinite(p.stderr), p
        assert all(math.isfinite(v) for v in p.ci95), p
    assert np.all(np.isfinite(res.residuals))


# --- exact data, stiff and extreme cases: recovered to 1e-6 relative, no warning, no NaN -----

@pytest.mark.parametrize("gamma", [0.05, 1.0, SQRT3, 50.0])
@pytest.mark.parametrize("ratio", [1e-8, 1e-4, 1.0, 1e3])
@pytest.mark.parametrize("h_low", [1e-6, 1e-2])
def test_dry_exact_recovery_stiff(gamma, ratio, h_low):
    h_m = 3.0
    l_e = ratio * h_m
    h = np.geomspace(h_low, 1.0, 200) * h_m
    res = fit_tail(h, x_exact(h, gamma, l_e, h_m), model="dry")
    assert rel(res["gamma"].value, gamma) < 1e-6
    assert rel(res["l_e"].value, l_e) < 1e-6
    assert rel(res["h_m"].value, h_m) < 1e-6
    assert rel(res["theta_deg"].value, math.degrees(math.atan(gamma))) < 1e-6
    assert rel(res["r"].value, 1 / l_e) < 1e-6
    assert_all_finite(res)


@pytest.mark.parametrize("gamma", [0.05, SQRT3, 50.0])
@pytest.mark.parametrize("ratio", [1e-8, 1e-2, 1.0, 1e3])
@pytest.mark.parametrize("frac", [0.3, 0.9, 0.99, 0.999])
def test_wet_exact_recovery_close_to_overhang(gamma, ratio, frac):
    """h_m = frac * h_*, where h_* is the overhang (dx/dh = 0); h from 1e-6 h_m."""
    c = 0.002
    l_e = ratio * 1.0
    h_star = WetTail(gamma, l_e, 1.0, c).overhang_limit_h
    w = WetTail(gamma, l_e, frac * h_star, c)
    h = np.geomspace(1e-6, 1.0, 300) * w.h_m
    res = fit_tail(h, x_exact(h, gamma, l_e, w.h_m, c), model="wet", eta=0.01)
    assert rel(res["gamma"].value, gamma) < 1e-6
    assert rel(res["l_e"].value, l_e) < 1e-6
    assert rel(res["c"].value, c) < 1e-6
    assert rel(res["h_m"].value, w.h_m) < 1e-6
    assert rel(res["c_prime"].value, 2 * c / (gamma * 0.01)) < 1e-6
    assert "overhang" not in res.info
    assert_all_finite(res)


def test_fixed_gamma_exact():
    h = np.geomspace(1.0, 200.0, 100)
    res = fit_tail(h, x_exact(h, SQRT3, 3.0, 200.0), gamma=SQRT3)
    assert res["gamma"].fixed and res["gamma"].value == SQRT3 and res["gamma"].stderr == 0.0
    assert rel(res["l_e"].value, 3.0) < 1e-10
    assert rel(res["h_m"].value, 200.0) < 1e-10
    assert res.dof == 100 - 2


def test_fixed_gamma_biases_when_wrong_and_is_used():
    h = np.geomspace(1.0, 200.0, 100)
    x = x_exact(h, SQRT3, 3.0, 200.0)
    res = fit_tail(h, x, gamma=1.5)
    assert rel(res["l_e"].value, 3.0) > 1e-3  # the constraint is really applied


def test_several_profiles_share_gamma_and_l_e_with_one_offset_each():
    gamma, l_e = 0.98, 0.15
    h_ms = [12.0, 14.5, 20.0]
    hs, xs, gs = [], [], []
    for i, hm in enumerate(h_ms):
        h = np.geomspace(0.05, hm, 40 + 10 * i)
        hs.append(h)
        xs.append(x_exact(h, gamma, l_e, hm))
        gs.append(np.full(h.size, f"p{i}"))
    res = fit_tail(np.concatenate(hs), np.concatenate(xs), groups=np.concatenate(gs))
    assert res.groups == ["p0", "p1", "p2"]
    assert rel(res["gamma"].value, gamma) < 1e-9 and rel(res["l_e"].value, l_e) < 1e-9
    for i, hm in enumerate(h_ms):
        assert rel(res.h_m[f"p{i}"], hm) < 1e-9
        assert rel(res[f"h_m[p{i}]"].value, hm) < 1e-9
    assert res.dof == sum(h.size for h in hs) - 3 - 2


def test_joint_fit_matches_dense_reference_twin():
    """The within transformation equals an explicit design with one dummy column per profile."""
    rng = np.random.default_rng(7)
    m1, m2 = DryTail(1.1, 0.4, 10.0), DryTail(1.1, 0.4, 13.0)
    h1, h2 = np.sort(rng.uniform(0.1, 10, 80)), np.sort(rng.uniform(0.1, 13, 60))
    h = np.r_[h1, h2]
    x = np.r_[m1.x_of_h(h1), m2.x_of_h(h2)] + rng.normal(0, 0.05, h.size)
    sig = rng.uniform(0.03, 0.08, h.size)
    g = np.r_[np.zeros(80, int), np.ones(60, int)]
    res = fit_tail(h, x, groups=g, sigma=sig)
    X = np.column_stack([g == 0, g == 1, h, np.log(h)]).astype(float) / sig[:, None]
    beta, *_ = np.linalg.lstsq(X, x / sig, rcond=None)
    cov = np.linalg.inv(X.T @ X)
    assert res.coef["A"] == pytest.approx(beta[:2], rel=1e-10)
    assert res.coef["B"] == pytest.approx(beta[2], rel=1e-10)
    assert res.coef["D"] == pytest.approx(beta[3], rel=1e-10)
    assert res["gamma"].stderr == pytest.approx(math.sqrt(cov[2, 2]) / beta[2] ** 2, rel=1e-8)
    assert res["l_e"].stderr == pytest.approx(math.sqrt(cov[3, 3]), rel=1e-8)
    np.testing.assert_allclose(res.coef["var_offset"], np.diag(cov)[:2], rtol=1e-8)
    np.testing.assert_allclose(np.array(res.coef["cov_shared"]), cov[2:, 2:], rtol=1e-8)


def test_matches_curve_fit_values_and_stderr():
    rng = np.random.default_rng(3)
    m = DryTail(SQRT3, 3.0, 100.0)
    h = np.geomspace(1.0, 100.0, 300)
    x = m.x_of_h(h) + rng.normal(0.0, 0.4, h.size)

    def f(hh, g, le, hm):
        return (hm - hh) / g + le * np.log(hm / hh)

    popt, pcov = curve_fit(f, h, x, p0=[1.5, 2.0, 90.0])
    res = fit_tail(h, x)
    for i, name in enumerate(["gamma", "l_e", "h_m"]):
        assert res[name].value == pytest.approx(popt[i], rel=1e-7)
        assert res[name].stderr == pytest.approx(math.sqrt(pcov[i, i]), rel=1e-4)
    # ci95 uses Student t with dof = n - 3
    from scipy import stats

    q = stats.t.ppf(0.975, h.size - 3)
    assert res["l_e"].ci95[1] - res["l_e"].value == pytest.approx(q * res["l_e"].stderr, rel=1e-12)


def test_absolute_sigma_uses_normal_quantile_and_unscaled_covariance():
    rng = np.random.default_rng(4)
    m = DryTail(1.0, 1.0, 10.0)
    h = np.geomspace(0.1, 10.0, 100)
    x = m.x_of_h(h) + rng.normal(0.0, 0.1, h.size)
    a = fit_tail(h, x, sigma=0.1)
    b = fit_tail(h, x, sigma=0.2)
    assert b["l_e"].value == pytest.approx(a["l_e"].value, rel=1e-12)
    assert b["l_e"].stderr == pytest.approx(2 * a["l_e"].stderr, rel=1e-12)
    assert a["l_e"].ci95[1] - a["l_e"].value == pytest.approx(1.959963984540054 * a["l_e"].stderr, rel=1e-12)
    assert a.absolute_sigma and a.redchi == pytest.approx(a.chi2 / 97)


def test_aic_bic_prefer_the_true_model():
    rng = np.random.default_rng(5)
    h = np.geomspace(1.0, 100.0, 400)
    dry = DryTail(SQRT3, 3.0, 100.0).x_of_h(h) + rng.normal(0, 0.2, h.size)
    wet = WetTail(SQRT3, 3.0, 100.0, 0.003).x_of_h(h) + rng.normal(0, 0.2, h.size)
    assert fit_tail(h, wet, model="wet").bic < fit_tail(h, wet, model="dry").bic
    assert fit_tail(h, wet, model="wet").aic < fit_tail(h, wet, model="dry").aic
    assert fit_tail(h, dry, model="dry").bic < fit_tail(h, dry, model="wet").bic


def test_hmin_drops_the_foot():
    h = np.geomspace(0.01, 50.0, 100)
    x = x_exact(h, 0.98, 0.15, 50.0)
    x[h < 0.5] += 3.0  # a foot that does not follow the model
    res = fit_tail(h, x, hmin=0.5)
    assert res.n_points == int(np.count_nonzero(h >= 0.5))
    assert res.info["n_dropped"] == int(np.count_nonzero(h < 0.5))
    assert rel(res["l_e"].value, 0.15) < 1e-8


def test_predict_x_and_residuals():
    h = np.geomspace(0.5, 30.0, 50)
    x = x_exact(h, 1.2, 0.5, 30.0)
    res = fit_tail(h, x)
    np.testing.assert_allclose(res.predict_x(h), x, rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(res.residuals)) < 1e-12
    np.testing.assert_allclose(res.predict_x(h), DryTail(1.2, 0.5, 30.0).x_of_h(h), rtol=1e-10, atol=1e-10)


def test_json_round_trip(tmp_path):
    rng = np.random.default_rng(8)
    h = np.geomspace(0.5, 30.0, 60)
    g = np.repeat(["a", "b"], 30)
    x = WetTail(1.2, 0.5, 30.0, 0.004).x_of_h(h) + rng.normal(0, 0.02, h.size)
    res = fit_tail(h, x, model="wet", groups=g, eta=0.002, units="cm")
    back = FitResult.from_json(res.to_json())
    assert back.summary() == res.summary()
    assert back.params == res.params
    np.testing.assert_array_equal(back.residuals, res.residuals)
    np.testing.assert_array_equal(back.predict_x(h[:5], group="b"), res.predict_x(h[:5], group="b"))
    path = res.save(tmp_path / "fit.json")
    loaded = FitResult.load(path)
    assert loaded.aic == res.aic and loaded.bic == res.bic and loaded.h_m == res.h_m
    s = res.summary()
    assert set(s) >= {"model", "params", "units", "n_points", "method", "runtime_s"}
    assert set(s["params"]["c_prime"]) == {"value", "stderr", "ci95"}
    json.dumps(s, allow_nan=False)
    assert "gamma" in res.report() and "ci95" in res.report()
    with pytest.raises(InputError):
        FitResult.from_json('{"format": "other"}')


def test_fit_profiles_joint_and_by():
    gamma, l_e = SQRT3, 3.0
    parts = []
    for side, hm in (("left", 100.0), ("right", 103.0)):
        h = np.geomspace(1.0, hm, 80)
        parts.append(make_profile_table(h, x_exact(h, gamma, l_e, hm), side=side, sample="s1", time=5.0, units="lattice"))
    import pandas as pd

    from pileimg.profiles import ProfileTable

    table = ProfileTable(pd.concat([p.data for p in parts], ignore_index=True), parts[0].meta)
    joint = fit_profiles(table, model="dry")
    assert joint.groups == ["s1/5/left", "s1/5/right"]
    assert joint.units["l_e"] == "lattice"
    assert rel(joint["l_e"].value, l_e) < 1e-9
    assert rel(joint.h_m["s1/5/right"], 103.0) < 1e-9
    by = fit_profiles(table, model="dry", by="side")
    assert set(by) == {"left", "right"}
    assert rel(by["right"]["h_m"].value, 103.0) < 1e-9
    with pytest.raises(InputError):
        fit_profiles(table, by="colour")


# --- warnings and bad input -------------------------------------------------------------------

def test_no_dof_warns_and_gives_nan_uncertainty():
    h = np.array([1.0, 2.0, 5.0])
    x = DryTail(1.0, 1.0, 6.0).x_of_h(h)
    with pytest.warns(UncertaintyWarning, match="degrees of freedom"):
        res = fit_tail(h, x)
    assert rel(res["l_e"].value, 1.0) < 1e-10
    assert math.isnan(res["l_e"].stderr)


def test_rank_deficient_design_is_an_error():
    h = np.array([1.0, 1.0, 2.0, 2.0])
    with pytest.raises(FitError, match="not identifiable"):
        fit_tail(h, np.array([3.0, 3.1, 1.0, 1.1]))


@pytest.mark.parametrize(
    "h, x, match",
    [
        ([1.0, 2.0], [1.0, 0.5], "need at least 3"),
        ([2.0, 2.0, 2.0, 2.0], [1.0, 2.0, 3.0, 4.0], "all heights are equal"),
        ([0.0, 1.0, 2.0, 3.0], [3.0, 2.0, 1.0, 0.0], "h must be > 0"),
        ([-1.0, 1.0, 2.0, 3.0], [3.0, 2.0, 1.0, 0.0], "h must be > 0"),
        ([1.0, np.nan, 2.0, 3.0], [3.0, 2.0, 1.0, 0.0], "NaN or infinite"),
        ([1.0, 2.0, 3.0, 4.0], [3.0, np.inf, 1.0, 0.0], "NaN or infinite"),
        ([1.0, 2.0, 3.0], [3.0, 2.0], "one length"),
    ],
)
def test_bad_input(h, x, match):
    with pytest.raises(InputError, match=match):
        fit_tail(np.array(h), np.array(x))


def test_bad_options():
    h = np.geomspace(1, 10, 10)
    x = DryTail(1.0, 1.0, 10.0).x_of_h(h)
    for kw in (dict(model="damp"), dict(method="magic"), dict(gamma=-1.0), dict(sigma=-1.0), dict(sigma=np.ones(3)),
               dict(eta=0.1), dict(model="wet", eta=0.0), dict(grain_size=0.0), dict(hmin=20.0)):
        with pytest.raises(InputError):
            fit_tail(h, x, **kw)


def test_fitted_overhang_inside_data_is_reported():
    h_star = WetTail(SQRT3, 3.0, 1.0, 0.001).overhang_limit_h
    w = WetTail(SQRT3, 3.0, 1.3 * h_star, 0.001)  # the profile curls over below its apex
    h = np.geomspace(1.0, w.h_m, 200)
    with pytest.warns(FitWarning, match="overhangs"):
        res = fit_tail(h, w.x_of_h(h), model="wet")
    assert res.info["overhang"]["h"] == pytest.approx(h_star, rel=1e-8)
    assert rel(res["h_m"].value, w.h_m) < 1e-8  # the root next to the top point, not the lower branch


# --- the fast normal-equations path against its SVD reference twin ------------------------------

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from pileimg.fit._linear import within_cov, within_fast, within_solve  # noqa: E402


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), G=st.integers(1, 4), k=st.integers(1, 4), weighted=st.booleans())
def test_fast_path_matches_svd_reference(seed, G, k, weighted):
    rng = np.random.default_rng(seed)
    n = 40 + 10 * G
    h = rng.uniform(0.1, 20.0, n)
    cols = [h, np.log(h), h * h, np.sqrt(h)][:k]
    Xt = np.array(cols)
    gidx = np.sort(rng.integers(0, G, n))
    gidx[:G] = np.arange(G)  # every profile present
    y = rng.normal(size=n) + Xt.T @ rng.normal(size=k)
    w = rng.uniform(0.5, 2.0, n) if weighted else None
    fast = within_fast(Xt, y, gidx if G > 1 else None, G, w)
    assert fast is not None
    beta, A, resid, ginv, mX, Wg = fast
    ww = w if weighted else np.ones(n)
    beta_r, A_r, resid_r = within_solve(Xt.T, y, gidx, G, ww)
    cs, cos, var_o, ok = within_cov(Xt.T, gidx, G, ww, 1.0)
    assert ok
    np.testing.assert_allclose(beta, beta_r, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(A, A_r, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(resid, resid_r, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(ginv, cs, rtol=1e-8)
    np.testing.assert_allclose(-mX @ ginv, cos, rtol=1e-8, atol=1e-14)
    np.testing.assert_allclose(1.0 / Wg - np.sum((-mX @ ginv) * mX, axis=1), var_o, rtol=1e-8)


def test_ill_conditioned_design_falls_back_to_svd():
    """h over a narrow band: h and ln h nearly collinear (cond(Z) > 1e5): the SVD route is used and
    agrees with an independent least-squares solve."""
    h = np.linspace(50.0, 50.005, 200)
    Xt = np.array([h, np.log(h)])
    assert within_fast(Xt, np.zeros(h.size), None, 1, None) is None
    x = x_exact(h, 0.98, 0.15, 60.0) + 1e-6 * np.sin(np.arange(h.size))
    res = fit_tail(h, x)
    X = np.column_stack([np.ones_like(h), h - h.mean(), np.log(h) - np.log(h).mean()])
    ref, *_ = np.linalg.lstsq(X, x, rcond=None)
    # Both are least-squares solutions: the fitted curves agree even where coefficients are ill determined.
    np.testing.assert_allclose(res.predict_x(h), X @ ref, rtol=0, atol=1e-11)
    assert_all_finite(res)


def test_residual_table_matches_the_model_and_survives_json():
    from pileimg.fit import FitResult, fit_tail
    from pileimg.models import DryTail

    rng = np.random.default_rng(3)
    h = np.tile(np.geomspace(0.05, 7.5, 50), 2)
    groups = np.repeat(["a", "b"], 50)
    x = DryTail(0.98, 0.15, 8.0).x_of_h(h) + np.where(groups == "b", 0.4, 0.0) + rng.normal(0, 0.01, h.size)
    res = fit_tail(h, x, groups=groups, hmin=0.1)
    table = res.residual_table()
    keep = h >= 0.1
    assert len(table) == keep.sum() == res.n_points
    for label in ("a", "b"):
        rows = table[table["profile"] == label]
        sel = keep & (groups == label)
        np.testing.assert_allclose(rows["h"], h[sel])
        np.testing.assert_allclose(rows["residual"], x[sel] - res.predict_x(h[sel], group=label), atol=1e-12)
    back = FitResult.from_json(res.to_json()).residual_table()
    assert back.equals(table)
