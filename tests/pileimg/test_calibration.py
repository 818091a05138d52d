"""calibrate: base line, tilt, pivot and fields of an input, in memory (no files)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pileimg.calibration import BASE_FRAMES, Calibration, calibrate, detect_base_on
from pileimg.errors import InputError
from pileimg.extraction import ExtractOptions
from pileimg.geometry import BaseLine
from pileimg.io.frames import Frame

from ._heaps import empty_cell, frames, heap, scene


def _stages(cal: Calibration) -> tuple[dict[str, str], dict[str, str]]:
    return ({s.name: s.why for s in cal.stages if s.ran}, {s.name: s.why for s in cal.stages if not s.ran})


def test_minimal_scene_detects_the_base_and_leaves_out_the_rest():
    imgs, truths = frames(heap(), [0.0, 2.0])
    cal = calibrate(imgs, scene())
    ran, skipped = _stages(cal)
    assert set(skipped) >= {"deinterlace", "background", "roi", "side:left", "tilt"}
    assert "side:right" in ran and "detected" in ran["base"]
    assert [s.name for s in cal.stages][:4] == ["background", "roi", "side:left", "side:right"]
    assert cal.base.source == "detected" and cal.base.intercept_px == pytest.approx(360.0, abs=0.2)
    assert not cal.correct_tilt and not cal.fields and cal.background is None
    assert cal.pivot_column == pytest.approx(319.5)  # the middle column of the 640 px frame
    assert cal.info["fields"] is False and cal.info["frames_scanned_for_base"] == 2


def test_scene_base_is_a_horizontal_line_and_no_tilt():
    imgs, _ = frames(heap(tilt_deg=2.0), [0.0])
    cal = calibrate(imgs, scene(scene={"base_y_px": 360.0}))
    ran, skipped = _stages(cal)
    assert cal.base == BaseLine.horizontal(360.0) and ran["base"] == "base_y_px = 360.0 from the scene"
    assert not cal.correct_tilt and "horizontal line" in skipped["tilt"]


def test_tilted_base_is_detected_and_marked_for_correction():
    imgs, _ = frames(heap(tilt_deg=2.0), [0.0])
    cal = calibrate(imgs, scene())
    assert cal.correct_tilt and "tilt" in _stages(cal)[0]
    assert cal.base.tilt_deg(40.0, 40.0) == pytest.approx(-2.0, abs=0.05)
    # a threshold above the tilt leaves it uncorrected
    flat = calibrate(imgs, scene(), options=ExtractOptions(tilt_threshold_deg=3.0))
    assert not flat.correct_tilt and "not measurable" in _stages(flat)[1]["tilt"]


def test_the_base_is_combined_over_the_first_frames():
    imgs, _ = frames(heap(), np.arange(8.0))
    cal = calibrate(imgs, scene())
    assert f"frame(s) {', '.join(map(str, range(BASE_FRAMES)))} " in cal.base_why
    assert cal.base_apex_column is not None


def test_without_a_visible_plate_calibration_stops_naming_base_y_px():
    imgs, _ = frames(heap(base_y_px=420.0), [0.0, 1.0])  # the plate lies below the frame
    with pytest.raises(InputError, match="base_y_px") as exc:
        calibrate(imgs, scene(), source="seq")
    assert "\n" not in str(exc.value) and "seq: no frame of the 2 read shows the plate" in str(exc.value)


def test_an_invisible_plate_under_the_heap_is_its_bottom_edge():
    imgs, _ = frames(heap(plate=False), [0.0])
    assert calibrate(imgs, scene()).base.intercept_px == pytest.approx(360.0, abs=0.1)


def test_empty_cell_frames_before_the_heap_are_passed_over():
    hs = heap()
    imgs, _ = frames(hs, [0.0, 1.0])
    cal = calibrate([empty_cell(hs, seed=2), *imgs], scene())
    assert cal.base.intercept_px == pytest.approx(360.0, abs=0.2) and "frame(s) 1, 2 " in cal.base_why


def test_background_image_gives_the_base():
    hs = heap(illumination_gradient=(0.6, 0.3), background_level=40.0, contrast=100.0, plate_level=90.0)
    imgs, _ = frames(hs, [0.0])
    cal = calibrate(imgs, scene(), background=empty_cell(hs))
    ran, _ = _stages(cal)
    assert "background" in ran and "background image" in ran["base"] and cal.background is not None


def test_interlaced_scene_and_combing_frames_give_fields():
    hs = heap(interlaced=True, noise_sigma=2.0)
    imgs, _ = frames(hs, np.array([[0.0, 4.0], [8.0, 12.0], [16.0, 20.0]]))
    told = calibrate(imgs, scene(scene={"base_y_px": 360.0, "interlaced": True}))
    assert told.fields and told.info["fields_why"] == "scene sets interlaced = true"
    seen = calibrate(imgs, scene(scene={"base_y_px": 360.0}))  # key unset, no container: the fields comb
    assert seen.fields and "combing" in seen.info["fields_why"] and "deinterlace" in _stages(seen)[0]
    assert seen.field_order == "tff"  # the heap rises, and the top field sees it lower: captured first
    progressive, _ = frames(heap(noise_sigma=2.0), [0.0, 4.0, 8.0])
    assert not calibrate(progressive, scene(scene={"base_y_px": 360.0})).fields


def test_frames_may_be_frame_objects_and_are_read_only_as_far_as_needed():
    imgs, _ = frames(heap(), np.arange(3.0))
    read = []

    def stream():
        for k, img in enumerate(imgs * 30):
            read.append(k)
            yield Frame(index=k, image=img, field=None, source="mem")

    cal = calibrate(stream(), scene(scene={"base_y_px": 360.0}))
    assert cal.base.source == "scene" and len(read) < 60  # at most ~50 frames for the field comparison
    assert calibrate(stream(), scene(scene={"base_y_px": 360.0, "interlaced": False})).fields is False


def test_with_base_replaces_the_base_and_decides_the_tilt_again():
    imgs, _ = frames(heap(), [0.0])
    sc = scene()
    cal = calibrate(imgs, sc)
    tilted = BaseLine(intercept_px=360.0, slope=0.035, slope_ci=(0.034, 0.036), n_points=500, source="detected")
    new = cal.with_base(tilted, "restored", sc)
    assert new.correct_tilt and new.base is tilted and new.base_why == "restored"
    assert [s.name for s in new.stages] == [s.name for s in cal.stages]  # replaced in place, not appended
    assert dict((s.name, s.why) for s in new.stages)["base"] == "restored"
    with pytest.raises(dataclasses.FrozenInstanceError):
        cal.base = tilted  # type: ignore[misc]


def test_detect_base_on_says_why_not():
    hs = heap()
    base, how, apex = detect_base_on(empty_cell(hs), scene())
    assert base is None and "no heap above a plate yet" in how and np.isnan(apex)
    imgs, _ = frames(hs, [0.0])
    base, how, apex = detect_base_on(imgs[0], scene())
    assert base is not None and base.intercept_px == pytest.approx(360.0, abs=0.3) and apex == pytest.approx(320, abs=20)
