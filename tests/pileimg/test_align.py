"""Alignment by horizontal shift: exact on exact data, invariances, and shift recovery from frames."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.align import align_profiles, straight_range
from pileimg.errors import InputError
from pileimg.models import DryTail

TAIL = DryTail(0.98, 0.15, 8.0)


def _profiles(shifts, *, grids=None, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k, s in enumerate(shifts):
        h = np.linspace(0.05, 7.5, 300) if grids is None else grids[k]
        out.append((h, TAIL.x_of_h(h) + s + rng.normal(0, noise, h.size)))
    return out


def test_exact_on_a_common_grid():
    shifts = np.array([0.0, 0.31, -0.2, 1.7])
    al = align_profiles(_profiles(shifts))
    np.testing.assert_allclose(al.shift, shifts, atol=1e-10)
    np.testing.assert_allclose(al.residual_rms[0], al.residual_rms[1], rtol=1e-9)
    assert al.reference == 0 and al.n_points.min() > 50
    lo, hi = al.h_range
    assert lo == pytest.approx(0.3 * 7.5) and hi == pytest.approx(0.85 * 7.5)


def test_different_grids_and_reference():
    rng = np.random.default_rng(1)
    shifts = np.array([0.2, 0.0, 0.5])
    grids = [np.sort(rng.uniform(0.05, 7.5, 250)) for _ in shifts]
    al = align_profiles(_profiles(shifts, grids=grids), reference=1)
    np.testing.assert_allclose(al.shift, shifts, atol=2e-4)  # X(h) is only nearly quadratic on the range
    assert al.shift[1] == 0.0


def test_noise_level_of_the_shift():
    shifts = np.linspace(0.0, 1.0, 20)
    al = align_profiles(_profiles(shifts, noise=0.01, seed=3))
    # ~130 points of 0.01 noise per profile: sigma of a shift ~ 0.01 * sqrt(2/130) ~ 1.2e-3
    assert np.abs(al.shift - shifts).max() <= 5e-3
    np.testing.assert_allclose(al.residual_rms, 0.01, rtol=0.3)


def test_profiles_without_points_in_range_get_nan():
    profs = _profiles([0.0, 0.1])
    profs.append((np.array([0.1, 0.2]), np.array([9.0, 8.9])))
    al = align_profiles(profs, h_range=(2.0, 6.0))
    assert np.isnan(al.shift[2]) and np.isfinite(al.shift[:2]).all()
    with pytest.raises(InputError, match="reference"):
        align_profiles(profs, h_range=(2.0, 6.0), reference=2)
    with pytest.raises(InputError):
        align_profiles([])
    with pytest.raises(InputError):
        straight_range([(np.array([]), np.array([]))])


@settings(max_examples=20, deadline=None)
@given(c=st.floats(-5, 5), k=st.integers(0, 3), seed=st.integers(0, 1000))
def test_adding_a_constant_to_one_profile_shifts_it_by_that_constant(c, k, seed):
    profs = _profiles([0.0, 0.3, 0.6, 0.9], noise=0.02, seed=seed)
    a = align_profiles(profs)
    h, x = profs[k]
    profs2 = list(profs)
    profs2[k] = (h, x + c)
    b = align_profiles(profs2)
    expect = a.shift.copy()
    expect[k] += c
    if k == 0:  # the reference moved: every other shift moves the other way
        expect = a.shift - c
        expect[0] = 0.0
    np.testing.assert_allclose(b.shift, expect, atol=1e-9)
    np.testing.assert_allclose(b.residual_rms, a.residual_rms, atol=1e-9)
