"""pileimg.camera and pileimg.io.camera: px/cm, lens and tilt from a rendered target, against the truth.

Tolerances (issue 18): a rendered chessboard seen through a known lens gives px/cm within
0.3 % and distortion coefficients that undo the lens to <= 0.2 px RMS over the image.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from pileimg.camera import CameraModel, Undistorter, calibrate_chessboard, calibrate_ruler, distortion_field
from pileimg.errors import ConfigError, InputError
from pileimg.io.camera import camera_toml, read_camera, write_camera
from pileimg.targets import Lens, distort_image, render_chessboard

SIZE = (1560, 720)
LENS = Lens(k1=-0.06, focal_px=2000.0)  # about 9.8 px at the corners
PATTERN = (17, 7)


def _undistortion_rms(cam: CameraModel, lens: Lens, size: tuple[int, int]) -> float:
    """RMS distance (px) between where the calibration and the true lens put the image's points."""
    pts, est = distortion_field(cam, n=41)
    true = lens.undistort_points(pts, size)
    return float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))


@pytest.fixture(scope="module")
def board() -> np.ndarray:
    return render_chessboard(SIZE, PATTERN, 1.8, px_per_cm=40.0, tilt_deg=0.7, lens=LENS, seed=1)


def test_chessboard_through_a_known_lens(board: np.ndarray) -> None:
    cam = calibrate_chessboard(board, PATTERN, 1.8, source="board.png")
    for s, se in ((cam.px_per_cm_x, cam.px_per_cm_x_stderr), (cam.px_per_cm_y, cam.px_per_cm_y_stderr)):
        assert abs(s / 40.0 - 1) < 0.003  # the tolerance
        assert abs(s - 40.0) < 4 * se  # and the stated uncertainty holds the truth
    assert _undistortion_rms(cam, LENS, SIZE) <= 0.2
    true_max = float(np.max(np.hypot(*(distortion_field(cam)[0] - LENS.undistort_points(distortion_field(cam)[0],
                                                                                             SIZE)).T)))
    assert cam.max_distortion_px == pytest.approx(true_max, abs=0.3)
    assert cam.tilt_deg == pytest.approx(0.7, abs=0.02)
    assert cam.fitted == ("k1",) and cam.dist_coeffs[1:] == (0.0, 0.0, 0.0, 0.0)  # k1 alone: the corners need no k2
    assert cam.residual_rms_px < 0.1 and cam.n_points == 17 * 7


@pytest.mark.parametrize(("sx", "sy", "tilt", "lens"), [
    (40.0, 40.0, 0.0, Lens()),                               # no lens at all
    (40.0, 42.0, -1.5, Lens(k1=-0.04, k2=0.01, focal_px=1800.0)),  # non-square pixels, tilted, k2
    (36.0, 36.0, 2.0, Lens(k1=0.03, focal_px=1500.0)),        # pincushion
])
def test_scale_tilt_and_lens_recovered(sx: float, sy: float, tilt: float, lens: Lens) -> None:
    img = render_chessboard(SIZE, PATTERN, 1.8 * 40.0 / max(sx, sy), px_per_cm_x=sx, px_per_cm_y=sy, tilt_deg=tilt,
                            lens=lens, seed=3)
    cam = calibrate_chessboard(img, PATTERN, 1.8 * 40.0 / max(sx, sy))
    assert cam.px_per_cm_x == pytest.approx(sx, rel=0.003)
    assert cam.px_per_cm_y == pytest.approx(sy, rel=0.003)
    assert cam.tilt_deg == pytest.approx(tilt, abs=0.05)
    assert _undistortion_rms(cam, lens, SIZE) <= 0.2


def test_k2_is_fitted_where_the_corners_show_it() -> None:
    lens = Lens(k1=-0.03, k2=-0.08, focal_px=1300.0)  # a strong fourth-order term over the board
    img = render_chessboard(SIZE, (35, 14), 1.0, px_per_cm=40.0, lens=lens, seed=5)
    cam = calibrate_chessboard(img, (35, 14), 1.0)
    assert cam.fitted == ("k1", "k2")
    assert _undistortion_rms(cam, lens, SIZE) <= 0.2
    # the small board of the other tests does not call for it (test_chessboard_through_a_known_lens)


def test_tangential_terms_when_asked() -> None:
    lens = Lens(k1=-0.05, p1=0.002, p2=-0.001, focal_px=2000.0)
    img = render_chessboard(SIZE, PATTERN, 1.8, px_per_cm=40.0, lens=lens, seed=4)
    cam = calibrate_chessboard(img, PATTERN, 1.8, tangential=True)
    assert cam.fitted[0] == "k1" and cam.fitted[-2:] == ("p1", "p2")
    assert _undistortion_rms(cam, lens, SIZE) <= 0.2
    assert cam.px_per_cm_x == pytest.approx(40.0, rel=0.003)


def test_square_size_uncertainty_adds_in_quadrature(board: np.ndarray) -> None:
    a = calibrate_chessboard(board, PATTERN, 1.8)
    b = calibrate_chessboard(board, PATTERN, 1.8, square_cm_uncertainty=0.018)  # 1 %
    assert b.px_per_cm_rel_uncertainty == pytest.approx(math.hypot(a.px_per_cm_rel_uncertainty, 0.01), rel=1e-3)


def test_bad_targets_are_one_line_errors(board: np.ndarray) -> None:
    with pytest.raises(InputError, match="no chessboard of 9x6"):
        calibrate_chessboard(board, (9, 6), 1.8)
    with pytest.raises(InputError, match="no chessboard|blurred"):
        calibrate_chessboard(np.full((400, 600), 128, np.uint8), (9, 6), 1.0)
    blurred = render_chessboard(SIZE, PATTERN, 1.8, px_per_cm=40.0, blur_sigma_px=6.0, seed=2)
    with pytest.raises(InputError, match="blurred|no chessboard"):
        calibrate_chessboard(blurred, PATTERN, 1.8)
    with pytest.raises(InputError, match="square size"):
        calibrate_chessboard(board, PATTERN, 0.0)


def test_ruler() -> None:
    cam = calibrate_ruler((1560, 720), (100.0, 600.0), (1300.0, 600.0), 30.0, point_uncertainty_px=0.5)
    assert cam.px_per_cm_x == cam.px_per_cm_y == 40.0
    assert cam.px_per_cm_rel_uncertainty == pytest.approx(math.sqrt(2) * 0.5 / 1200.0)
    assert not cam.has_distortion and cam.tilt_deg == 0.0
    tilted = calibrate_ruler((1560, 720), (100.0, 600.0), (1300.0, 600.0 - 1200.0 * math.tan(math.radians(1.0))), 30.0)
    assert tilted.tilt_deg == pytest.approx(1.0)
    with pytest.raises(InputError, match="outside"):
        calibrate_ruler((100, 100), (0.0, 0.0), (200.0, 0.0), 1.0)
    with pytest.raises(InputError, match="apart"):
        calibrate_ruler((100, 100), (10.0, 10.0), (12.0, 10.0), 1.0)


def test_undistorter_undoes_the_lens_on_frames_and_fields(board: np.ndarray) -> None:
    cam = calibrate_chessboard(board, PATTERN, 1.8)
    und = Undistorter(cam)
    # an image with a smooth ramp, distorted by the true lens, comes back to the ramp
    yy, xx = np.mgrid[0:SIZE[1], 0:SIZE[0]].astype(np.float32)
    ramp = 0.1 * xx + 0.2 * yy
    back = und.apply(distort_image(ramp, LENS))
    inner = (slice(40, -40), slice(40, -40))
    assert np.sqrt(np.mean((back[inner] - ramp[inner]) ** 2)) < 0.2 * math.hypot(0.1, 0.2)
    # a field is undistorted as the same rows of the undistorted frame, at half the vertical resolution
    whole = und.apply(distort_image(ramp, LENS))
    for f in (0, 1):
        field = und.apply(distort_image(ramp, LENS)[f::2], field=f)
        assert np.abs(field[20:-20, 40:-40] - whole[f::2][20:-20, 40:-40]).max() < 0.5
    assert und.apply(board).dtype == np.uint8
    with pytest.raises(InputError, match="calibrated on 1560x720"):
        und.apply(np.zeros((100, 100), np.uint8))
    again = pickle.loads(pickle.dumps(und))  # worker processes rebuild the maps
    assert not again._maps and np.array_equal(again.apply(board), und.apply(board))


def test_camera_file_round_trip(tmp_path, board: np.ndarray) -> None:  # type: ignore[no-untyped-def]
    cam = calibrate_chessboard(board, PATTERN, 1.8, source="board.png")
    path = write_camera(tmp_path / "camera.toml", cam, header=["a test"])
    assert read_camera(path) == cam
    assert camera_toml(cam).count("[camera]") == 1
    text = path.read_text().replace("[camera]", "[camera]\nfocal = 3")
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ConfigError, match="unknown key 'focal'"):
        read_camera(tmp_path / "bad.toml")
    (tmp_path / "empty.toml").write_text("[lens]\n")
    with pytest.raises(ConfigError, match="unknown table 'lens'"):
        read_camera(tmp_path / "empty.toml")


def test_squares_counted_instead_of_corners_is_named(board: np.ndarray) -> None:
    with pytest.raises(InputError, match="but one of 17x7: --chessboard counts the inner corners"):
        calibrate_chessboard(board, (18, 8), 1.8)
