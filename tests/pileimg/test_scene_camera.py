"""A scene that names a camera file: px/cm and its uncertainty from it, contradictions refused, the lens undone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pileimg.calibration import calibrate
from pileimg.camera import calibrate_chessboard, calibrate_ruler
from pileimg.errors import ConfigError
from pileimg.extraction import extract_profiles, profile_table
from pileimg.io.camera import write_camera
from pileimg.scene import load_scene, scene_from_mapping
from pileimg.synthetic import HeapScene, render_sequence
from pileimg.targets import Lens, render_chessboard

LENS = Lens(k1=-0.06, focal_px=900.0)
SIZE = (800, 500)


@pytest.fixture(scope="module")
def camera_dir(tmp_path_factory) -> Path:  # type: ignore[no-untyped-def]
    d = tmp_path_factory.mktemp("cam")
    board = render_chessboard(SIZE, (15, 8), 1.0, px_per_cm=40.0, lens=LENS, seed=2)
    write_camera(d / "camera.toml", calibrate_chessboard(board, (15, 8), 1.0, source="board"))
    return d


def _scene(d: Path, **keys):  # type: ignore[no-untyped-def]
    text = "[scene]\ncamera = \"camera.toml\"\nheap_brightness = \"brighter\"\n" + "".join(
        f"{k} = {v}\n" for k, v in keys.items())
    (d / "scene.toml").write_text(text)
    return load_scene(d / "scene.toml")


def test_px_per_cm_and_uncertainty_come_from_the_camera_file(camera_dir: Path) -> None:
    sc = _scene(camera_dir)
    assert sc.camera is not None
    assert sc.px_per_cm_x == sc.camera.px_per_cm_x and sc.px_per_cm_y == sc.camera.px_per_cm_y
    assert sc.px_per_cm_x == pytest.approx(40.0, rel=0.003)
    assert sc.scene.px_per_cm_rel_uncertainty == sc.camera.px_per_cm_rel_uncertainty > 0
    assert sc.to_dict()["camera_file"]["method"] == "chessboard"


def test_scene_values_win_unless_they_contradict(camera_dir: Path) -> None:
    sc = _scene(camera_dir, px_per_cm=40.0, px_per_cm_rel_uncertainty=0.002)
    assert sc.px_per_cm_x == 40.0 and sc.scene.px_per_cm_rel_uncertainty == 0.002
    with pytest.raises(ConfigError, match="px_per_cm = 41 contradicts the camera file's px_per_cm_x"):
        _scene(camera_dir, px_per_cm=41.0)
    with pytest.raises(ConfigError, match="no such file"):
        load_scene_text(camera_dir, 'camera = "nowhere.toml"\nheap_brightness = "brighter"\n')


def load_scene_text(d: Path, body: str):  # type: ignore[no-untyped-def]
    (d / "other.toml").write_text("[scene]\n" + body)
    return load_scene(d / "other.toml")


def test_ruler_camera_file_has_no_lens_stage(tmp_path: Path) -> None:
    write_camera(tmp_path / "camera.toml", calibrate_ruler(SIZE, (50.0, 450.0), (750.0, 450.0), 17.5))
    sc = _scene(tmp_path, base_y_px=440.0)
    hs = HeapScene(width=800, height=500, h_m_cm=8.0, base_y_px=440.0, noise_sigma=2.0, blur_sigma_px=0.8)
    imgs = [img for img, _ in render_sequence(hs, [0.0], seed=0)]
    cal = calibrate(imgs, sc)
    assert cal.undistort is None
    assert any(s.name == "undistort" and not s.ran and "no lens" in s.why for s in cal.stages)
    assert scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter"}}).camera is None


def test_lens_is_undone_before_the_surface(camera_dir: Path) -> None:
    """Frames through the lens, with the camera file: the profiles' gamma and l_e match the truth as
    closely as undistorted frames do; without it they are off."""
    hs = HeapScene(width=800, height=500, h_m_cm=8.5, base_y_px=460.0, noise_sigma=2.0, blur_sigma_px=0.8,
                   grain_size_cm=0.05, texture_contrast=0.3)
    imgs = [img for img, _ in render_sequence(hs, [0.0, 1.0, 2.0], seed=1, lens=LENS)]
    from pileimg.analysis import analyze

    def fit(sc):  # type: ignore[no-untyped-def]
        cal = calibrate(imgs, sc)
        table = profile_table(extract_profiles(imgs, sc, cal))
        return analyze(table, model="dry").fit, cal

    with_cam, cal = fit(_scene(camera_dir, sides='["left", "right"]'))
    assert cal.undistort is not None and any(s.name == "undistort" and s.ran for s in cal.stages)
    assert cal.base.intercept_px + cal.base.slope * 400 == pytest.approx(460.0, abs=0.15)
    plain, _ = fit(scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter",
                                                 "sides": ["left", "right"]}}))
    err_cam = abs(with_cam.params["l_e"].value / hs.l_e_cm - 1)
    err_plain = abs(plain.params["l_e"].value / hs.l_e_cm - 1)
    assert err_cam < 0.02 and err_plain > 3 * err_cam
    assert abs(with_cam.params["gamma"].value / hs.gamma - 1) < 0.001
    assert np.isfinite(with_cam.params["l_e"].stderr)
