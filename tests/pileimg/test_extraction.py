"""extract_profiles: surfaces and profiles of frames in memory, against the synthetic truth (no files)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pileimg.calibration import calibrate
from pileimg.errors import InputError
from pileimg.extraction import ExtractOptions, FrameResult, extract_profiles
from pileimg.io.frames import Frame

from ._heaps import empty_cell, frames, heap, scene


def _run(imgs, sc, **kw) -> list[FrameResult]:
    return list(extract_profiles(imgs, sc, calibrate(imgs, sc), **kw))


def test_surface_is_the_truth_to_a_fraction_of_a_pixel():
    imgs, truths = frames(heap(), [0.0, 2.0])
    res = _run(imgs, scene())
    assert [(r.frame, r.field, r.status, r.time) for r in res] == [(0, None, "ok", 0.0), (1, None, "ok", 1.0)]
    s, t = res[0].surface, truths[0]
    assert s is not None and s.columns.size == 640
    v = s.valid
    cols = s.columns[v]
    thick = t.base_y_of_x[cols] - t.y_true_px[cols]
    err = (s.y[v] - t.y_true_px[cols])[thick > 4]
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert set(res[0].profiles) == {"right"} and res[0].row()["n_valid"] == s.n_valid


def test_profiles_follow_the_model_in_cm_on_both_sides():
    hs = heap(noise_sigma=2.0)
    imgs, _ = frames(hs, [0.0])
    (res,) = _run(imgs, scene(scene={"base_y_px": 360.0, "sides": ["left", "right"]}))
    assert res.h_apex_cm == pytest.approx(6.0, abs=0.05)
    for side in ("left", "right"):
        h, x = res.profiles[side]
        m = h > 0.5
        # x measured from the apex axis: the model's x(h) to ~0.1 px (0.0025 cm) rms
        err = x[m] - hs.x_of_h(h[m])
        assert np.sqrt(np.mean(err**2)) < 0.15 / 40.0 * 1 / 0.98 * 2


def test_tilted_base_is_corrected():
    hs = heap(tilt_deg=2.0)
    imgs, _ = frames(hs, [0.0])
    (res,) = _run(imgs, scene())
    h, x = res.profiles["right"]
    m = h > 0.5
    assert np.sqrt(np.mean((x[m] - hs.x_of_h(h[m])) ** 2)) < 0.01  # cm: a quarter pixel after the rotation
    # without the correction the same frame is off by more
    imgs_cal = calibrate(imgs, scene())
    (raw,) = extract_profiles(imgs, scene(), dataclasses.replace(imgs_cal, correct_tilt=False))
    h2, x2 = raw.profiles["right"]
    m2 = h2 > 0.5
    assert np.sqrt(np.mean((x2[m2] - hs.x_of_h(h2[m2])) ** 2)) > 0.02


def test_interlaced_frames_give_two_fields_timed_in_capture_order():
    hs = heap(interlaced=True, noise_sigma=2.0)
    imgs, truths = frames(hs, np.array([[0.0, 4.0]]))
    res = _run(imgs, scene(scene={"base_y_px": 360.0, "interlaced": True}))
    assert [(r.field, r.time, r.status) for r in res] == [(0, 0.0, "ok"), (1, 0.5, "ok")]
    for r in res:
        s, t = r.surface, truths[0].fields[r.field]
        assert s is not None
        cols = s.columns[s.valid]
        thick = t.base_y_of_x[cols] - t.y_true_px[cols]
        err = (s.y[s.valid] - t.y_true_px[cols])[thick > 8]
        assert np.sqrt(np.mean(err**2)) < 0.3  # frame rows; a field has half the rows
    # fields given as Frame objects pass through as they are
    cal = calibrate(imgs, scene(scene={"base_y_px": 360.0, "interlaced": True}))
    f1 = Frame(index=7, image=np.ascontiguousarray(imgs[0][1::2]), field=1, source="mem")
    (one,) = extract_profiles([f1], scene(scene={"base_y_px": 360.0}), cal)
    assert (one.frame, one.field, one.time) == (7, 1, 7.5)
    np.testing.assert_array_equal(one.surface.y, res[1].surface.y)


def test_frame_without_heap_is_skipped_with_the_reason():
    hs = heap()
    imgs, _ = frames(hs, [0.0, 1.0])
    sc = scene(scene={"base_y_px": 360.0})
    res = list(extract_profiles([imgs[0], np.full((400, 640), 50, np.uint8), imgs[1]], sc, calibrate(imgs, sc)))
    assert [r.status for r in res] == ["ok", "skipped", "ok"]
    assert "no heap" in res[1].reason and not res[1].ok and res[1].profiles == {}
    assert res[1].row()["status"] == "skipped" and res[1].row()["field"] == -1


def test_heap_touching_the_roi_edge_is_flagged():
    imgs, truths = frames(heap(), [0.0])
    y_top = int(np.nanmin(truths[0].y_true_px))
    (res,) = _run(imgs, scene(scene={"base_y_px": 360.0, "roi": [0, y_top + 30, 640, 400]}))
    assert res.surface is not None and res.surface.touches_edge and res.row()["touches_edge"]


def test_results_stream_one_frame_at_a_time():
    imgs, _ = frames(heap(), [0.0])
    sc = scene(scene={"base_y_px": 360.0})
    cal = calibrate(imgs, sc)

    def source():
        yield imgs[0]
        raise AssertionError("read ahead")

    assert next(extract_profiles(source(), sc, cal)).ok


def test_a_background_of_another_size_is_an_error():
    hs = heap(illumination_gradient=(0.6, 0.3), background_level=40.0, contrast=100.0, plate_level=90.0)
    imgs, _ = frames(hs, [0.0])
    sc = scene(scene={"base_y_px": 360.0})
    cal = calibrate(imgs, sc, background=empty_cell(hs))
    assert next(extract_profiles(imgs, sc, cal)).ok
    small = dataclasses.replace(cal, background=cal.background[:-2])
    with pytest.raises(InputError, match="background image"):
        next(extract_profiles(imgs, sc, small))


def test_the_sub_pixel_method_is_an_option():
    imgs, _ = frames(heap(), [0.0])
    sc = scene(scene={"base_y_px": 360.0})
    cal = calibrate(imgs, sc)
    (a,) = extract_profiles(imgs, sc, cal)
    (b,) = extract_profiles(imgs, sc, cal, options=ExtractOptions(method="erf"))
    assert a.surface.method == "linear" and b.surface.method == "erf"
    assert not np.array_equal(a.surface.y, b.surface.y)


def test_bad_options():
    with pytest.raises(InputError, match="sub-pixel"):
        ExtractOptions(method="best")
    with pytest.raises(InputError):
        ExtractOptions(apex_method="mean")
    with pytest.raises(InputError, match="min_ok_fraction"):
        ExtractOptions(min_ok_fraction=1.5)


# --- worker processes -----------------------------------------------------------------------------------------------

def _same(a: FrameResult, b: FrameResult) -> None:
    """Bit for bit: keys, status, surface arrays, profile arrays, apex."""
    assert (a.frame, a.field, a.time, a.status, a.reason) == (b.frame, b.field, b.time, b.status, b.reason)
    assert (a.surface is None) == (b.surface is None)
    if a.surface is not None and b.surface is not None:
        for name in ("y", "valid", "columns", "contrast"):
            x, y = getattr(a.surface, name), getattr(b.surface, name)
            assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name
        assert (a.surface.method, a.surface.touches_top, a.surface.touches_left, a.surface.touches_right) == \
               (b.surface.method, b.surface.touches_top, b.surface.touches_left, b.surface.touches_right)
        assert np.array_equal(a.surface.noise, b.surface.noise, equal_nan=True)
    assert list(a.profiles) == list(b.profiles)
    for side in a.profiles:
        for x, y in zip(a.profiles[side], b.profiles[side]):
            assert x.tobytes() == y.tobytes()
    assert np.array_equal([a.apex_u_cm, a.h_apex_cm], [b.apex_u_cm, b.h_apex_cm], equal_nan=True)


@pytest.fixture(scope="module")
def clip() -> tuple[list[np.ndarray], object, object]:
    hs = heap(width=320, height=200, h_m_cm=3.0, base_y_px=180.0, noise_sigma=2.0)
    imgs, _ = frames(hs, np.linspace(0.0, 6.0, 11))
    imgs.insert(4, np.full_like(imgs[0], 50))  # a frame without a heap: skipped, in its place
    sc = scene(scene={"sides": ["left", "right"]})
    return imgs, sc, calibrate(imgs, sc)


@pytest.mark.parametrize("workers,chunk", [(2, 1), (2, 3), (3, 5), (2, 64)])
def test_workers_give_the_same_results_bit_for_bit(clip, workers: int, chunk: int) -> None:
    imgs, sc, cal = clip
    ref = list(extract_profiles(imgs, sc, cal))
    par = list(extract_profiles(imgs, sc, cal, workers=workers, chunk=chunk))
    assert len(par) == len(ref) == 12 and ref[4].status == "skipped"
    for a, b in zip(ref, par):
        _same(a, b)
        assert a.image is not None and b.image is not None and a.image.tobytes() == b.image.tobytes()


def test_workers_split_fields_like_one_process(clip) -> None:
    imgs, sc, cal = clip
    cal_f = dataclasses.replace(cal, fields=True)
    ref = list(extract_profiles(imgs, sc, cal_f))
    par = list(extract_profiles(imgs, sc, cal_f, workers=2, chunk=3, keep_images=False))
    assert [(r.frame, r.field) for r in par] == [(k, f) for k in range(12) for f in (0, 1)]
    for a, b in zip(ref, par):
        _same(a, b)
        assert b.image is None


def test_a_worker_error_reaches_the_caller(clip) -> None:
    imgs, sc, cal = clip
    bad = dataclasses.replace(cal, background=np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match="background image is 10x10 px"):
        list(extract_profiles(imgs, sc, bad, workers=2))
