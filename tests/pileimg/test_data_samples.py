"""data_samples/: small, complete, consistent with its truth, and regenerated identically by its script."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from pileimg.io import FrameReader
from pileimg.synthetic import HeapScene, frame_truth

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "data_samples"
SCRIPT = REPO / "scripts" / "make_data_samples.py"
FILES = ["frame_000.png", "frame_015.png", "frame_029.png", "heap.avi", "scene.toml", "truth.json",
         "lens_chessboard.png", "lens_heap.avi", "lens_truth.json"]
VIDEOS = ("heap.avi", "lens_heap.avi")


def _script():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("make_data_samples", SCRIPT)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_folder_complete_and_small() -> None:
    assert sorted(p.name for p in SAMPLES.iterdir()) == sorted(FILES)
    total = sum(p.stat().st_size for p in SAMPLES.rglob("*") if p.is_file())
    assert total <= 6 * 1024 * 1024, total


def test_scene_file_parses_and_matches_truth() -> None:
    truth = json.loads((SAMPLES / "truth.json").read_text())
    # the paper's polenta (Fig. 1a): 0.5 mm grains, gamma = 0.98, l_e = 1.5 mm, so r = l / l_e = 1/3
    assert (truth["gamma"], truth["l_e_cm"], truth["grain_size_cm"], truth["px_per_cm"]) == (0.98, 0.15, 0.05, 40.0)
    assert truth["material"] == "polenta" and truth["r"] == pytest.approx(1 / 3)
    # a heap about 16 cm high, both feet inside the frame
    heights = [f["h_m_cm"] for f in truth["frames"]]
    assert 15.0 <= min(heights) and max(heights) <= 17.0
    scene_mod = pytest.importorskip("pileimg.scene")
    scene = scene_mod.load_scene(SAMPLES / "scene.toml")
    assert scene.px_per_cm_x == scene.px_per_cm_y == truth["px_per_cm"]
    assert scene.heap_is_brighter
    assert scene.material.grain_size_cm == truth["grain_size_cm"]
    assert scene.scene.base_y_px == truth["base_y_px"]


def test_video_matches_frames_and_truth() -> None:
    truth = json.loads((SAMPLES / "truth.json").read_text())
    renderer = HeapScene.from_dict(truth["renderer"])
    reader = FrameReader(SAMPLES / "heap.avi")
    frames = {f.index: f.image for f in reader}
    n = len(truth["frames"])
    assert len(frames) == n == 30 and not reader.truncated
    for name, k in truth["png_frames"].items():
        png = next(iter(FrameReader(SAMPLES / name))).image
        # the video is MJPG (lossy): close to the lossless PNG of the same frame, far from the others
        assert np.abs(frames[k].astype(float) - png).mean() < 3.0
        other = frames[(k + n // 2) % n]
        assert np.abs(other.astype(float) - png).mean() > np.abs(frames[k].astype(float) - png).mean()
    for rec in truth["frames"][::7]:
        t = frame_truth(renderer, rec["shift_px"])
        assert t.apex_y_px == pytest.approx(rec["apex_y_px"])
        assert renderer.apex_height_cm(shift_px=rec["shift_px"]) == pytest.approx(rec["h_m_cm"])
    # the growth shifts are increasing and sub-pixel
    shifts = np.array([r["shift_px"] for r in truth["frames"]])
    assert np.all(np.diff(shifts) > 0) and np.any(np.abs(shifts - np.round(shifts)) > 0.1)


def test_script_regenerates_identical_files(tmp_path: Path) -> None:
    _script().make(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FILES)
    for name in FILES:
        if name in VIDEOS:
            continue
        assert (tmp_path / name).read_bytes() == (SAMPLES / name).read_bytes(), name
    for video in VIDEOS:
        if (tmp_path / video).read_bytes() != (SAMPLES / video).read_bytes():
            # another FFmpeg build may write other container bytes: the decoded frames must still agree
            new = [f.image for f in FrameReader(tmp_path / video)]
            old = [f.image for f in FrameReader(SAMPLES / video)]
            assert len(new) == len(old)
            for a, b in zip(new, old):
                np.testing.assert_array_equal(a, b)
