"""A lab's first day on the command line: ``calibrate``, ``init``, then ``analyze``, against the truth.

Tolerances (issue 18): with ``camera = ...`` the lens video's gamma error stays below 0.05 %
and l_e's below 0.5 %; ``init`` followed by ``analyze`` reproduces the hand-written scene's
results (within the hand run's total standard uncertainty).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from pileimg.cli import main
from pileimg.runs.demo import data_samples_dir
from pileimg.scene import load_scene
from pileimg.specs import render_spec
from pileimg.synthetic import HeapScene, write_scene
from pileimg.targets import Lens, render_chessboard

SAMPLES = data_samples_dir()


def _fit(out: Path) -> dict:
    return json.loads((out / "fit.json").read_text())


def _value(fit: dict, name: str) -> tuple[float, float]:
    p = fit["params"][name]
    return float(p["value"]), float(p["stderr"])


def test_calibrate_prints_one_line_and_writes_the_camera_file(tmp_path: Path, capsys) -> None:
    out = tmp_path / "camera.toml"
    assert main(["calibrate", str(SAMPLES / "lens_chessboard.png"), "--chessboard", "20x7", "--square-cm", "1.2",
                 "--out", str(out)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("px/cm = ") and "max distortion" in lines[0] and "tilt" in lines[0]
    from pileimg.io.camera import read_camera

    cam = read_camera(out)
    truth = json.loads((SAMPLES / "lens_truth.json").read_text())
    assert cam.px_per_cm_x == pytest.approx(truth["px_per_cm"], rel=0.003)
    assert cam.tilt_deg == pytest.approx(truth["chessboard"]["tilt_deg"], abs=0.05)


def _code(args: list[str]) -> int:
    """The exit code, whether ``main`` returns it or argparse exits with it."""
    try:
        return main(args)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.mark.parametrize(("args", "message"), [
    (["--chessboard", "9x6", "--square-cm", "1.2"], "no chessboard of 9x6"),
    (["--chessboard", "20x7"], "needs --square-cm"),
    (["--chessboard", "2x7", "--square-cm", "1"], "at least 3x3"),
    (["--ruler", "10,10,1000,10"], "needs --distance-cm"),
    (["--ruler", "10,10,5000,10", "--distance-cm", "20"], "outside"),
])
def test_bad_targets_exit_2_with_one_line(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    code = _code(["calibrate", str(SAMPLES / "lens_chessboard.png"), *args, "--out", str(tmp_path / "c.toml")])
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "c.toml").exists()


def test_blurred_board_exit_2(tmp_path: Path, capsys) -> None:
    from pileimg.io.frames import write_frames

    img = render_chessboard((800, 500), (9, 6), 1.5, px_per_cm=40.0, blur_sigma_px=5.0, seed=0)
    write_frames([img], tmp_path, "blur.png")
    assert main(["calibrate", str(tmp_path / "blur.png"), "--chessboard", "9x6", "--square-cm", "1.5",
                 "--out", str(tmp_path / "c.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and ("blurred" in err[0] or "no chessboard" in err[0])


def test_ruler_line(tmp_path: Path, capsys) -> None:
    assert main(["calibrate", str(SAMPLES / "frame_000.png"), "--ruler", "100,690,1300,690", "--distance-cm", "30",
                 "--out", str(tmp_path / "c.toml")]) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("px/cm = 40.000 +/- 0.024 (x)") and "ruler" in line


def test_python_dash_m_pileimg_help() -> None:
    proc = subprocess.run([sys.executable, "-m", "pileimg", "--help"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "calibrate" in proc.stdout and "init" in proc.stdout


def test_init_refuses_to_overwrite_and_needs_a_scale(tmp_path: Path, capsys) -> None:
    (tmp_path / "scene.toml").write_text("# mine\n")
    assert main(["init", str(SAMPLES / "heap.avi"), "--px-per-cm", "40", "--out", str(tmp_path / "scene.toml")]) == 2
    assert "--force" in capsys.readouterr().err
    assert _code(["init", str(SAMPLES / "heap.avi"), "--out", str(tmp_path / "other.toml")]) == 2


@pytest.mark.slow
def test_init_then_analyze_reproduces_the_hand_scene_on_the_sample(tmp_path: Path, capsys) -> None:
    draft = tmp_path / "scene.toml"
    assert main(["init", str(SAMPLES / "heap.avi"), "--px-per-cm", "40", "--out", str(draft)]) == 0
    assert (tmp_path / "scene_preview.png").stat().st_size > 10_000
    hand, mine = load_scene(SAMPLES / "scene.toml"), load_scene(draft)
    assert mine.scene.heap_brightness == hand.scene.heap_brightness
    assert mine.sides == hand.sides
    assert mine.scene.roi is not None and hand.scene.roi is not None
    assert all(abs(a - b) <= 2 for a, b in zip(mine.scene.roi, hand.scene.roi))
    assert mine.scene.interlaced is False and mine.scene.frame_rate == 25.0
    runs = {}
    for name, scene in (("hand", SAMPLES / "scene.toml"), ("draft", draft)):
        assert main(["analyze", str(SAMPLES / "heap.avi"), "--scene", str(scene), "--out", str(tmp_path / name),
                     "--frames", "::2", "-q"]) == 0
        runs[name] = _fit(tmp_path / name)
    assert runs["draft"]["selection"]["chosen"] == runs["hand"]["selection"]["chosen"] == "dry"
    for p in ("gamma", "l_e"):
        (a, sa), (b, _) = _value(runs["hand"], p), _value(runs["draft"], p)
        assert abs(a - b) < sa, (p, a, b, sa)
    assert (tmp_path / "draft" / "run.log").is_file()


@pytest.mark.slow
def test_lens_video_with_a_camera_file(tmp_path: Path, capsys) -> None:
    """A 1560 x 720 video through a lens (k1 = -0.06, about 10 px at the corners), calibrated from
    a chessboard photo through the same lens: gamma within 0.05 %, l_e within 0.5 %."""
    from pileimg.io.frames import write_frames

    lens = Lens(k1=-0.06, focal_px=2000.0)
    board = render_chessboard((1560, 720), (17, 7), 1.8, px_per_cm=40.0, tilt_deg=-0.3, lens=lens, seed=11)
    write_frames([board], tmp_path, "board.png")
    heap = HeapScene(h_m_cm=15.6, width=1560, height=720, apex_x_px=780.0, base_y_px=690.5, grain_size_cm=0.05,
                     texture_contrast=0.35, illumination_gradient=(0.15, 0.05), noise_sigma=2.0, blur_sigma_px=0.7,
                     cell_x_px=(20.0, 1540.0))
    write_scene(heap, [0.9 * k for k in range(16)], tmp_path, seed=5, video_name="heap.avi", lens=lens)
    assert main(["calibrate", str(tmp_path / "board.png"), "--chessboard", "17x7", "--square-cm", "1.8",
                 "--out", str(tmp_path / "camera.toml")]) == 0
    assert main(["init", str(tmp_path / "heap.avi"), "--camera", str(tmp_path / "camera.toml"),
                 "--out", str(tmp_path / "scene.toml")]) == 0
    text = (tmp_path / "scene.toml").read_text().replace("# grain_size_cm = 0.05", "grain_size_cm = 0.05")
    (tmp_path / "scene.toml").write_text(text)
    assert main(["analyze", str(tmp_path / "heap.avi"), "--scene", str(tmp_path / "scene.toml"),
                 "--out", str(tmp_path / "run"), "-q"]) == 0
    fit = _fit(tmp_path / "run")
    gamma, l_e = _value(fit, "gamma")[0], _value(fit, "l_e")[0]
    assert abs(gamma / 0.98 - 1) < 5e-4, gamma
    assert abs(l_e / 0.15 - 1) < 5e-3, l_e
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert any(s["stage"] == "undistort" for s in run["stages_run"])


@pytest.mark.parametrize("spec", [
    # a darker heap on a slightly tilted plate, no cell walls
    {"heap_brightness": "darker", "background_level": 200.0, "plate_level": 120.0, "contrast": 120.0,
     "tilt_deg": 1.2, "width": 900, "height": 520, "h_m_cm": 9.0, "base_y_px": 480.0, "noise_sigma": 2.0,
     "blur_sigma_px": 0.8, "n_frames": 6, "shift_step_px": 1.0},
    # an interlaced video between cell walls
    {"interlaced": True, "width": 900, "height": 520, "h_m_cm": 9.0, "base_y_px": 480.0, "noise_sigma": 2.0,
     "blur_sigma_px": 0.8, "cell_x_px": [20.0, 880.0], "n_frames": 6, "shift_step_px": 2.0},
], ids=["darker-tilted", "interlaced-walls"])
def test_init_then_analyze_on_test_set_videos(tmp_path: Path, capsys, spec: dict) -> None:
    """Videos of the test set: init's draft gives the hand scene's (render_spec's) answer."""
    from pileimg.io.frames import write_video

    rendered = render_spec(spec, seed=3)
    write_video(rendered.images, tmp_path / "heap.avi", fps=25.0)
    hand = tmp_path / "hand.toml"
    from pileimg.io.camera import toml_value

    sec = rendered.scene_mapping()["scene"]
    hand.write_text("[scene]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in sec.items()))
    assert main(["init", str(tmp_path / "heap.avi"), "--px-per-cm", "40", "--out", str(tmp_path / "draft.toml")]) == 0
    draft = load_scene(tmp_path / "draft.toml")
    assert draft.scene.heap_brightness == spec.get("heap_brightness", "brighter")
    assert draft.scene.interlaced is bool(spec.get("interlaced", False))
    fits = {}
    for name in ("hand", "draft"):
        assert main(["analyze", str(tmp_path / "heap.avi"), "--scene", str(tmp_path / f"{name}.toml"),
                     "--out", str(tmp_path / name), "--model", "dry", "-q"]) == 0
        fits[name] = _fit(tmp_path / name)
    for p in ("gamma", "l_e"):
        (a, sa), (b, sb) = _value(fits["hand"], p), _value(fits["draft"], p)
        assert abs(a - b) < max(sa, sb), (p, a, b, sa, sb)


def test_init_finds_a_heap_that_appears_late(tmp_path: Path, capsys) -> None:
    """The first frames show an empty cell: init looks further in for the heap's brightness."""
    from pileimg.io.frames import write_video
    from pileimg.synthetic import render_sequence

    hs = HeapScene(width=640, height=400, h_m_cm=6.0, base_y_px=360.0, noise_sigma=2.0, blur_sigma_px=0.8,
                   heap_brightness="darker", background_level=200.0, plate_level=120.0, contrast=120.0)
    empty = HeapScene(**{**hs.to_dict(), "heap": False})
    imgs = [img for img, _ in render_sequence(empty, [0.0] * 12, seed=1)]
    imgs += [img for img, _ in render_sequence(hs, [0.0, 1.0, 2.0, 3.0], seed=2)]
    write_video(imgs, tmp_path / "late.avi", fps=25.0)
    assert main(["init", str(tmp_path / "late.avi"), "--px-per-cm", "40", "--out", str(tmp_path / "s.toml")]) == 0
    assert load_scene(tmp_path / "s.toml").scene.heap_brightness == "darker"
    empty_only = tmp_path / "empty.avi"
    write_video(imgs[:12], empty_only, fps=25.0)
    assert main(["init", str(empty_only), "--px-per-cm", "40", "--out", str(tmp_path / "e.toml")]) == 2
    assert "shows a heap" in capsys.readouterr().err
