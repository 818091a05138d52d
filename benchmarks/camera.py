"""Camera calibration: error against run time of each target, and what it does to gamma and l_e.

1. **Targets** (rendered through known lenses, :func:`pileimg.targets.render_chessboard`;
   1560 x 720 px at 40 px/cm, tilted 0.5 degrees), per target and lens, over ``--seeds`` noise seeds:

   ``px_per_cm_err_pct``   mean |px/cm error| along x (%), truth 40;
   ``stated_pct``          the stated relative 1-sigma (%);
   ``err_over_stated``     their ratio (about 1 or less: the stated uncertainty is honest);
   ``undistort_rms_px``    RMS over the image of (calibrated - true) undistorted positions (px);
   ``undistort_max_px``    its largest value (px; the image's corners, outside the board);
   ``ms``                  time of :func:`pileimg.camera.calibrate_chessboard` (one call).

2. **Video** (``--video``): a dry heap through k1 = -0.06 (10 px at the corners), 16 frames,
   through ``calibrate``, ``init`` and ``analyze``: the relative errors of gamma and l_e
   without lens correction, with a small board (17 x 7 corners of 1.8 cm) and with a board
   filling the view (35 x 14 of 1 cm), and without a lens at all; with the run time of each.

Run ``python benchmarks/camera.py [--seeds N] [--video]``.
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pileimg.camera import calibrate_chessboard, distortion_field
from pileimg.synthetic import HeapScene, write_scene
from pileimg.targets import Lens, render_chessboard

SIZE = (1560, 720)
TARGETS = {"17x7 of 1.8 cm": ((17, 7), 1.8), "35x14 of 1.0 cm": ((35, 14), 1.0)}
LENSES = {"k1 -0.06 (10 px)": Lens(k1=-0.06, focal_px=2000.0),
          "k1 -0.03, k2 -0.08": Lens(k1=-0.03, k2=-0.08, focal_px=1300.0),
          "k1 +0.03 (pincushion)": Lens(k1=0.03, focal_px=1500.0)}


def targets(seeds: int) -> pd.DataFrame:
    rows = []
    for lname, lens in LENSES.items():
        for tname, (pattern, square) in TARGETS.items():
            errs, stated, rms, mx, ms = [], [], [], [], []
            for seed in range(seeds):
                img = render_chessboard(SIZE, pattern, square, px_per_cm=40.0, tilt_deg=0.5, lens=lens, seed=seed)
                t0 = time.perf_counter()
                cam = calibrate_chessboard(img, pattern, square)
                ms.append(1e3 * (time.perf_counter() - t0))
                errs.append(abs(cam.px_per_cm_x / 40.0 - 1))
                stated.append(cam.px_per_cm_x_stderr / cam.px_per_cm_x)
                pts, est = distortion_field(cam)
                d = np.hypot(*(est - lens.undistort_points(pts, SIZE)).T)
                rms.append(float(np.sqrt(np.mean(d**2))))
                mx.append(float(d.max()))
            rows.append({"lens": lname, "target": tname, "px_per_cm_err_pct": 100 * np.mean(errs),
                         "stated_pct": 100 * np.mean(stated), "err_over_stated": np.mean(errs) / np.mean(stated),
                         "undistort_rms_px": np.mean(rms), "undistort_max_px": np.mean(mx), "ms": np.median(ms)})
    return pd.DataFrame(rows)


def video() -> pd.DataFrame:
    from pileimg.cli import main
    from pileimg.io.frames import write_frames

    lens = Lens(k1=-0.06, focal_px=2000.0)
    heap = HeapScene(h_m_cm=15.6, width=1560, height=720, apex_x_px=780.0, base_y_px=690.5, grain_size_cm=0.05,
                     texture_contrast=0.35, illumination_gradient=(0.15, 0.05), noise_sigma=2.0, blur_sigma_px=0.7,
                     cell_x_px=(20.0, 1540.0))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in ("no lens", "lens, not corrected", "lens, 17x7 board", "lens, 35x14 board"):
            d = Path(tmp) / case.replace(" ", "_").replace(",", "")
            d.mkdir()
            write_scene(heap, [0.9 * k for k in range(16)], d, seed=5, video_name="heap.avi",
                        lens=None if case == "no lens" else lens)
            t0 = time.perf_counter()
            if "board" in case:
                pattern, square = TARGETS["17x7 of 1.8 cm" if "17x7" in case else "35x14 of 1.0 cm"]
                write_frames([render_chessboard(SIZE, pattern, square, px_per_cm=40.0, tilt_deg=-0.3, lens=lens,
                                                seed=11)], d, "board.png")
                main(["calibrate", str(d / "board.png"), "--chessboard", f"{pattern[0]}x{pattern[1]}", "--square-cm",
                      str(square), "--out", str(d / "camera.toml"), "-q"])
                main(["init", str(d / "heap.avi"), "--camera", str(d / "camera.toml"), "--out", str(d / "scene.toml"),
                      "-q"])
            else:
                main(["init", str(d / "heap.avi"), "--px-per-cm", "40", "--out", str(d / "scene.toml"), "-q"])
            text = (d / "scene.toml").read_text().replace("# grain_size_cm = 0.05", "grain_size_cm = 0.05")
            (d / "scene.toml").write_text(text)
            main(["analyze", str(d / "heap.avi"), "--scene", str(d / "scene.toml"), "--out", str(d / "run"), "-q"])
            fit = json.loads((d / "run" / "fit.json").read_text())["params"]
            rows.append({"case": case, "gamma_err_pct": 100 * (fit["gamma"]["value"] / 0.98 - 1),
                         "gamma_stderr_pct": 100 * fit["gamma"]["stderr"] / 0.98,
                         "l_e_err_pct": 100 * (fit["l_e"]["value"] / 0.15 - 1),
                         "l_e_stderr_pct": 100 * fit["l_e"]["stderr"] / 0.15, "s": time.perf_counter() - t0})
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="noise seeds per target and lens (default 3)")
    parser.add_argument("--video", action="store_true", help="also run the lens video through calibrate/init/analyze")
    args = parser.parse_args()
    with pd.option_context("display.width", 200, "display.max_columns", 20, "display.precision", 4):
        print("Targets (1560 x 720 px, 40 px/cm):")
        print(targets(args.seeds).to_string(index=False))
        if args.video:
            print("\nLens video through calibrate, init and analyze (16 frames):")
            print(video().to_string(index=False))


if __name__ == "__main__":
    main()
