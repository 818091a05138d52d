#!/usr/bin/env python
"""Regenerate ``data_samples/``: a synthetic growing heap of lead spheres, reproducibly.

The heap follows eq. (3) of Alonso & Herrmann (1996) with the paper's fit for
lead spheres and polenta, gamma = 0.98 and l_e = 1.5 mm, 2 mm grains, imaged at
40 px/cm, growing by an outward shift of its sides (translational growth).

Writes (fixed seed, no time stamps: a rerun gives the same bytes with the same
OpenCV/FFmpeg build):

* ``heap.avi``   - 40 frames, 960 x 480, 8-bit grey, MJPG (lossy, as lab video is);
* ``frame_000.png``, ``frame_020.png``, ``frame_039.png`` - the same frames, lossless;
* ``scene.toml`` - the scene file for ``pileimg profiles`` / ``analyze``;
* ``truth.json`` - the true parameters, the renderer options and per-frame shifts.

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

SEED = 20260412
N_FRAMES = 40
PNG_FRAMES = (0, 20, 39)

SCENE = HeapScene(
    model="dry",
    gamma=0.98,
    l_e_cm=0.15,
    h_m_cm=8.0,
    px_per_cm_x=40.0,
    px_per_cm_y=40.0,
    width=960,
    height=480,
    apex_x_px=480.0,
    base_y_px=430.5,
    heap_brightness="brighter",
    background_level=50.0,
    contrast=130.0,
    plate_level=115.0,
    grain_size_cm=0.2,
    texture_contrast=0.35,
    illumination_gradient=(0.15, 0.05),
    noise_sigma=2.0,
    blur_sigma_px=0.7,
    cell_x_px=(30.0, 930.0),
    cell_wall_px=6.0,
)

SCENE_TOML = """\
# Synthetic heap of 2 mm lead spheres; written by scripts/make_data_samples.py (do not edit).
# Truth (gamma = 0.98, l_e = 0.15 cm, per-frame shifts) in truth.json.
[scene]
px_per_cm = 40.0
heap_brightness = "brighter"
base_y_px = 430.5
roi = [34, 0, 926, 480]
sides = ["left", "right"]

[material]
grain_size_cm = 0.2
"""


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
        "description": "Synthetic heap of 2 mm lead spheres, eq. (3) of Alonso & Herrmann, PRL 76, 4911 (1996); "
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
