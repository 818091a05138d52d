"""The plate's line, found on a surface's bare-plate stretch (detect_base) and in the image (detect_plate)."""

from __future__ import annotations

import numpy as np
import pytest

from pileimg.errors import InputError, NoHeapError, NoPlateError
from pileimg.plate import detect_base, detect_plate
from pileimg.surface import extract_surface
from pileimg.synthetic import HeapScene, render_frame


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
    with pytest.raises(NoPlateError, match="base_y_px"):
        detect_base(c, y, np.ones(300, bool))


def test_detect_base_on_a_bare_plate_is_no_heap():
    c = np.arange(300.0)
    y = 250.0 + 0.01 * np.sin(c)  # flat: a plate with nothing standing on it
    with pytest.raises(NoHeapError, match="no heap stands above"):
        detect_base(c, y, np.ones(300, bool))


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
    rng = np.random.default_rng(0)
    img = (100 + 3 * rng.standard_normal((200, 300))).astype(np.float32)
    with pytest.raises(NoPlateError, match="base_y_px"):
        detect_plate(img)
    with pytest.raises(InputError, match="grey"):
        detect_plate(np.zeros((20, 30, 3)))


@pytest.mark.parametrize("blur", [0.0, 1.0, 2.0])
@pytest.mark.parametrize("frac_row", [0.0, 0.25, 0.5, 0.75])
def test_detect_plate_is_unbiased_without_noise(blur, frac_row):
    # the area method is exact for any blur the window holds: measured <= 0.0002 px up to 1 px blur;
    # at 2 px the window (2.5 edge widths, traded against noise) cuts the tails: <= 0.033 px
    hs = HeapScene(width=480, height=320, px_per_cm_x=24.0, px_per_cm_y=24.0, h_m_cm=4.0,
                   base_y_px=300.0 + frac_row, blur_sigma_px=blur, supersample=4)
    img, truth = render_frame(hs, 0.0, float_image=True)
    base = detect_plate(img, heap_columns=truth.base_y_of_x - truth.y_true_px > 0.5, at_column=truth.apex_x_px)
    assert float(base.y_at(truth.apex_x_px)) == pytest.approx(truth.base_y_px, abs=0.005 if blur <= 1 else 0.04)
