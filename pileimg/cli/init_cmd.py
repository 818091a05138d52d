"""``pileimg init``: a draft scene file, and a preview image, from the frames themselves."""

from __future__ import annotations

import argparse
from pathlib import Path

from pileimg.cli import add_common, out_path
from pileimg.errors import InputError

__all__ = ["register"]

_EXAMPLES = """Writes SCENE (every detected value commented with how it was found) and a preview PNG beside
it (SCENE's name + _preview.png): the frame with the plate, the region of interest, the cell
walls and the detected surface drawn on it. Check it, fill in the grain size, then analyze.

examples:
  pileimg init heap.avi --camera camera.toml --out scene.toml
  pileimg init heap.avi --px-per-cm 40 --out scene.toml
  pileimg analyze heap.avi --scene scene.toml --out run1
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``init`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser("init", help="draft a scene file from a video or stills", epilog=_EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Detect the heap's brightness, the plate's row and tilt, a region of interest "
                                   "inside the cell walls, interlacing, field order and frame rate, and write a "
                                   "draft scene file with a preview image.")
    p.add_argument("input", type=Path, metavar="INPUT", help="video, image, image folder or multi-page TIFF")
    p.add_argument("--out", type=out_path, required=True, help="scene file to write (TOML)")
    scale = p.add_mutually_exclusive_group(required=True)
    scale.add_argument("--camera", type=Path, metavar="CAMERA", help="camera file from 'pileimg calibrate'")
    scale.add_argument("--px-per-cm", type=float, metavar="V", help="the scale (px/cm, square pixels)")
    p.add_argument("--preview", type=out_path, default=None, metavar="PNG",
                   help="preview image to write (default: beside --out, named SCENE_preview.png)")
    p.add_argument("--force", action="store_true", help="replace an existing scene file")
    add_common(p)
    p.set_defaults(func=_init)


def _init(args: argparse.Namespace) -> int:
    from pileimg import plots
    from pileimg.draft import draft_scene
    from pileimg.io.atomic import write_bytes_atomic, write_text_atomic
    from pileimg.io.outdir import check_out_file

    if not args.input.exists():
        raise InputError(f"{args.input}: no such file or directory")
    if args.out.exists() and not args.force:
        raise InputError(f"--out {args.out} exists (a hand-edited scene?); choose another name or add --force")
    check_out_file(args.out, option="--out")
    preview = args.preview or args.out.with_name(args.out.stem + "_preview.png")
    check_out_file(preview, option="--preview")
    if args.camera is not None and not args.camera.is_file():
        raise InputError(f"--camera {args.camera}: no such file (write it with 'pileimg calibrate')")
    draft = draft_scene(args.input, out_dir=args.out.resolve().parent, camera=args.camera, px_per_cm=args.px_per_cm)
    write_text_atomic(args.out, draft.to_toml())
    ax = plots.plot_scene_preview(draft.image, base=draft.calibration.base, roi=draft.scene.scene.roi,
                                  walls=draft.walls, surface=draft.surface, title=f"pileimg init: {args.input.name}")
    write_bytes_atomic(preview, plots.figure_png(ax))
    print(f"{args.out} ({draft.summary_line()}); preview {preview}")
    return 0
