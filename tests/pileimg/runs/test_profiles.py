"""The profiles run end to end: files, run.json stages, checkpoints and damaged input (in-memory tests of the
computation are in tests/pileimg/test_calibration.py, test_extraction.py and test_analysis.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pileimg.errors import InputError
from pileimg.io.frames import FrameSelection, write_frames
from pileimg.io.tables import read_profiles, read_table
from pileimg.extraction import ExtractOptions
from pileimg.runs.analyze import run_analyze
from pileimg.runs.profiles import run_profiles
from pileimg.synthetic import render_sequence

from .._heaps import empty_cell, heap as _heap, scene as _scene, write_sequence as _write_sequence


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
    from pileimg.io.frames import FrameReader

    png = next(iter(FrameReader(tmp_path / "out" / "frame.png", gray=True))).image
    assert png.shape == (400, 640)  # the two fields woven back into the frame


def test_background_stage_and_size_check(tmp_path):
    hs = _heap(illumination_gradient=(0.6, 0.3), background_level=40.0, contrast=100.0, plate_level=90.0)
    src, _ = _write_sequence(tmp_path, hs, [0.0])
    bg = empty_cell(hs)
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


def test_frames_table_is_complete(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0, 3.0])
    pr = run_profiles(src, _scene(tmp_path, scene={"base_y_px": 360.0}), tmp_path / "out",
                      frames=FrameSelection(start=1, step=2))
    assert pr.frames["frame"].tolist() == [1, 3]
    assert isinstance(pr.frames, pd.DataFrame)


def test_interrupted_run_resumes_to_the_same_result(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0, 3.0, 4.0])
    scene = _scene(tmp_path)
    run_profiles(src, scene, tmp_path / "full", checkpoint_every=2)
    calls = []

    def stop_after_three(stage: str, done: int, total: int | None) -> None:
        if stage != "extract" or done == 0:
            return
        calls.append(done)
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
    assert "resume" in ran and "restored from the checkpoint" in ran["base"]
    # the base comes back whole (its stderr too, which the error budget uses)
    full, cut = (json.loads((tmp_path / d / "run.json").read_text())["base"] for d in ("full", "cut"))
    assert cut == full and cut["stderr_px"] is not None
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


def test_empty_cell_frames_before_the_heap_are_skipped_and_the_base_found_later(tmp_path):
    hs = _heap()
    d, _ = _write_sequence(tmp_path, hs, [0.0, 1.0])
    write_frames([empty_cell(hs, seed=2)], d, "a_empty.png")  # sorts first
    pr = run_profiles(d, _scene(tmp_path), tmp_path / "out")
    assert pr.n_skipped == 1 and pr.n_ok == 2
    assert "no heap" in pr.frames["reason"].iloc[0]
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    assert rec["base"]["intercept_px"] == pytest.approx(360.0, abs=0.2)


def test_worker_processes_write_the_same_files_byte_for_byte(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(noise_sigma=2.0), np.linspace(0.0, 6.0, 9))
    scene = _scene(tmp_path)
    one = run_profiles(src, scene, tmp_path / "one", workers=1)
    two = run_profiles(src, scene, tmp_path / "two", workers=2, checkpoint_every=4)
    assert one.record.extra["frames"]["workers"] == 1 and two.record.extra["frames"]["workers"] == 2
    for name in ("surface.csv", "profiles.csv", "frames.csv", "frame.png", "profiles.meta.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes(), name
    # and the kept table is the one read back from profiles.csv
    kept = run_profiles(src, scene, tmp_path / "kept", workers=2, keep_table=True).table
    assert kept is not None
    pd.testing.assert_frame_equal(kept.data, read_profiles(tmp_path / "one" / "profiles.csv").data)


def test_timings_and_progress_of_each_stage(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0])
    seen: list[tuple[str, int, int | None]] = []
    pr = run_profiles(src, _scene(tmp_path), tmp_path / "out", progress=lambda *a: seen.append(a))
    timings = json.loads((tmp_path / "out" / "run.json").read_text())["timings_s"]
    assert {"calibrate", "decode+extract", "write tables", "finish"} <= set(timings)
    assert all(v >= 0 for v in timings.values()) and pr.record.timer.timings == timings
    extract = [c for c in seen if c[0] == "extract"]
    assert extract[0] == ("extract", 0, 3) and extract[-1] == ("extract", 3, 3)
    assert [d for _, d, _ in extract] == [0, 1, 2, 3]
    assert ("calibrate", 0, 1) in seen and ("calibrate", 1, 1) in seen


def test_resume_cuts_the_tables_back_to_the_checkpoint(tmp_path):
    """Rows appended after the last checkpoint (the process was killed before the next) are not kept twice."""
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0, 3.0, 4.0])
    scene = _scene(tmp_path)
    run_profiles(src, scene, tmp_path / "full")
    calls = []

    def stop(stage: str, done: int, total: int | None) -> None:
        if stage == "extract" and done == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_profiles(src, scene, tmp_path / "cut", checkpoint_every=2, progress=stop)
    parts = tmp_path / "cut" / ".partial"
    state = read_table(parts / "state.csv")[1]
    assert state["n_frames"] == 2 and state["n_parts"] == 1
    with (parts / "surface.csv").open("ab") as fh:  # rows written after the checkpoint, then a kill
        fh.write(b"2,0,1.5,1\n2,1,1.5,1\n")
    pr = run_profiles(src, scene, tmp_path / "cut", checkpoint_every=2, resume=True)
    assert pr.n_frames == 5 and calls == []
    for name in ("surface.csv", "profiles.csv", "frames.csv"):
        assert (tmp_path / "full" / name).read_bytes() == (tmp_path / "cut" / name).read_bytes(), name


def test_a_checkpoint_of_an_older_version_is_refused(tmp_path):
    src, _ = _write_sequence(tmp_path, _heap(), [0.0, 1.0, 2.0])
    scene = _scene(tmp_path)

    def stop(stage: str, done: int, total: int | None) -> None:
        if stage == "extract" and done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_profiles(src, scene, tmp_path / "cut", checkpoint_every=1, progress=stop)
    df, meta = read_table(tmp_path / "cut" / ".partial" / "state.csv")
    del meta["sizes"]  # as the numbered parts of before wrote it
    from pileimg.io.tables import write_table

    write_table(df, tmp_path / "cut" / ".partial" / "state.csv", meta=meta)
    with pytest.raises(InputError, match="older version of pileimg"):
        run_profiles(src, scene, tmp_path / "cut", resume=True)
