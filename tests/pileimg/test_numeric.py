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
