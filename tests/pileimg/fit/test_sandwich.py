"""The budget's linear-cost numerics against their plain reference twins (pileimg.fit._sandwich)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from pileimg.fit._linear import basis
from pileimg.fit._sandwich import (corr_length, corr_length_reference, cr2_residuals, cr2_residuals_dense,
                                   shifted_change_cov, shifted_change_cov_dense, within_design)
from pileimg.models import zero_crossings_coef, zero_crossings_many


def _profiles(rng: np.random.Generator, G: int, n_lo: int, n_hi: int, *, wet: bool, foot: float = 0.02):
    """G profiles of one tail shape plus correlated noise: heights s, profile index g, residual-like e, names."""
    s_parts, g_parts = [], []
    for j in range(G):
        n = int(rng.integers(n_lo, n_hi + 1))
        top = rng.uniform(2.0, 3.0)
        s_parts.append(np.sort(rng.uniform(foot, top, n))[::-1])  # profiles run from their top down, as measured
        g_parts.append(np.full(n, j))
    s, g = np.concatenate(s_parts), np.concatenate(g_parts).astype(np.intp)
    names = ["B", "C", "D"] if wet else ["B", "D"]
    X = basis(s, names)
    e = rng.normal(0, 1, s.size)
    e = np.convolve(e, np.ones(5) / 5, mode="same")  # correlated along the profile
    # residuals of a least-squares fit are orthogonal to the design: project e off it (offsets included)
    d = within_design(s, g, G, names)
    e = e - np.bincount(g, weights=e, minlength=G)[g] / d.counts[g]
    e = e - d.Zs @ (d.bread @ (d.Zs.T @ e))
    return s, g, e, names, X


@pytest.mark.parametrize("wet", [False, True])
@pytest.mark.parametrize(("G", "n_lo", "n_hi", "block"), [(1, 60, 60, 0.1), (7, 30, 90, 0.25), (40, 20, 40, 0.5),
                                                          (25, 5, 12, 1.5)])
def test_cr2_matches_the_dense_twin(wet: bool, G: int, n_lo: int, n_hi: int, block: float) -> None:
    rng = np.random.default_rng(G * 100 + n_lo + wet)
    s, g, e, names, _ = _profiles(rng, G, n_lo, n_hi, wet=wet)
    d = within_design(s, g, G, names)
    heap = (np.arange(G) % 2)[g]  # two heaps
    cluster = heap * 1000 + np.floor((s - s.min()) / block).astype(np.intp)
    fast, ref = cr2_residuals(d, e, g, cluster), cr2_residuals_dense(d, e, g, cluster)
    # the bias reduction itself (fast - e) agrees to the quadrature's tolerance
    assert np.max(np.abs(fast - ref)) <= 1e-10 * np.max(np.abs(ref - e)) + 1e-15 * np.max(np.abs(e))


def test_cr2_with_a_profile_inside_one_cluster_and_a_high_leverage_foot() -> None:
    # stiff case: a short profile wholly inside one block (leverage 1 on its mean) and a foot block of a
    # few points far below the rest (leverage near 1 on the ln term)
    rng = np.random.default_rng(5)
    s, g, e, names, _ = _profiles(rng, 6, 40, 60, wet=True, foot=0.3)
    s = np.concatenate([s, [1e-4, 2e-4], np.linspace(2.0, 2.05, 8)])
    g = np.concatenate([g, [0, 1], np.full(8, 6)]).astype(np.intp)
    d = within_design(s, g, 7, names)
    e = rng.normal(0, 1, s.size)
    e = e - np.bincount(g, weights=e, minlength=7)[g] / d.counts[g]
    e = e - d.Zs @ (d.bread @ (d.Zs.T @ e))
    cluster = np.digitize(s, [1e-3, 0.5, 1.0, 1.5, 1.99, 2.1])
    fast, ref = cr2_residuals(d, e, g, cluster), cr2_residuals_dense(d, e, g, cluster)
    assert np.all(np.isfinite(fast))
    assert np.max(np.abs(fast - ref)) <= 1e-9 * np.max(np.abs(ref - e)) + 1e-12 * np.max(np.abs(e))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), G=st.integers(1, 12), cut=st.sampled_from(["bottom", "top", "random", "none"]))
def test_shifted_change_cov_matches_the_dense_twin(seed: int, G: int, cut: str) -> None:
    rng = np.random.default_rng(seed)
    s, g, e, names, _ = _profiles(rng, G, 25, 70, wet=bool(seed % 2))
    if cut == "bottom":
        dropped = s < np.quantile(s, 0.1)
    elif cut == "top":
        top = np.maximum.reduceat(s, np.r_[0, np.flatnonzero(np.diff(g)) + 1])[g]
        dropped = s > top - 0.2
    elif cut == "random":
        dropped = rng.random(s.size) < 0.05
    else:
        dropped = np.zeros(s.size, dtype=bool)
    W = rng.normal(size=(s.size, len(names)))
    f = 1.0 + rng.random(s.size)
    fast = shifted_change_cov(W, e, f, s, g, G, dropped)
    ref = shifted_change_cov_dense(W, e, f, s, g, G, dropped)
    assert np.allclose(fast, ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), G=st.integers(1, 15))
def test_corr_length_matches_the_reference(seed: int, G: int) -> None:
    rng = np.random.default_rng(seed)
    s, g, e, _, _ = _profiles(rng, G, 10, 120, wet=False)
    assert corr_length(s, g, e) == pytest.approx(corr_length_reference(s, g, e), rel=1e-12)


@settings(max_examples=60, deadline=None)
@given(B=st.floats(-3, 3).filter(lambda v: abs(v) > 1e-3), C=st.floats(-0.5, 0.5), D=st.floats(-1, 1),
       seed=st.integers(0, 2**31))
@example(B=1.0, C=6.46331366989185e-301, D=0.0, seed=0)  # x overflows as the bracket grows: no warning
@example(B=1.0, C=0.0, D=-5e-324, seed=0)  # a subnormal turning point: exp(ln h) underflows to 0
def test_zero_crossings_many_equals_one_at_a_time(B: float, C: float, D: float, seed: int) -> None:
    A = np.random.default_rng(seed).uniform(-30, 30, 20)
    many = zero_crossings_many(A, B, C, D)
    for a, row in zip(A, many):
        one = np.unique(zero_crossings_coef(float(a), B, C, D))
        got = np.unique(row[np.isfinite(row)])
        assert got.size == one.size
        assert np.allclose(got, one, rtol=1e-12, atol=0.0)
