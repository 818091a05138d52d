"""The image modules' numeric helpers give NumPy's values."""

from __future__ import annotations

import numpy as np
import pytest

from pileimg import _numeric


@pytest.mark.parametrize("n", [2, 3, 4, 5, 7])
def test_median_helpers_match_numpy(n):
    rng = np.random.default_rng(n)
    a = rng.integers(0, 6, (n, 300)).astype(np.float32) / 3  # many ties
    np.testing.assert_array_equal(_numeric.median_rows(a), np.median(a, axis=0))
    for m in (1, 2, 5, 64, 65):
        v = rng.normal(size=m).astype(np.float32)
        assert _numeric.median1d(v) == np.median(v)
    assert np.isnan(_numeric.median1d(np.array([1.0, np.nan, 2.0], np.float32)))


def test_first_true_rows_is_argmax():
    rng = np.random.default_rng(4)
    for shape in ((5, 40), (40, 300), (250, 1)):
        a = rng.random(shape) > 0.9
        a[:, ::7] = False  # columns without any True
        np.testing.assert_array_equal(_numeric.first_true_rows(a), np.argmax(a, axis=0))


def test_step_edge_holds_the_window_grey_for_any_blur():
    from scipy.special import erf

    # a step from 40 to 170 at row boundary e, blurred: the window's grey sum gives e back
    rows = np.arange(60)
    for e, blur in ((23.3, 0.0), (30.71, 1.5), (25.0, 3.0)):
        lo, hi = 5, 55  # the window: rows lo .. hi - 1, boundaries lo - 0.5 .. hi - 0.5
        if blur == 0:
            cov = np.clip(rows + 0.5 - e, 0.0, 1.0)
        else:  # pixel-integrated Gaussian-blurred step
            sub = np.linspace(-0.5, 0.5, 2001)[None, :] + rows[:, None]
            cov = np.mean(0.5 * (1 + erf((sub - e) / (blur * np.sqrt(2)))), axis=1)
        col = 40.0 + 130.0 * cov
        got = _numeric.step_edge(np.array([col[lo:hi].sum()]), np.array([lo - 0.5]), np.array([hi - 0.5]),
                                 np.array([40.0]), np.array([170.0]))
        assert got[0] == pytest.approx(e, abs=1e-6)


def test_robust_std_is_the_normal_mad_about_the_centre_given():
    rng = np.random.default_rng(5)
    x = rng.normal(3.0, 2.0, 200_001)
    assert _numeric.robust_std(x) == pytest.approx(2.0, rel=0.01)
    assert _numeric.robust_std(x, about=3.0) == pytest.approx(2.0, rel=0.01)
    assert _numeric.robust_std(x, about=0.0) > 2.5  # deviations from another centre are larger


@pytest.mark.parametrize("about", [None, 0.0, 1.7])
def test_robust_std_equals_scipys_normal_mad(about):
    from scipy import stats

    x = np.random.default_rng(4).standard_t(3, size=(37, 5)) * 2.0 + 1.0
    centre = (lambda a, axis: about) if about is not None else np.median
    want = float(stats.median_abs_deviation(x, axis=None, center=centre, scale="normal"))
    assert _numeric.robust_std(x, about=about) == want
