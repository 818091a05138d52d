#!/usr/bin/env python
"""Regenerate ``data_samples/``: a synthetic growing dry heap of polenta, reproducibly.

The heap follows eq. (3) of Alonso & Herrmann (1996) with the paper's fit for
polenta (Fig. 1a): 0.5 mm grains, gamma = 0.98 and l_e = 1.5 mm, so r = l / l_e = 1/3.
It is about 16 cm high (15.6 cm in the first frame, 16.2 cm in the last), imaged at
40 px/cm, and grows by an outward shift of its sides (translational growth).

Writes (fixed seed, no time stamps: a rerun gives the same bytes with the same
OpenCV/FFmpeg build):

* ``heap.avi``   - 30 frames, 1560 x 720, 8-bit grey, MJPG (lossy, as lab video is);
* ``frame_000.png``, ``frame_015.png``, ``frame_029.png`` - the same frames, lossless;
* ``scene.toml`` - the scene file for ``pileimg profiles`` / ``analyze``;
* ``truth.json`` - the true parameters, the renderer options and per-frame shifts.

and, for the tutorial (``docs/tutorial``), a second set-up seen through a camera lens with
barrel distortion (k1 = -0.06 on the radius normalised by a 1400 px focal length, about 9 px
at the corners), with no scene file: the user's first day.

* ``lens_chessboard.png`` - a chessboard of 20 x 7 inner corners, 1.2 cm squares, held in
  the cell's plane (tilted by 0.4 degrees), through that lens;
* ``lens_heap.avi`` - 12 frames, 1200 x 540, 40 px/cm, MJPG: a dry polenta heap 11 cm high through it;
* ``lens_truth.json`` - the lens, the scale and the heap's parameters.

Usage::

    python scripts/make_data_samples.py [--out data_samples]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from pileimg import __version__
from pileimg.io.atomic import write_json_atomic, write_text_atomic
from pileimg.synthetic import HeapScene, write_scene
from pileimg.targets import Lens, render_chessboard

SEED = 20261216
N_FRAMES = 30
PNG_FRAMES = (0, 15, 29)

SCENE = HeapScene(
    model="dry",
    gamma=0.98,
    l_e_cm=0.15,
    h_m_cm=15.6,
    px_per_cm_x=40.0,
    px_per_cm_y=40.0,
    width=1560,
    height=720,
    apex_x_px=780.0,
    base_y_px=690.5,
    heap_brightness="brighter",
    background_level=50.0,
    contrast=130.0,
    plate_level=115.0,
    grain_size_cm=0.05,
    texture_contrast=0.35,
    illumination_gradient=(0.15, 0.05),
    noise_sigma=2.0,
    blur_sigma_px=0.7,
    cell_x_px=(20.0, 1540.0),
    cell_wall_px=6.0,
)

SCENE_TOML = """\
# Synthetic dry heap of polenta (0.5 mm grains); written by scripts/make_data_samples.py (do not edit).
# Truth (gamma = 0.98, l_e = 0.15 cm, r = 1/3, per-frame shifts) in truth.json.
[scene]
px_per_cm = 40.0
heap_brightness = "brighter"
base_y_px = 690.5
roi = [24, 0, 1536, 720]
sides = ["left", "right"]

[material]
grain_size_cm = 0.05
"""


LENS = Lens(k1=-0.06, focal_px=1400.0)
LENS_SEED = 20261217
LENS_FRAMES = 12
CHESSBOARD = {"pattern": (20, 7), "square_cm": 1.2, "tilt_deg": 0.4, "px_per_cm": 40.0}
LENS_SCENE = HeapScene(
    model="dry", gamma=0.98, l_e_cm=0.15, h_m_cm=11.0, px_per_cm_x=40.0, px_per_cm_y=40.0, width=1200, height=540,
    apex_x_px=600.0, base_y_px=512.5, heap_brightness="brighter", background_level=50.0, contrast=130.0,
    plate_level=115.0, grain_size_cm=0.05, texture_contrast=0.35, illumination_gradient=(0.1, 0.05), noise_sigma=2.0,
    blur_sigma_px=0.7, cell_x_px=(16.0, 1184.0), cell_wall_px=6.0,
)


def shifts_px(n: int = N_FRAMES) -> np.ndarray:
    """Outward shift of the sides per frame (px): steady growth with an uneven, sub-pixel pace."""
    k = np.arange(n, dtype=float)
    return 0.85 * k + 0.25 * np.sin(1.3 * k)


def make(out: Path) -> dict[str, object]:
    """Write the sample into *out* and return the truth record."""
    out.mkdir(parents=True, exist_ok=True)
    s = shifts_px()
    record = write_scene(SCENE, s, out, seed=SEED, fps=25.0, video_name="heap.avi",
                         frames_pattern="frame_{index:03d}.png", frames_at=PNG_FRAMES)
    truth = {
        "description": "Synthetic dry heap of polenta (0.5 mm grains, r = l/l_e = 1/3), eq. (3) of Alonso & Herrmann, "
                       "PRL 76, 4911 (1996), with the paper's polenta fit (Fig. 1a); "
                       "each frame's side profile is x(h) = (h_m - h)/gamma + l_e ln(h_m/h) + shift, which is eq. (3) "
                       "with h_m = the frame's apex height h_m_cm (listed per frame).",
        "generator": "scripts/make_data_samples.py",
        "pileimg_version": __version__,
        "seed": SEED,
        "model": "dry",
        "gamma": SCENE.gamma,
        "l_e_cm": SCENE.l_e_cm,
        "h_m_cm_at_zero_shift": SCENE.h_m_cm,
        "grain_size_cm": SCENE.grain_size_cm,
        "material": "polenta",
        "r": SCENE.grain_size_cm / SCENE.l_e_cm,  # type: ignore[operator]
        "px_per_cm": SCENE.px_per_cm_x,
        "base_y_px": SCENE.base_y,
        "apex_x_px": SCENE.apex_x,
        "video": "heap.avi",
        "png_frames": {f"frame_{k:03d}.png": k for k in PNG_FRAMES},
        "y_true_definition": "pileimg.synthetic.frame_truth(HeapScene.from_dict(renderer), shift_px).y_true_px",
        "frames": [
            {
                "index": k,
                "shift_px": float(s[k]),
                "shift_cm": float(s[k] / SCENE.px_per_cm_x),
                "h_m_cm": SCENE.apex_height_cm(shift_px=float(s[k])),
                "apex_y_px": record["frames"][k]["apex_y_px"],  # type: ignore[index]
            }
            for k in range(N_FRAMES)
        ],
        "renderer": SCENE.to_dict(),
    }
    write_json_atomic(out / "truth.json", truth)
    write_text_atomic(out / "scene.toml", SCENE_TOML)
    make_lens(out)
    return truth


def make_lens(out: Path) -> dict[str, object]:
    """Write the tutorial's chessboard photo and lens video into *out*; return their truth."""
    from pileimg.io.frames import write_frames

    board = render_chessboard((LENS_SCENE.width, LENS_SCENE.height), CHESSBOARD["pattern"], CHESSBOARD["square_cm"],
                              px_per_cm=CHESSBOARD["px_per_cm"], tilt_deg=CHESSBOARD["tilt_deg"], lens=LENS,
                              noise_sigma=1.5, seed=LENS_SEED)
    write_frames([board], out, "lens_chessboard.png")
    s = 0.9 * np.arange(LENS_FRAMES, dtype=float) + 0.2 * np.sin(1.1 * np.arange(LENS_FRAMES))
    record = write_scene(LENS_SCENE, s, out, seed=LENS_SEED, fps=25.0, video_name="lens_heap.avi", lens=LENS)
    truth = {
        "description": "A dry polenta heap (eq. 3 of Alonso & Herrmann 1996, the paper's Fig. 1a fit) seen through a "
                       "lens with barrel distortion, and a chessboard photo taken through the same lens in the cell's "
                       "plane; for docs/tutorial. No scene file: 'pileimg calibrate' and 'pileimg init' make it.",
        "generator": "scripts/make_data_samples.py",
        "seed": LENS_SEED,
        "lens": LENS.to_dict(),
        "lens_model": "OpenCV: x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + tangential, x = (u - c_x)/focal_px, "
                      "c = ((W - 1)/2, (H - 1)/2) + center_offset_px",
        "chessboard": {"file": "lens_chessboard.png", "pattern": list(CHESSBOARD["pattern"]),
                       "square_cm": CHESSBOARD["square_cm"], "tilt_deg": CHESSBOARD["tilt_deg"]},
        "px_per_cm": LENS_SCENE.px_per_cm_x,
        "model": "dry", "gamma": LENS_SCENE.gamma, "l_e_cm": LENS_SCENE.l_e_cm,
        "grain_size_cm": LENS_SCENE.grain_size_cm, "base_y_px_undistorted": LENS_SCENE.base_y,
        "video": "lens_heap.avi",
        "frames": [{"index": k, "shift_px": float(s[k]), "h_m_cm": LENS_SCENE.apex_height_cm(shift_px=float(s[k]))}
                   for k in range(LENS_FRAMES)],
        "renderer": LENS_SCENE.to_dict(),
        "frames_written": len(record["frames"]),  # type: ignore[arg-type]
    }
    write_json_atomic(out / "lens_truth.json", truth)
    return truth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent.parent / "data_samples",
                        help="output folder (default: the repository's data_samples/)")
    args = parser.parse_args(argv)
    make(args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
