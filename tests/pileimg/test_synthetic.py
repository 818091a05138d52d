"""Synthetic heap renderer: ground truth against rendered coverage and against closed-form integrals,
equivariance, determinism, every scene feature, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.errors import InputError
from pileimg.models import DryTail, WetTail
from pileimg.synthetic import (
    HeapScene,
    frame_truth,
    grain_texture,
    render_frame,
    render_sequence,
    surface_rows,
    write_scene,
)

# small frames keep the tests fast; base on a pixel boundary so that rows above the plate are whole
SMALL = dict(width=400, height=300, h_m_cm=5.0, base_y_px=260.5, apex_x_px=200.0)


def coverage_estimate(scene: HeapScene, img: np.ndarray) -> np.ndarray:
    """Surface row per column from coverage: -0.5 + sum over rows above the plate of (1 - coverage)."""
    cov = (img.astype(float) - scene.background_level) / (scene.heap_level - scene.background_level)
    rows = np.arange(scene.height)[:, None]
    above = rows + 0.5 <= scene.base_y
    return -0.5 + ((1.0 - cov) * above).sum(axis=0)


@pytest.mark.parametrize(
    "kw",
    [
        dict(),
        dict(apex_x_px=201.37, h_m_cm=4.3),
        dict(px_per_cm_x=36.0, px_per_cm_y=41.0),
        dict(model="wet", c_per_cm=0.02),
        dict(heap_brightness="darker", background_level=200.0),
        dict(l_e_cm=0.4, gamma=0.7),
    ],
)
@pytest.mark.parametrize("shift", [0.0, 7.3])
def test_coverage_crosses_half_at_y_true(kw: dict, shift: float) -> None:
    scene = HeapScene(**{**SMALL, **kw})
    img, truth = render_frame(scene, shift, float_image=True)
    err = coverage_estimate(scene, img) - truth.y_true_px
    assert np.max(np.abs(err)) < 0.05
    # and after rounding to 8 bits
    img8, truth8 = render_frame(scene, shift)
    assert np.max(np.abs(coverage_estimate(scene, img8) - truth8.y_true_px)) < 0.05


def _column_mean_closed_form(scene: HeapScene, shift_px: float, j: int) -> float:
    """Exact mean of the surface over column j (which must not hold the apex), by integration by parts
    with the antiderivative of x(h): int h dd = [d h] - int x_side(h) dh."""
    sx, sy = scene.px_per_cm_x, scene.px_per_cm_y
    g, le, hm, c = scene.gamma, scene.l_e_cm, scene.h_m_cm, scene.c_per_cm
    s = shift_px / sx
    tail = WetTail(g, le, hm, c)
    d1, d2 = sorted(abs(np.array([j - 0.5, j + 0.5]) - scene.apex_x) / sx)
    h1, h2 = tail.h_of_x(np.array([d1 - s, d2 - s]))

    def X(h: float) -> float:  # antiderivative of x_side(h) = x_model(h) + s
        return (hm * (1 - c * hm) * h - h * h / 2 + c * h ** 3 / 3) / g + le * (h * math.log(hm) - h * math.log(h) + h) + s * h

    integral = d2 * h2 - d1 * h1 - (X(h2) - X(h1))  # cm^2
    mean_h_px = integral / (d2 - d1) * sy
    return scene.base_y - mean_h_px


@pytest.mark.parametrize("model,c", [("dry", 0.0), ("wet", 0.03)])
def test_y_true_equals_closed_form_column_mean(model: str, c: float) -> None:
    scene = HeapScene(**{**SMALL, "apex_x_px": 200.3, "model": model, "c_per_cm": c})
    shift = 4.6
    truth = frame_truth(scene, shift)
    cols = [5, 40, 120, 180, 199, 202, 230, 330, 390]
    expected = np.array([_column_mean_closed_form(scene, shift, j) for j in cols])
    np.testing.assert_allclose(truth.y_true_px[cols], expected, atol=1e-3)
    # the apex column (kink inside): midpoint rule error bound slope / (4 n) with n = 64
    j = 200
    left = _column_mean_closed_form(scene, shift, 199)
    assert abs(truth.y_true_px[j] - left) < 2.0  # sanity: the apex column sits between its neighbours
    assert truth.y_true_px[j] < truth.y_true_px[199] and truth.y_true_px[j] < truth.y_true_px[201]


def test_model_is_the_fitter_model() -> None:
    scene = HeapScene(**SMALL)
    h = np.array([0.05, 0.5, 2.0, 4.9])
    np.testing.assert_allclose(scene.x_of_h(h, shift_px=8.0), DryTail(0.98, 0.15, 5.0).x_of_h(h) + 8.0 / 40.0)
    # the apex: x_side(h_apex) = 0, and it is where the truth says
    h_apex = scene.apex_height_cm(shift_px=8.0)
    assert abs(scene.x_of_h(np.array([h_apex]), shift_px=8.0)[0]) < 1e-12
    truth = frame_truth(scene, 8.0)
    assert truth.apex_y_px == pytest.approx(scene.base_y - h_apex * 40.0)
    assert np.nanmin(truth.y_true_px) >= truth.apex_y_px


@given(d=st.integers(-60, 60), s=st.integers(0, 30))
@settings(max_examples=12, deadline=None)
def test_shift_equivariance(d: int, s: int) -> None:
    base = HeapScene(**SMALL)
    moved = HeapScene(**{**SMALL, "apex_x_px": SMALL["apex_x_px"] + d})
    t0, t1 = frame_truth(base, 0.0), frame_truth(moved, 0.0)
    lo, hi = max(0, d), min(base.width, base.width + d)
    # moving the heap by d px moves y_true by d columns
    np.testing.assert_allclose(t1.y_true_px[lo:hi], t0.y_true_px[lo - d:hi - d], atol=1e-9)
    img0, _ = render_frame(base, 0.0, float_image=True)
    img1, _ = render_frame(moved, 0.0, float_image=True)
    np.testing.assert_allclose(img1[:, lo:hi], img0[:, lo - d:hi - d], atol=1e-4)
    # growing by a shift s moves each flank out by s px: right of the apex, y_true(j; s) = y_true(j - s; 0)
    ts = frame_truth(base, float(s))
    a = int(base.apex_x) + s + 1
    np.testing.assert_allclose(ts.y_true_px[a:], t0.y_true_px[a - s:base.width - s], atol=1e-9)
    b = int(base.apex_x) - s - 1
    np.testing.assert_allclose(ts.y_true_px[:b], t0.y_true_px[s:b + s], atol=1e-9)


def test_determinism_and_prefix() -> None:
    scene = HeapScene(**SMALL, grain_size_cm=0.2, noise_sigma=3.0)
    shifts = [0.0, 1.5, 3.0]
    a = [img for img, _ in render_sequence(scene, shifts, seed=7)]
    b = [img for img, _ in render_sequence(scene, shifts, seed=7)]
    c = [img for img, _ in render_sequence(scene, shifts, seed=8)]
    short = [img for img, _ in render_sequence(scene, shifts[:2], seed=7)]
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    for x, y in zip(short, a):  # frame k does not depend on the number of frames
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], a[1])  # noise differs between frames


def test_tilt_truth_and_coverage() -> None:
    # heap area per column = base row - surface row, also when the geometry is tilted
    for tilt in (-3.0, 2.5):
        scene = HeapScene(**{**SMALL, "tilt_deg": tilt, "plate": False})
        img, truth = render_frame(scene, 2.0, float_image=True)
        cov = (img - scene.background_level) / (scene.heap_level - scene.background_level)
        area = cov.sum(axis=0)
        ok = np.isfinite(truth.y_true_px)
        np.testing.assert_allclose(area[ok], (truth.base_y_of_x - truth.y_true_px)[ok], atol=0.05)
        j = np.arange(scene.width)
        np.testing.assert_allclose(truth.base_y_of_x, scene.base_y - (j - scene.apex_x) * math.tan(math.radians(tilt)),
                                   atol=1e-9)
        # the apex is rotated about the foot of the axis
        h = scene.apex_height_cm(shift_px=2.0) * scene.px_per_cm_y
        assert truth.apex_x_px == pytest.approx(scene.apex_x - h * math.sin(math.radians(tilt)))
        assert truth.y_true_px[int(round(truth.apex_x_px))] == pytest.approx(truth.apex_y_px, abs=1.0)
    # tilt 0 through the general code path agrees with the exact one
    tiny = HeapScene(**{**SMALL, "tilt_deg": 1e-9})
    np.testing.assert_allclose(frame_truth(tiny, 2.0).y_true_px, frame_truth(HeapScene(**SMALL), 2.0).y_true_px,
                               atol=1e-3)


def test_interlaced_fields_from_two_times() -> None:
    scene = HeapScene(**SMALL, interlaced=True)
    img, truth = render_frame(scene, 2.0, shift_px_bottom=6.0, float_image=True)
    top, _ = render_frame(HeapScene(**SMALL), 2.0, float_image=True)
    bottom, _ = render_frame(HeapScene(**SMALL), 6.0, float_image=True)
    np.testing.assert_array_equal(img[0::2], top[0::2])
    np.testing.assert_array_equal(img[1::2], bottom[1::2])
    assert truth.fields is not None
    assert [f.shift_px for f in truth.fields] == [2.0, 6.0]
    np.testing.assert_allclose(truth.fields[1].y_true_px, frame_truth(HeapScene(**SMALL), 6.0).y_true_px)
    # a sequence puts the bottom field half-way to the next frame
    seq = list(render_sequence(scene, [0.0, 2.0], seed=0))
    assert [t.fields[1].shift_px for _, t in seq] == [1.0, 3.0]


def test_features_render() -> None:
    scene = HeapScene(**SMALL, grain_size_cm=0.2, noise_sigma=2.0, blur_sigma_px=1.0,
                      illumination_gradient=(0.3, 0.1), jpeg_quality=80, cell_x_px=(20.0, 380.0))
    img, truth = render_frame(scene, 1.0, rng=np.random.default_rng(0))
    assert img.shape == (300, 400) and img.dtype == np.uint8
    # no heap outside the glass cell, or under its walls
    assert np.all(np.isnan(truth.y_true_px[:20])) and np.all(np.isnan(truth.y_true_px[381:]))
    assert np.all(np.isfinite(truth.y_true_px[21:380]))
    # the wall bar is dark, the heap bright, the plate between
    assert img[100, 16] < 40
    assert img[250, 200] > img[280, 200] > img[50, 200]
    # illumination gradient: right brighter than left in the background
    assert img[30, 300:370].mean() > img[30, 30:100].mean()


def test_noise_level_and_darker_heap() -> None:
    scene = HeapScene(**SMALL, noise_sigma=4.0, heap_brightness="darker", background_level=190.0)
    img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(3))
    patch = img[10:60, 10:390].astype(float)  # background only
    assert patch.std() == pytest.approx(4.0, rel=0.1)
    assert patch.mean() == pytest.approx(190.0, abs=0.5)
    assert img[250, 200] < 70  # the heap is darker


def test_texture() -> None:
    tex = grain_texture((120, 160), 8.0, rng=np.random.default_rng(0))
    assert tex.shape == (120, 160) and tex.min() >= 0 and tex.max() <= 1
    # grains of ~8 px: the texture's autocorrelation falls to its minimum near half a grain
    t = tex - tex.mean()
    ac = [float((t[:, :-k] * t[:, k:]).mean() / (t * t).mean()) for k in range(1, 9)]
    assert ac[0] > 0.5 and min(ac) < 0.1
    with pytest.raises(InputError):
        grain_texture((10, 10), 1.0, rng=np.random.default_rng(0))


@pytest.mark.parametrize(
    "kw",
    [dict(gamma=-1.0), dict(h_m_cm=0.0), dict(model="moist"), dict(heap_brightness="grey"), dict(supersample=0),
     dict(tilt_deg=30.0), dict(c_per_cm=0.1), dict(model="wet", c_per_cm=0.5), dict(cell_x_px=(300.0, 100.0)),
     dict(jpeg_quality=0), dict(grain_size_cm=0.01)],
)
def test_bad_scene(kw: dict) -> None:
    with pytest.raises(InputError):
        HeapScene(**{**SMALL, **kw})


def test_bad_render_arguments() -> None:
    with pytest.raises(InputError, match="rng"):
        render_frame(HeapScene(**SMALL, noise_sigma=1.0), 0.0)
    with pytest.raises(InputError, match="shape"):
        list(render_sequence(HeapScene(**SMALL), np.zeros((3, 3))))
    with pytest.raises(InputError, match="NaN"):
        list(render_sequence(HeapScene(**SMALL), [0.0, np.nan]))


def test_surface_rows_outside_cell_is_inf() -> None:
    scene = HeapScene(**SMALL, cell_x_px=(50.0, 350.0))
    ys, yb = surface_rows(scene, np.array([10.0, 200.0, 390.0]))
    assert np.isinf(ys[0]) and np.isinf(ys[2]) and np.isfinite(ys[1]) and np.all(yb == scene.base_y)


def test_scene_dict_round_trip_and_write(tmp_path) -> None:
    scene = HeapScene(**SMALL, cell_x_px=(10.0, 390.0), illumination_gradient=(0.1, 0.0))
    assert HeapScene.from_dict(scene.to_dict()) == scene
    with pytest.raises(InputError, match="unknown option"):
        HeapScene.from_dict({**scene.to_dict(), "colour": 1})
    rec = write_scene(scene, [0.0, 1.0, 2.0], tmp_path, seed=1, video_name="v.mkv",
                      frames_pattern="f{index}.png", frames_at=[1])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f1.png", "v.mkv"]
    assert [f["shift_px"] for f in rec["frames"]] == [0.0, 1.0, 2.0]
    from pileimg.io import FrameReader

    frames = list(FrameReader(tmp_path / "v.mkv"))
    expected, _ = render_frame(scene, 2.0)
    np.testing.assert_array_equal(frames[2].image, expected)  # lossless video: the rendered frame


def test_empty_cell() -> None:
    scene = HeapScene(**SMALL, heap=False, cell_x_px=(20.0, 380.0))
    img, truth = render_frame(scene, 3.0)
    assert np.all(np.isnan(truth.y_true_px)) and math.isnan(truth.apex_y_px)
    with_heap, _ = render_frame(HeapScene(**SMALL, cell_x_px=(20.0, 380.0)), 3.0)
    # same background, plate and walls; no heap
    np.testing.assert_array_equal(img[:40], with_heap[:40])  # above the apex
    np.testing.assert_array_equal(img[270:], with_heap[270:])
    assert np.all(img[150:255, 30:370] == round(scene.background_level))
