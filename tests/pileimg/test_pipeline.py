"""The pipeline: scene-driven stages, per-frame errors, and accuracy end to end on synthetic frames."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pileimg.errors import InputError
from pileimg.io.frames import write_frames
from pileimg.io.tables import read_profiles, read_table
from pileimg.pipeline import ExtractOptions, run_analyze, run_profiles
from pileimg.scene import scene_from_mapping
from pileimg.synthetic import HeapScene, render_frame, render_sequence

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "data_samples"


def _scene(tmp_path: Path, **keys):
    return scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter", **keys.pop("scene", {})},
                               **keys}, base_dir=tmp_path)


def _heap(**kw) -> HeapScene:
    base = dict(width=640, height=400, h_m_cm=6.0, base_y_px=360.0, noise_sigma=3.0, blur_sigma_px=1.0)
    base.update(kw)
    return HeapScene(**base)


def _write_sequence(tmp_path: Path, hs: HeapScene, shifts, *, seed=0, name="seq"):
    d = tmp_path / name
    truths = []
    imgs = []
    for img, truth in render_sequence(hs, shifts, seed=seed):
        imgs.append(img)
        truths.append(truth)
    write_frames(imgs, d, "f_{index:03d}.png")
    return d, truths


def _stages(run_json: Path) -> tuple[dict[str, str], dict[str, str]]:
    r = json.loads(run_json.read_text())
    return {s["stage"]: s["why"] for s in r["stages_run"]}, {s["stage"]: s["why"] for s in r["stages_skipped"]}


def test_minimal_scene_runs_only_what_it_needs(tmp_path):
    src, truths = _write_sequence(tmp_path, _heap(), [0.0, 2.0])
    scene = _scene(tmp_path)
    pr = run_profiles(src, scene, tmp_path / "out")
    ran, skipped = _stages(tmp_path / "out" / "run.json")
    assert set(skipped) >= {"deinterlace", "background", "roi", "side:left", "tilt"}
    assert "side:right" in ran and "base" in ran and "detected" in ran["base"]
    assert pr.n_ok == 2 and pr.n_skipped == 0
    prof = read_profiles(tmp_path / "out" / "profiles.csv")
    assert set(prof.data["side"]) == {"right"}
    assert prof.units == {"h": "cm", "x": "cm", "time": "frame"}
    surf, _ = read_table(tmp_path / "out" / "surface.csv")
    assert list(surf.columns) == ["frame", "column", "y_px", "valid"]
    assert len(surf) == 2 * 640
    # the surface in the file is the truth to a fraction of a pixel where valid
    f0 = surf[(surf["frame"] == 0) & (surf["valid"] == 1)]
    yt = truths[0].y_true_px[f0["column"].to_numpy()]
    thick = truths[0].base_y_of_x[f0["column"].to_numpy()] - yt
    err = (f0["y_px"].to_numpy() - yt)[thick > 4]
    assert np.sqrt(np.mean(err**2)) < 0.15
    assert (tmp_path / "out" / "frame.png").is_file() and (tmp_path / "out" / "frames.csv").is_file()
    record = json.loads((tmp_path / "out" / "run.json").read_text())
    assert record["frames"]["ok"] == 2 and record["base"]["source"] == "detected"
    assert record["parameters"]["scene"]["px_per_cm_x_effective"] == 40.0


def test_profiles_follow_the_model_in_cm(tmp_path):
    hs = _heap(noise_sigma=2.0)
    src, truths = _write_sequence(tmp_path, hs, [0.0])
    scene = _scene(tmp_path, scene={"base_y_px": 360.0, "sides": ["left", "right"]})
    run_profiles(src, scene, tmp_path / "out")
    prof = read_profiles(tmp_path / "out" / "profiles.csv").data
    ran, skipped = _stages(tmp_path / "out" / "run.json")
    assert "side:left" in ran and "tilt" in skipped
    for side in ("left", "right"):
        p = prof[(prof["side"] == side) & (prof["h"] > 0.5)]
        # x measured from the apex axis: the model's x(h) to ~0.1 px (0.0025 cm) rms
        err = p["x"].to_numpy() - hs.x_of_h(p["h"].to_numpy())
        assert np.sqrt(np.mean(err**2)) < 0.15 / 40.0 * 1 / 0.98 * 2


def test_tilted_base_is_detected_and_corrected(tmp_path):
    hs = _heap(tilt_deg=2.0)
    src, _ = _write_sequence(tmp_path, hs, [0.0])
    run_profiles(src, _scene(tmp_path), tmp_path / "out")
    ran, _ = _stages(tmp_path / "out" / "run.json")
    assert "tilt" in ran
    prof = read_profiles(tmp_path / "out" / "profiles.csv").data
    p = prof[prof["h"] > 0.5]
    err = p["x"].to_numpy() - hs.x_of_h(p["h"].to_numpy())
    assert np.sqrt(np.mean(err**2)) < 0.01  # cm: a quarter pixel after rotating the points
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["base"]["tilt_deg"] == pytest.approx(-2.0, abs=0.05) and rec["base"]["tilt_corrected"]


def test_interlaced_fields_are_analysed_separately(tmp_path):
    hs = _heap(interlaced=True, noise_sigma=2.0)
    src, truths = _write_sequence(tmp_path, hs, np.array([[0.0, 4.0]]))
    scene = _scene(tmp_path, scene={"base_y_px": 360.0, "interlaced": True})
    pr = run_profiles(src, scene, tmp_path / "out")
    ran, _ = _stages(tmp_path / "out" / "run.json")
    assert "deinterlace" in ran and pr.n_ok == 2
    surf, _ = read_table(tmp_path / "out" / "surface.csv")
    assert "field" in surf.columns
    for fld in (0, 1):
        s = surf[(surf["field"] == fld) & (surf["valid"] == 1)]
        t = truths[0].fields[fld]
        cols = s["column"].to_numpy()
        thick = t.base_y_of_x[cols] - t.y_true_px[cols]
        err = (s["y_px"].to_numpy() - t.y_true_px[cols])[thick > 8]
        assert np.sqrt(np.mean(err**2)) < 0.3  # frame rows; a field has half the rows
    prof = read_profiles(tmp_path / "out" / "profiles.csv").data
    assert sorted(prof["time"].unique()) == [0.0, 0.5]


def test_background_stage_and_size_check(tmp_path):
    hs = _heap(illumination_gradient=(0.6, 0.3), background_level=40.0, contrast=100.0, plate_level=90.0)
    src, _ = _write_sequence(tmp_path, hs, [0.0])
    empty = HeapScene(**{**hs.to_dict(), "h_m_cm": 0.05, "l_e_cm": 0.0, "apex_x_px": -5000.0})
    bg, _ = render_frame(empty, 0.0, rng=np.random.default_rng(9))
    write_frames([bg], tmp_path, "empty.png")
    scene = _scene(tmp_path, scene={"background": "empty.png"})
    pr = run_profiles(src, scene, tmp_path / "out")
    ran, _ = _stages(tmp_path / "out" / "run.json")
    assert "background" in ran and "background image" in ran["base"] and pr.n_ok == 1
    write_frames([bg[:-2]], tmp_path, "small.png")
    with pytest.raises(InputError, match="background image"):
        run_profiles(src, _scene(tmp_path, scene={"background": "small.png", "base_y_px": 360.0}), tmp_path / "o2")
    with pytest.raises(InputError, match="does not exist"):
        run_profiles(src, _scene(tmp_path, scene={"background": "nope.png"}), tmp_path / "o3")


def test_frame_without_heap_is_skipped_and_reported(tmp_path):
    hs = _heap()
    d, _ = _write_sequence(tmp_path, hs, [0.0, 1.0, 2.0])
    blank = np.full((400, 640), 50, np.uint8)
    write_frames([blank], d, "f_001.png")  # replace the middle frame
    pr = run_profiles(d, _scene(tmp_path, scene={"base_y_px": 360.0}), tmp_path / "out")
    assert pr.n_ok == 2 and pr.n_skipped == 1
    frames, _ = read_table(tmp_path / "out" / "frames.csv")
    bad = frames[frames["status"] != "ok"]
    assert bad["frame"].tolist() == [1] and "no heap" in bad["reason"].iloc[0]
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["frames"]["skipped_list"][0]["frame"] == 1
    with pytest.raises(InputError, match="no heap"):
        run_profiles(tmp_path / "out" / "frame.png" if False else _blank_dir(tmp_path), _scene(tmp_path), tmp_path / "o")


def _blank_dir(tmp_path: Path) -> Path:
    d = tmp_path / "blank"
    write_frames([np.full((100, 120), 50, np.uint8)] * 2, d, "b_{index}.png")
    return d


def test_heap_touching_the_roi_edge_is_flagged(tmp_path):
    hs = _heap()
    src, truths = _write_sequence(tmp_path, hs, [0.0])
    y_top = int(np.nanmin(truths[0].y_true_px))
    scene = _scene(tmp_path, scene={"base_y_px": 360.0, "roi": [0, y_top + 30, 640, 400]})
    pr = run_profiles(src, scene, tmp_path / "out")
    frames, _ = read_table(tmp_path / "out" / "frames.csv")
    assert pr.n_touching == 1 and bool(frames["touches_edge"].iloc[0])


def test_shift_recovery_within_a_tenth_of_a_pixel(tmp_path):
    hs = _heap(noise_sigma=3.0)
    shifts = np.array([0.0, 1.3, 2.7, 4.1, 6.6])
    src, _ = _write_sequence(tmp_path, hs, shifts)
    res = run_analyze(src, _scene(tmp_path, scene={"base_y_px": 360.0, "sides": ["left", "right"]}),
                      tmp_path / "out")
    al, _ = read_table(tmp_path / "out" / "alignment.csv")
    assert {"frame", "sample", "time", "side", "shift_cm", "residual_rms_cm"} <= set(al.columns)
    for side in ("left", "right"):
        a = al[al["side"] == side].sort_values("time")
        err_px = a["shift_cm"].to_numpy() * 40.0 - shifts
        assert np.abs(err_px).max() <= 0.1, (side, err_px)
    assert (tmp_path / "out" / "fit.json").is_file() and (tmp_path / "out" / "deviation.csv").is_file()
    dev, _ = read_table(tmp_path / "out" / "deviation.csv")
    assert list(dev.columns) == ["side", "h", "mean", "std", "count"]
    aligned = read_profiles(tmp_path / "out" / "profiles_aligned.csv").data
    assert len(aligned) == len(res["profiles_run"].table.data)


@pytest.mark.skipif(not (SAMPLE / "heap.avi").is_file(), reason="data_samples/heap.avi not generated")
def test_lead_sphere_sample_gamma_and_l_e(tmp_path):
    from pileimg.scene import load_scene

    truth = json.loads((SAMPLE / "truth.json").read_text())
    res = run_analyze(SAMPLE / "heap.avi", load_scene(SAMPLE / "scene.toml"), tmp_path / "lead")
    fit = res["fit"]
    assert fit.params["gamma"].value == pytest.approx(truth["gamma"], rel=0.01)
    assert fit.params["l_e"].value == pytest.approx(truth["l_e_cm"], rel=0.05)
    fitj = json.loads((tmp_path / "lead" / "fit.json").read_text())
    assert fitj["model"] == "dry" and fitj["units"]["l_e"] == "cm"


def test_bad_options():
    with pytest.raises(InputError, match="sub-pixel"):
        ExtractOptions(method="best")
    with pytest.raises(InputError):
        ExtractOptions(apex_method="mean")


def test_frames_table_is_complete(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0, 3.0])
    opts = ExtractOptions(start=1, step=2)
    pr = run_profiles(src, _scene(tmp_path, scene={"base_y_px": 360.0}), tmp_path / "out", options=opts)
    assert pr.frames["frame"].tolist() == [1, 3]
    assert isinstance(pr.frames, pd.DataFrame)


def test_interrupted_run_resumes_to_the_same_result(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0, 3.0, 4.0])
    scene = _scene(tmp_path)
    run_profiles(src, scene, tmp_path / "full", checkpoint_every=2)
    calls = []

    def stop_after_three(n: int) -> None:
        calls.append(n)
        if len(calls) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_profiles(src, scene, tmp_path / "cut", checkpoint_every=2, progress=stop_after_three)
    assert (tmp_path / "cut" / ".partial" / "state.csv").is_file()
    assert not (tmp_path / "cut" / "surface.csv").exists()  # nothing half-written under the final names
    pr = run_profiles(src, scene, tmp_path / "cut", checkpoint_every=2, resume=True)
    assert pr.n_frames == 5 and not (tmp_path / "cut" / ".partial").exists()
    for name in ("surface.csv", "profiles.csv", "frames.csv"):
        a, _ = read_table(tmp_path / "full" / name)
        b, _ = read_table(tmp_path / "cut" / name)
        pd.testing.assert_frame_equal(a, b)
    ran, _ = _stages(tmp_path / "cut" / "run.json")
    assert "resume" in ran
    # a checkpoint of other options is refused
    with pytest.raises(KeyboardInterrupt):
        calls.clear()
        run_profiles(src, scene, tmp_path / "cut2", checkpoint_every=2, progress=stop_after_three)
    with pytest.raises(InputError, match="checkpoint"):
        run_profiles(src, scene, tmp_path / "cut2", options=ExtractOptions(method="erf"), resume=True)


def test_truncated_video_is_read_to_the_last_good_frame(tmp_path):
    from pileimg.io.frames import write_video

    hs = _heap(noise_sigma=2.0)
    imgs = [img for img, _ in render_sequence(hs, np.linspace(0, 5, 12), seed=3)]
    video = write_video(imgs, tmp_path / "v.avi")
    data = video.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    pr = run_profiles(cut, _scene(tmp_path, scene={"base_y_px": 360.0}), tmp_path / "out")
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert pr.truncated and rec["frames"]["truncated"]
    assert rec["frames"]["last_good_index"] == pr.n_frames - 1 < 11
    assert pr.n_ok == pr.n_frames


def test_table_writer_is_atomic(tmp_path):
    from pileimg.io.tables import CsvTableWriter

    with CsvTableWriter(tmp_path / "a.csv", columns=["frame", "y"], meta={"k": 1}) as w:
        w.write(pd.DataFrame({"y": [1.5, 2.0], "frame": [0, 1]}))
        w.write(pd.DataFrame({"y": [3.0], "frame": [2]}))
    df, meta = read_table(tmp_path / "a.csv")
    assert df["frame"].tolist() == [0, 1, 2] and meta == {"k": 1}
    with pytest.raises(RuntimeError):
        with CsvTableWriter(tmp_path / "a.csv", columns=["frame", "y"]) as w:
            w.write(pd.DataFrame({"y": [9.0], "frame": [9]}))
            raise RuntimeError("crash")
    df2, _ = read_table(tmp_path / "a.csv")
    pd.testing.assert_frame_equal(df, df2)  # the old file is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "a.meta.json"]  # the old file and its sidecar


def test_without_a_visible_plate_the_run_stops_naming_base_y_px(tmp_path):
    # the plate lies below the frame: no frame shows a base, so no heights can be measured
    src, _ = _write_sequence(tmp_path, _heap(base_y_px=420.0), [0.0, 1.0])
    scene = _scene(tmp_path)
    with pytest.raises(InputError, match="base_y_px") as exc:
        run_profiles(src, scene, tmp_path / "out")
    assert "\n" not in str(exc.value) and "no frame of the 2 read shows the plate" in str(exc.value)
    with pytest.raises(InputError, match="base_y_px"):
        run_analyze(src, scene, tmp_path / "an")


def test_an_invisible_plate_under_the_heap_is_its_bottom_edge(tmp_path):
    # plate=False: background below the base line; the heap's own bottom edge marks the base
    src, _ = _write_sequence(tmp_path, _heap(plate=False), [0.0])
    pr = run_profiles(src, _scene(tmp_path), tmp_path / "out")
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert pr.n_ok == 1 and rec["base"]["intercept_px"] == pytest.approx(360.0, abs=0.1)


def test_empty_cell_frames_before_the_heap_are_skipped_and_the_base_found_later(tmp_path):
    hs = _heap()
    d, _ = _write_sequence(tmp_path, hs, [0.0, 1.0])
    empty = HeapScene(**{**hs.to_dict(), "h_m_cm": 0.05, "l_e_cm": 0.0, "apex_x_px": -5000.0})
    bg, _ = render_frame(empty, 0.0, rng=np.random.default_rng(2))
    write_frames([bg], d, "a_empty.png")  # sorts first
    pr = run_profiles(d, _scene(tmp_path), tmp_path / "out")
    assert pr.n_skipped == 1 and pr.n_ok == 2
    assert "no heap" in pr.frames["reason"].iloc[0]
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["base"]["intercept_px"] == pytest.approx(360.0, abs=0.2)
