"""``pileimg calibrate``: px/cm, lens distortion and tilt from a chessboard (or ruler) photo, to camera.toml."""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

from pileimg.cli import add_common, out_path
from pileimg.errors import InputError

__all__ = ["register"]

log = logging.getLogger(__name__)

_EXAMPLES = """The target lies in the cell's plane: a chessboard held against the glass, or a ruler along
the plate, photographed with the camera, lens and zoom of the videos (same resolution).
A scene then names the file: camera = "camera.toml" (relative to the scene file).

examples:
  pileimg calibrate board.png --chessboard 17x7 --square-cm 1.8 --out camera.toml
  pileimg calibrate board.jpg --chessboard 9x6 --square-cm 2.5 --square-cm-uncertainty 0.005 --out camera.toml
  pileimg calibrate ruler.png --ruler 112,655,1448,652 --distance-cm 33.4 --out camera.toml

It prints one line: px/cm along x and y with their uncertainty (from the corners' residuals
and the square size's uncertainty), the largest lens distortion in px and the target's tilt.
"""


def _pattern(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS inner corners, e.g. 9x6, got {text!r}") from None
    if cols < 3 or rows < 3:
        raise argparse.ArgumentTypeError(f"a chessboard needs at least 3x3 inner corners, got {text!r}")
    return cols, rows


def _points(text: str) -> tuple[tuple[float, float], tuple[float, float]]:
    try:
        x1, y1, x2, y2 = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X1,Y1,X2,Y2 in px, got {text!r}") from None
    return (x1, y1), (x2, y2)


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``calibrate`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser("calibrate", help="px/cm and lens distortion from a chessboard or ruler photo",
                       epilog=_EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Measure px/cm along x and y (with uncertainty), the lens distortion and the "
                                   "target's tilt from one photo, and write them to a camera file.")
    p.add_argument("image", type=Path, metavar="IMAGE", help="photo of the target (PNG, JPEG, TIFF, or a video's first frame)")
    target = p.add_mutually_exclusive_group(required=True)
    target.add_argument("--chessboard", type=_pattern, metavar="COLSxROWS",
                        help="inner corners of the chessboard (one less than its squares along each side)")
    target.add_argument("--ruler", type=_points, metavar="X1,Y1,X2,Y2",
                        help="two marks of a ruler along the plate (px: column,row), --distance-cm apart")
    p.add_argument("--square-cm", type=float, metavar="S", help="side of a chessboard square (cm)")
    p.add_argument("--square-cm-uncertainty", type=float, default=0.0, metavar="U",
                   help="standard uncertainty of the square's side (cm, default 0)")
    p.add_argument("--tangential", action="store_true",
                   help="also fit the tangential distortion p1, p2 (by default fixed at 0: one view of a plane "
                        "hardly tells them from a slight perspective)")
    p.add_argument("--distance-cm", type=float, metavar="D", help="the ruler marks' distance (cm)")
    p.add_argument("--point-uncertainty-px", type=float, default=0.5, metavar="P",
                   help="standard uncertainty of each ruler mark along the ruler (px, default 0.5)")
    p.add_argument("--out", type=out_path, required=True, help="camera file to write (TOML)")
    add_common(p)
    p.set_defaults(func=_calibrate)


def _calibrate(args: argparse.Namespace) -> int:
    from pileimg.camera import PERSPECTIVE_LIMIT_PX, calibrate_chessboard, calibrate_ruler
    from pileimg.io.camera import write_camera
    from pileimg.io.frames import read_frames
    from pileimg.io.outdir import check_out_file

    check_out_file(args.out, option="--out")
    if not args.image.exists():
        raise InputError(f"{args.image}: no such file")
    frame = next(iter(read_frames(args.image, gray=True)), None)
    if frame is None:
        raise InputError(f"{args.image}: no image in it")
    image = frame.image
    name = args.image.name
    if args.chessboard is not None:
        if args.square_cm is None:
            raise InputError("--chessboard needs --square-cm (the side of a square, cm)")
        if args.distance_cm is not None:
            raise InputError("--distance-cm is for --ruler; a chessboard takes --square-cm")
        cam = calibrate_chessboard(image, args.chessboard, args.square_cm,
                                   square_cm_uncertainty=args.square_cm_uncertainty, tangential=args.tangential,
                                   source=name)
        how = (f"--chessboard {args.chessboard[0]}x{args.chessboard[1]} --square-cm {args.square_cm:g}"
               + (f" --square-cm-uncertainty {args.square_cm_uncertainty:g}" if args.square_cm_uncertainty else "")
               + (" --tangential" if args.tangential else ""))
    else:
        if args.distance_cm is None:
            raise InputError("--ruler needs --distance-cm (the marks' distance, cm)")
        if args.square_cm is not None:
            raise InputError("--square-cm is for --chessboard; a ruler takes --distance-cm")
        if not (math.isfinite(args.point_uncertainty_px) and args.point_uncertainty_px >= 0):
            raise InputError(f"--point-uncertainty-px must be >= 0, got {args.point_uncertainty_px}")
        (p1, p2) = args.ruler
        cam = calibrate_ruler((image.shape[1], image.shape[0]), p1, p2, args.distance_cm,
                              point_uncertainty_px=args.point_uncertainty_px, source=name)
        how = f"--ruler {','.join(f'{v:g}' for v in (*p1, *p2))} --distance-cm {args.distance_cm:g}"
    if cam.method == "chessboard" and cam.residual_rms_px > PERSPECTIVE_LIMIT_PX:
        log.warning("the undistorted corners lie %.2f px (RMS) off a uniform scale: the board was not parallel to the "
                    "image (perspective), so px/cm changes across the image; hold it flat against the glass",
                    cam.residual_rms_px)
    if cam.method == "chessboard" and cam.coverage < 0.3:
        log.warning("the board spans only %.0f %% of the image: the lens distortion outside it is extrapolated; a "
                    "board filling the view measures it better", 100 * cam.coverage)
    from pileimg import __version__

    write_camera(args.out, cam, header=[f"written by: pileimg calibrate {name} {how} (pileimg {__version__})"])
    print(f"{cam.summary_line()} -> {args.out}")
    return 0
