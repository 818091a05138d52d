"""δ(h) = x(h) − (h_m − h)/γ binned: against a plain-loop reference and invariants."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.average import bin_edges, deviation, deviation_profile
from pileimg.errors import InputError
from pileimg.models import DryTail


def _reference(h, x, gamma, h_m, edges):
    """Plain loop over bins (the reference twin)."""
    d = x - (h_m - h) / gamma
    rows = []
    for i in range(len(edges) - 1):
        last = i == len(edges) - 2
        m = (h >= edges[i]) & ((h <= edges[i + 1]) if last else (h < edges[i + 1]))
        if m.sum():
            rows.append((0.5 * (edges[i] + edges[i + 1]), d[m].mean(),
                         d[m].std(ddof=1) if m.sum() > 1 else np.nan, int(m.sum())))
    return np.array(rows, dtype=float)


def test_matches_plain_loop_on_the_dry_tail():
    rng = np.random.default_rng(0)
    tail = DryTail(0.98, 0.15, 8.0)
    h = rng.uniform(0.01, 8.0, 5000)
    x = tail.x_of_h(h) + rng.normal(0, 0.01, h.size)
    out = deviation_profile(h, x, gamma=0.98, h_m=8.0, bin_width=0.25)
    ref = _reference(h, x, 0.98, 8.0, bin_edges(h, 0.25))
    np.testing.assert_allclose(out[["h", "mean", "std", "count"]].to_numpy(), ref, rtol=1e-12, atol=1e-12)
    # the mean follows l_e ln(h_m / h) (the paper's Fig. 1c)
    mid = out["h"].to_numpy()
    expect = np.array([np.mean(0.15 * np.log(8.0 / h[(h >= c - 0.125) & (h < c + 0.125)])) for c in mid])
    np.testing.assert_allclose(out["mean"], expect, atol=2e-3)
    assert list(out.columns) == ["h", "mean", "std", "count"]
    assert out["count"].dtype == np.int64


def test_straight_profile_has_zero_deviation_and_per_point_h_m():
    h = np.tile(np.linspace(0.5, 5.0, 10), 2)
    hm = np.repeat([6.0, 7.0], 10)
    x = (hm - h) / 1.2
    out = deviation_profile(h, x, gamma=1.2, h_m=hm, edges=[0.0, 2.5, 5.0])
    np.testing.assert_allclose(out["mean"], 0.0, atol=1e-12)
    np.testing.assert_allclose(out["std"], 0.0, atol=1e-12)
    assert out["count"].tolist() == [8, 12]  # 0.5, 1.0, 1.5, 2.0 per profile below 2.5


def test_empty_bins_and_single_points():
    out = deviation_profile([0.1, 2.9], [1.0, 1.0], gamma=1.0, h_m=3.0, bin_width=1.0, keep_empty=True)
    assert out["count"].tolist() == [1, 0, 1]
    assert np.isnan(out["std"]).all() and np.isnan(out["mean"].iloc[1])
    assert len(deviation_profile([0.1, 2.9], [1.0, 1.0], gamma=1.0, h_m=3.0, bin_width=1.0)) == 2


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"gamma": 0.0, "h_m": 1.0, "bin_width": 0.1}, "gamma"),
        ({"gamma": 1.0, "h_m": 1.0}, "exactly one"),
        ({"gamma": 1.0, "h_m": 1.0, "bin_width": 0.1, "edges": [0, 1]}, "exactly one"),
        ({"gamma": 1.0, "h_m": 1.0, "edges": [1, 0]}, "increasing"),
        ({"gamma": 1.0, "h_m": [1.0, 2.0, 3.0], "bin_width": 0.1}, "h_m"),
        ({"gamma": 1.0, "h_m": 1.0, "bin_width": -1}, "bin_width"),
    ],
)
def test_bad_input(kw, msg):
    with pytest.raises(InputError, match=msg):
        deviation_profile([0.1, 0.2], [1.0, 2.0], **kw)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(2, 200),
    shift=st.floats(-10, 10),
    gamma=st.floats(0.2, 3.0),
    seed=st.integers(0, 2**16),
)
def test_invariants(n, shift, gamma, seed):
    rng = np.random.default_rng(seed)
    h = rng.uniform(0.0, 5.0, n)
    x = rng.uniform(0.0, 10.0, n)
    edges = np.linspace(0.0, 5.0, 11)
    a = deviation_profile(h, x, gamma=gamma, h_m=5.0, edges=edges)
    b = deviation_profile(h, x + shift, gamma=gamma, h_m=5.0, edges=edges)
    assert a["count"].sum() == n  # every point lands in one bin
    np.testing.assert_allclose(b["mean"], a["mean"] + shift, atol=1e-9)  # shift equivariance
    np.testing.assert_allclose(b["std"], a["std"], atol=1e-9, equal_nan=True)
    # permutation invariance
    p = rng.permutation(n)
    c = deviation_profile(h[p], x[p], gamma=gamma, h_m=5.0, edges=edges)
    np.testing.assert_allclose(c["mean"], a["mean"], atol=1e-9)
    np.testing.assert_allclose(deviation(h, x, gamma=gamma, h_m=5.0), x - (5.0 - h) / gamma)
