"""pileimg.probe: what the frames say about the scene, and the scene's contradictions (issue 18)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pileimg.analysis import analyze
from pileimg.calibration import calibrate
from pileimg.errors import InputError
from pileimg.extraction import extract_profiles, profile_table
from pileimg.probe import detect_cell_walls, detect_heap_brightness, roi_inside_walls
from tests.pileimg._heaps import frames, heap, scene


@pytest.mark.parametrize("brightness", ["brighter", "darker"])
@pytest.mark.parametrize("plate_level", [115.0, 10.0, 250.0])
def test_heap_brightness_is_detected(brightness: str, plate_level: float) -> None:
    hs = heap(heap_brightness=brightness, background_level=50.0 if brightness == "brighter" else 200.0,
              plate_level=plate_level, grain_size_cm=0.05, texture_contrast=0.35)
    img = frames(hs, [0.0])[0][0]
    guess = detect_heap_brightness(img)
    assert guess is not None and guess.heap_brightness == brightness


def test_no_heap_tells_nothing() -> None:
    img = frames(heap(heap=False), [0.0])[0][0]
    assert detect_heap_brightness(img) is None
    assert detect_heap_brightness(np.full((200, 300), 90, np.uint8)) is None


def test_cell_walls_and_roi() -> None:
    hs = heap(cell_x_px=(30.0, 600.0))
    img = frames(hs, [0.0])[0][0]
    left, right = detect_cell_walls(img)
    assert left == pytest.approx(30.0, abs=1.0) and right == pytest.approx(600.0, abs=1.0)
    roi, why = roi_inside_walls(img)
    assert roi is not None and roi[0] >= 34 and roi[2] <= 596 and roi[1] == 0 and roi[3] == hs.height
    assert "wall" in why
    assert roi_inside_walls(frames(heap(), [0.0])[0][0])[0] is None  # no walls: the whole frame


def _cal(imgs, **keys):  # type: ignore[no-untyped-def]
    return calibrate(imgs, scene(**keys), source="test")


def test_a_scene_that_agrees_gives_no_warning() -> None:
    imgs, _ = frames(heap(cell_x_px=(20.0, 620.0)), [0.0, 1.0, 2.0])
    cal = _cal(imgs, scene={"base_y_px": 360.0, "roi": [24, 0, 616, 400]})
    assert cal.info["scene_warnings"] == []


def test_wrong_brightness_is_an_error() -> None:
    imgs, _ = frames(heap(), [0.0, 1.0])
    with pytest.raises(InputError, match="heap_brightness = 'darker', but frame .* brighter"):
        _cal(imgs, scene={"heap_brightness": "darker"})
    with pytest.raises(InputError, match="brighter"):  # with the base given too
        _cal(imgs, scene={"heap_brightness": "darker", "base_y_px": 360.0})


def test_base_far_from_the_plate_is_an_error_and_near_it_a_warning() -> None:
    imgs, _ = frames(heap(), [0.0, 1.0])
    with pytest.raises(InputError, match="base_y_px = 300 lies 60.0 px above the plate"):
        _cal(imgs, scene={"base_y_px": 300.0})
    cal = _cal(imgs, scene={"base_y_px": 361.0})
    assert len(cal.info["scene_warnings"]) == 1 and "1.0 px below" in cal.info["scene_warnings"][0]


def test_roi_that_cuts_the_heap_is_an_error() -> None:
    imgs, _ = frames(heap(cell_x_px=(20.0, 620.0)), [0.0, 1.0])
    with pytest.raises(InputError, match="cuts the heap.*right edge"):
        _cal(imgs, scene={"roi": [24, 0, 400, 400]})
    with pytest.raises(InputError, match="above the plate"):
        _cal(imgs, scene={"roi": [24, 0, 616, 300], "base_y_px": 360.0})


def test_interlaced_declared_on_progressive_frames_warns_and_stays_right() -> None:
    """Progressive frames split into fields: the fields are the frame's rows at half the vertical
    resolution, and the answer agrees with the whole frames' within the fit's uncertainty."""
    hs = heap(width=900, height=520, h_m_cm=9.0, base_y_px=480.0, noise_sigma=2.0, blur_sigma_px=0.8)
    imgs, _ = frames(hs, [0.0, 1.0, 2.0, 3.0])
    sc_whole = scene(scene={"base_y_px": 480.0, "sides": ["left", "right"]})
    sc_fields = scene(scene={"base_y_px": 480.0, "sides": ["left", "right"], "interlaced": True})
    cal_fields = calibrate(imgs, sc_fields)
    assert cal_fields.fields and any("do not comb" in w for w in cal_fields.info["scene_warnings"])
    fits = {}
    for name, sc in (("whole", sc_whole), ("fields", sc_fields)):
        cal = calibrate(imgs, sc)
        table = profile_table(extract_profiles(imgs, sc, cal))
        assert table is not None
        fits[name] = analyze(table, model="dry").fit
    for p in ("gamma", "l_e"):
        a, b = fits["whole"].params[p], fits["fields"].params[p]
        assert abs(a.value - b.value) < 2 * np.hypot(a.stderr, b.stderr), p
    truth = {"gamma": hs.gamma, "l_e": hs.l_e_cm}
    for p, v in truth.items():
        assert fits["fields"].params[p].value == pytest.approx(v, rel=0.02 if p == "l_e" else 0.002)
    assert dataclasses.replace(sc_fields).scene.interlaced is True
