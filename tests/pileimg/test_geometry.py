"""Base line, tilt, apex and sides."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.errors import InputError
from pileimg.geometry import (
    TILT_THRESHOLD_DEG,
    BaseLine,
    find_apex,
    fit_base_line,
    split_sides,
    to_base_frame,
)
from pileimg.models import DryTail


def test_fit_base_line_is_robust_to_outliers():
    rng = np.random.default_rng(0)
    c = np.arange(0.0, 500.0)
    y = 400.0 + 0.01 * c + rng.normal(0, 0.2, c.size)
    y[::7] -= 30.0  # 14% outliers (grains on the plate)
    b = fit_base_line(c, y)
    assert b.slope == pytest.approx(0.01, abs=2e-4)
    assert b.intercept_px == pytest.approx(400.0, abs=0.1)
    assert b.slope_ci[0] < 0.01 < b.slope_ci[1]
    assert b.measurably_tilted()
    with pytest.raises(InputError):
        fit_base_line([1.0, 2.0], [3.0, 4.0])


def test_horizontal_base_is_never_tilted():
    b = BaseLine.horizontal(812.5)
    assert b.y_at(10.0) == 812.5 and b.tilt_deg() == 0.0 and not b.measurably_tilted()


def test_tilt_threshold():
    small = BaseLine(100.0, math.tan(math.radians(TILT_THRESHOLD_DEG / 2)), (1e-5, 1e-3), 100, "detected")
    assert not small.measurably_tilted()  # significant, but below the threshold
    big = BaseLine(100.0, 0.02, (-0.001, 0.04), 100, "detected")
    assert not big.measurably_tilted()  # CI includes zero
    ok = BaseLine(100.0, 0.02, (0.019, 0.021), 100, "detected")
    assert ok.measurably_tilted()
    # non-square pixels: the physical tilt uses both scales
    assert ok.tilt_deg(40.0, 20.0) == pytest.approx(math.degrees(math.atan(0.04)))


@settings(max_examples=20, deadline=None)
@given(tilt=st.floats(-5, 5), sx=st.floats(10, 60), sy=st.floats(10, 60), seed=st.integers(0, 10_000))
def test_rotation_preserves_distances_and_flattens_the_base(tilt, sx, sy, seed):
    rng = np.random.default_rng(seed)
    slope_phys = math.tan(math.radians(tilt))
    base = BaseLine(300.0, slope_phys * sy / sx, (0.0, 0.0), 10, "detected")
    c = rng.uniform(0, 1000, 50)
    y = rng.uniform(0, 600, 50)
    u, h = to_base_frame(c, y, base=base, px_per_cm_x=sx, px_per_cm_y=sy, correct_tilt=True)
    d_img = np.hypot(np.subtract.outer(c, c) / sx, np.subtract.outer(y, y) / sy)
    d_rot = np.hypot(np.subtract.outer(u, u), np.subtract.outer(h, h))
    np.testing.assert_allclose(d_rot, d_img, atol=1e-9)
    cb = rng.uniform(0, 1000, 20)
    ub, hb = to_base_frame(cb, base.y_at(cb), base=base, px_per_cm_x=sx, px_per_cm_y=sy, correct_tilt=True)
    np.testing.assert_allclose(hb, 0.0, atol=1e-9)
    # above the base is positive h
    _, h_up = to_base_frame(cb, base.y_at(cb) - 10.0, base=base, px_per_cm_x=sx, px_per_cm_y=sy, correct_tilt=True)
    assert np.all(h_up > 0)


def test_without_tilt_correction_h_is_height_above_the_pivot_row():
    base = BaseLine.horizontal(400.0)
    u, h = to_base_frame(np.array([0.0, 100.0]), np.array([400.0, 360.0]), base=base, px_per_cm_x=40.0,
                         px_per_cm_y=20.0, correct_tilt=False, pivot_column=100.0)
    np.testing.assert_allclose(u, [-2.5, 0.0])
    np.testing.assert_allclose(h, [0.0, 2.0])


def _heap_points(apex_u: float = 1.234, n: int = 400):
    tail = DryTail(0.98, 0.15, 8.0)
    h = np.linspace(0.05, 8.0, n)
    x = tail.x_of_h(h)
    u = np.concatenate([apex_u - x[::-1], apex_u + x])
    hh = np.concatenate([h[::-1], h])
    return u, hh


@pytest.mark.parametrize("method, tol", [("lines", 1e-6), ("max", 0.05)])
def test_find_apex(method, tol):
    u, h = _heap_points()
    ua, ha = find_apex(u, h, method=method)
    assert ua == pytest.approx(1.234, abs=tol)
    assert ha == pytest.approx(8.0, abs=0.1 if method == "max" else 0.02)  # lines: the log tail bends the flanks


def test_find_apex_falls_back_to_max_with_one_flank():
    u, h = _heap_points()
    right = u >= 1.234
    ua, ha = find_apex(u[right], h[right])
    assert ua == pytest.approx(1.234, abs=0.05)
    with pytest.raises(InputError):
        find_apex(u[:3], h[:3])
    with pytest.raises(InputError, match="apex method"):
        find_apex(u, h, method="centroid")


def test_split_sides_measures_from_the_axis_and_stops_at_the_foot():
    u, h = _heap_points(apex_u=0.0)
    # bare plate beyond the right foot, then a stray grain cluster on it
    u = np.concatenate([u, [9.5, 9.6, 9.7, 12.0]])
    h = np.concatenate([h, [0.0, 0.0, 0.0, 0.5]])
    sides = split_sides(u, h, u_apex=0.0, h_min=0.01)
    for side in ("left", "right"):
        hh, xx = sides[side]
        assert np.all(xx >= 0) and np.all(hh > 0.01) and np.all(np.diff(xx) >= 0)
        np.testing.assert_allclose(xx, DryTail(0.98, 0.15, 8.0).x_of_h(hh), atol=1e-9)
    assert sides["right"][1].max() < 9.5  # the cluster at 12 cm is not part of the heap
    only = split_sides(u, h, u_apex=0.0, sides=("right",))
    assert set(only) == {"right"}
    with pytest.raises(InputError):
        split_sides(u, h, u_apex=0.0, sides=("up",))


def test_line_stderr_matches_the_scatter_of_repeated_fits():
    from pileimg.geometry import fit_base_line

    rng = np.random.default_rng(3)
    c = np.arange(200.0)
    fits = [fit_base_line(c, 50.0 + 0.3 * rng.standard_normal(200), at_column=150.0) for _ in range(300)]
    spread = np.std([f.y_at(150.0) for f in fits])
    se = np.median([f.stderr_px for f in fits])
    assert se == pytest.approx(spread, rel=0.25)


def test_combine_base_lines_averages_and_keeps_an_honest_error():
    from pileimg.geometry import combine_base_lines, fit_base_line

    rng = np.random.default_rng(4)
    c = np.arange(300.0)
    lines = [fit_base_line(c, 80.0 + 0.01 * c + 0.3 * rng.standard_normal(300), at_column=150.0) for _ in range(5)]
    comb = combine_base_lines(lines, at_column=150.0)
    assert comb.stderr_px < min(b.stderr_px for b in lines)
    assert comb.stderr_px >= np.std([b.y_at(150.0) for b in lines], ddof=1) / np.sqrt(5) - 1e-12
    assert float(comb.y_at(150.0)) == pytest.approx(np.mean([b.y_at(150.0) for b in lines]), abs=0.01)
    assert comb.n_points == sum(b.n_points for b in lines) and comb.stderr_column_px == 150.0
    # a systematic disagreement between frames is not averaged away
    shifted = [dataclasses.replace(b, intercept_px=b.intercept_px + (0.5 if k % 2 else 0.0))
               for k, b in enumerate(lines)]
    assert combine_base_lines(shifted, at_column=150.0).stderr_px > 0.1
