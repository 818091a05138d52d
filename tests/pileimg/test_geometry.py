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
    detect_base,
    find_apex,
    fit_base_line,
    split_sides,
    to_base_frame,
)
from pileimg.models import DryTail
from pileimg.surface import extract_surface
from pileimg.synthetic import HeapScene, render_frame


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


@pytest.mark.parametrize("tilt_deg", [0.0, 1.5])
def test_detect_base_on_a_rendered_frame(tilt_deg):
    scene = HeapScene(width=800, height=500, h_m_cm=7.0, base_y_px=450.0, noise_sigma=3.0, blur_sigma_px=1.0,
                      tilt_deg=tilt_deg)
    img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(1))
    s = extract_surface(img)
    base = detect_base(s.columns, s.y, s.valid)
    # truth.base_y_of_x is the plate line; the detected one agrees over the frame
    err = base.y_at(np.arange(800)) - truth.base_y_of_x
    assert np.abs(err).max() <= 0.3
    if tilt_deg == 0.0:
        assert not base.measurably_tilted()
    else:
        assert base.measurably_tilted()
        assert base.tilt_deg() == pytest.approx(-tilt_deg, abs=0.05)  # rising to the right: rows decrease


def test_detect_base_without_plate_is_an_error():
    c = np.arange(300.0)
    y = 100.0 + np.abs(c - 150.0)  # a heap everywhere, no flat plate
    with pytest.raises(InputError, match="base"):
        detect_base(c, y, np.ones(300, bool))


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


# --- the plate's edge found in the image (detect_plate) ------------------------------------------
def _plate_scene(**kw):
    base = dict(width=640, height=400, h_m_cm=4.0, noise_sigma=3.0, blur_sigma_px=1.0, grain_size_cm=0.2)
    base.update(kw)
    return HeapScene(**base)


@pytest.mark.parametrize("ppc, plate_cm, plate_level, heap_brightness, bg", [
    (40.0, 0.6, 115.0, "brighter", 50.0),   # plate between background and pile
    (40.0, 0.3, 240.0, "brighter", 50.0),   # thin plate brighter than the pile
    (40.0, 0.3, 20.0, "brighter", 50.0),    # thin plate darker than the background
    (20.0, 0.3, 115.0, "brighter", 50.0),   # 0.3 cm at 20 px/cm: 6 rows down to the frame's bottom
    (40.0, 0.6, 230.0, "darker", 200.0),    # dark pile on a bright background
])
def test_detect_plate_on_whole_frames(ppc, plate_cm, plate_level, heap_brightness, bg):
    from pileimg.geometry import detect_plate

    H = 400
    hs = _plate_scene(px_per_cm_x=ppc, px_per_cm_y=ppc, h_m_cm=4.0 * ppc / 40, base_y_px=H - plate_cm * ppc,
                      plate_level=plate_level, heap_brightness=heap_brightness, background_level=bg,
                      contrast=130.0 if heap_brightness == "brighter" else 120.0)
    img, truth = render_frame(hs, 0.0, rng=np.random.default_rng(1))
    heap = truth.base_y_of_x - truth.y_true_px > 0.5
    base = detect_plate(img, heap_columns=heap, at_column=truth.apex_x_px)
    err = float(base.y_at(truth.apex_x_px)) - truth.base_y_px
    assert abs(err) <= 0.15
    assert 0 < base.stderr_px < 0.15 and base.stderr_column_px == pytest.approx(truth.apex_x_px)
    # the same plate seen in a half-height field: rows (y - field) / 2, coarser but found
    for f in (0, 1):
        bf = detect_plate(np.ascontiguousarray(img[f::2]), heap_columns=heap)
        assert float(bf.y_at(truth.apex_x_px)) == pytest.approx((truth.base_y_px - f) / 2, abs=0.3)


def test_detect_plate_partly_hidden_and_tilted():
    from pileimg.geometry import detect_plate

    # a wide heap hides most of the plate; the bare ends suffice, and the tilt is measured
    hs = _plate_scene(width=800, height=500, h_m_cm=7.0, base_y_px=470.0, tilt_deg=1.5)
    img, truth = render_frame(hs, 0.0, rng=np.random.default_rng(2))
    heap = truth.base_y_of_x - truth.y_true_px > 0.5
    assert heap.mean() > 0.7
    base = detect_plate(img, heap_columns=heap, at_column=truth.apex_x_px)
    # the bare plate shows only at both ends: the intercept must not come from median(y) - slope median(x)
    assert np.abs(base.y_at(np.arange(800)) - truth.base_y_of_x).max() <= 0.15
    assert abs(float(base.y_at(hs.apex_x)) - truth.base_y_px) <= 0.1  # base_y_px holds at the axis
    assert base.tilt_deg() == pytest.approx(-1.5, abs=0.05)


def test_detect_plate_without_an_edge_names_base_y_px():
    from pileimg.geometry import detect_plate

    rng = np.random.default_rng(0)
    img = (100 + 3 * rng.standard_normal((200, 300))).astype(np.float32)
    with pytest.raises(InputError, match="base_y_px"):
        detect_plate(img)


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



@pytest.mark.parametrize("blur", [0.0, 1.0, 2.0])
@pytest.mark.parametrize("frac_row", [0.0, 0.25, 0.5, 0.75])
def test_detect_plate_is_unbiased_without_noise(blur, frac_row):
    from pileimg.geometry import detect_plate

    # the area method is exact for any blur the window holds: measured <= 0.0002 px up to 1 px blur;
    # at 2 px the window (2.5 edge widths, traded against noise) cuts the tails: <= 0.033 px
    hs = HeapScene(width=480, height=320, px_per_cm_x=24.0, px_per_cm_y=24.0, h_m_cm=4.0,
                   base_y_px=300.0 + frac_row, blur_sigma_px=blur, supersample=4)
    img, truth = render_frame(hs, 0.0, float_image=True)
    base = detect_plate(img, heap_columns=truth.base_y_of_x - truth.y_true_px > 0.5, at_column=truth.apex_x_px)
    assert float(base.y_at(truth.apex_x_px)) == pytest.approx(truth.base_y_px, abs=0.005 if blur <= 1 else 0.04)
