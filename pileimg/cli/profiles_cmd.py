"""``pileimg profiles``: lab frames to surface profiles; the options and run it shares with ``pileimg analyze``."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path
from typing import Any

from pileimg.cli import add_common, add_output_policy, out_path
from pileimg.cli._progress import dask_client, progress_bar, stage_bars
from pileimg.checks import COUNT, WORKERS
from pileimg.choices import DEFAULT_METHOD, SUBPIXEL_METHODS
from pileimg.errors import InputError

__all__ = ["register", "add_extraction_parser", "run_extraction", "parse_frames"]

log = logging.getLogger(__name__)


_PROFILES_EPILOG = """\
outputs (in DIR, or DIR/<input name>/ for several inputs):
  surface.csv    frame, column, y_px, valid: the raw surface per column (frame rows, px)
  profiles.csv   sample, time, side, h, x: x(h) per side in cm (time in frames)
  frames.csv     per frame: status (ok / skipped and why), apex, ROI-edge flag
  frame.png      the first analysed frame;  run.json: provenance, stages run and skipped

examples:
  pileimg profiles heap.avi --scene scene.toml --out run1
  pileimg profiles heap.avi --scene scene.toml --out run1 --frames 100:2000:10 --method erf
  pileimg profiles a.avi b.avi c.avi --scene scene.toml --out batch --jobs 3
  pileimg analyze *.avi --scene scene.toml --out batch --jobs 8 --backend dask --dask-scheduler tcp://10.0.0.5:8786
"""

def parse_frames(text: str | None) -> tuple[int, int | None, int]:
    """Parse ``START:STOP:STEP`` (parts optional, like a Python slice; ``N`` alone is frame N).

    START and STOP may be negative, counted from the end as in Python (``-5:`` is the last five
    frames); :func:`pileimg.runs.batch.resolve_frames` resolves them against the input's frame count.

    Parameters
    ----------
    text : str or None
        The ``--frames`` value; None or blank: every frame.

    Returns
    -------
    (start, stop, step)
        The selection; ``stop`` None: to the end.

    Raises
    ------
    InputError
        Not integers, ``STEP < 1``, or ``STOP < START`` (both non-negative).
    """
    if text is None or text.strip() == "":
        return 0, None, 1
    parts = text.split(":")
    try:
        if len(parts) == 1:
            n = int(parts[0])
            return n, (n + 1 if n != -1 else None), 1
        if len(parts) > 3:
            raise ValueError
        start = int(parts[0]) if parts[0].strip() else 0
        stop = int(parts[1]) if parts[1].strip() else None
        step = int(parts[2]) if len(parts) == 3 and parts[2].strip() else 1
    except ValueError:
        raise InputError(f"--frames {text!r}: expected START:STOP:STEP with integers, e.g. 0:1000:5") from None
    if step < 1:
        raise InputError(f"--frames {text!r}: need STEP >= 1")
    if start >= 0 and stop is not None and stop >= 0 and stop < start:
        raise InputError(f"--frames {text!r}: need START <= STOP")
    return start, stop, step


def add_extraction_parser(subparsers: Any, name: str, helptext: str, epilog: str) -> argparse.ArgumentParser:
    """A sub-command that extracts profiles (``profiles``, ``analyze``), with the options they share.

    The options are the inputs, scene, frames, sub-pixel method, jobs and resume; the command
    runs :func:`run_extraction`.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    name : str
        The command's name.
    helptext : str
        One line for ``pileimg --help`` (also the description, capitalised).
    epilog : str
        Outputs and examples, shown after the options.

    Returns
    -------
    argparse.ArgumentParser
        The command's parser, for its own options and :func:`pileimg.cli.add_common`.
    """
    p = subparsers.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:] + ".",
                              epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("inputs", nargs="+", metavar="INPUT",
                   help="video (avi, mp4, mkv, mpg, dv, ...), image, image directory or multi-page TIFF")
    p.add_argument("--scene", required=True, metavar="TOML", help="scene file ([scene] px_per_cm, heap_brightness, ...)")
    p.add_argument("--out", type=out_path, required=True, metavar="DIR", help="output directory (created)")
    p.add_argument("--frames", metavar="START:STOP:STEP", default=None,
                   help="frame selection by index, like a Python slice (default: all)")
    p.add_argument("--method", choices=SUBPIXEL_METHODS, default=DEFAULT_METHOD,
                   help=f"sub-pixel surface method (default: {DEFAULT_METHOD})")
    p.add_argument("--h-min-px", type=float, default=1.0, metavar="PX",
                   help="points less than this above the base are plate, not heap (default: 1)")
    p.add_argument("--jobs", type=WORKERS.parse, default=1, metavar="N",
                   help="inputs processed in parallel through joblib (-1 = all cores; default: 1)")
    p.add_argument("--workers", type=COUNT.parse, default=None, metavar="N",
                   help="processes extracting chunks of one input's frames (default: one per core for inputs "
                        "of more than a few dozen frames, when inputs run one at a time; 1: none)")
    p.add_argument("--backend", choices=("loky", "dask"), default="loky",
                   help="where parallel inputs run: joblib worker processes here, or a Dask cluster (default: loky)")
    p.add_argument("--dask-scheduler", default=None, metavar="ADDRESS",
                   help="scheduler address for --backend dask (default: a local cluster of --jobs workers)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from its checkpoint in DIR")
    p.add_argument("--checkpoint-every", type=COUNT.parse, default=None, metavar="N",
                   help="checkpoint every N frames (default: about every 30 s)")
    add_output_policy(p, resume=True)
    p.set_defaults(func=run_extraction, command_name=name)
    return p


def register(subparsers: Any) -> None:
    """Add the ``profiles`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = add_extraction_parser(subparsers, "profiles", "frames -> surface y(column) and profiles x(h) per side (cm)",
                              _PROFILES_EPILOG)
    add_common(p)


def run_extraction(args: argparse.Namespace) -> int:
    """Run ``profiles`` or ``analyze`` (``args.command_name``) on one input or a batch.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed command line.

    Returns
    -------
    int
        Exit status: 0, or 2 when some inputs of a batch failed.
    """
    from pileimg.runs.batch import discard_failed, process_input, run_batch
    from pileimg.io.outdir import staged_output
    from pileimg._parallel import cap_jobs
    from pileimg.extraction import ExtractOptions
    from pileimg.scene import load_scene

    name = args.command_name
    # every option checked before any work
    frames = parse_frames(args.frames)
    bin_width = getattr(args, "bin_width", None)  # --jobs, --workers, --checkpoint-every, --bin-width: checked by their types
    if args.resume and args.fresh:
        raise InputError("--resume and --fresh exclude each other")
    load_scene(args.scene)  # fail early, with one line, on a bad scene
    for src in args.inputs:
        if not Path(src).exists():
            raise InputError(f"{src}: no such file or directory")
    opts = ExtractOptions(method=args.method, h_min_px=args.h_min_px)  # checked here, once
    kw = dict(command=name, options=opts, frames=frames, model=getattr(args, "model", "auto"),
              bin_width=bin_width, resume=args.resume, checkpoint_every=args.checkpoint_every)
    staged = dict(command=name, force=args.force, resume=args.resume, fresh=args.fresh)
    if len(args.inputs) == 1:
        with (staged_output(args.out, **staged) as stage,
              stage_bars(args, prefix=f"{Path(args.inputs[0]).name}: ") as bars):
            r = process_input(args.inputs[0], args.scene, stage.path, progress=bars, workers=args.workers,
                              check_first=True, **kw)
            if not r.ok:
                raise InputError(str(r.error))
            r = dataclasses.replace(r, out=str(stage.shown(r.out)))
        _summary(r)
        return 0
    if args.workers is not None:
        kw["workers"] = args.workers
    jobs, note = cap_jobs(args.jobs, len(args.inputs))
    if note:
        log.warning("--jobs %d: %s", args.jobs, note)
    backend = "sequential" if jobs == 1 else args.backend
    with staged_output(args.out, **staged) as stage:
        with (progress_bar(args, total=len(args.inputs), desc=name, unit="input") as bar,
              dask_client(backend, args.dask_scheduler, n_workers=jobs) as client):
            results = run_batch(args.inputs, args.scene, stage.path, jobs=jobs, backend=backend, client=client,
                                on_result=(lambda r: bar.update(1)) if bar else None, **kw)
        failed = [r for r in results if not r.ok]
        for r in failed:
            print(f"pileimg {name}: error: {r.error}", file=sys.stderr)
        if len(failed) == len(results):
            raise InputError(f"none of the {len(results)} inputs gave profiles; {args.out} is left as it was")
        discard_failed(results, args.inputs, stage)
        results = [dataclasses.replace(r, out=str(stage.shown(r.out))) for r in results]
    for r in results:
        if r.ok:
            _summary(r)
    return 2 if any(not r.ok for r in results) else 0


def _summary(r: Any) -> None:
    msg = f"{r.input}: {r.analysed} of {r.frames} frame(s) analysed -> {r.out}"
    if r.skipped:
        msg += f" ({r.skipped} skipped, see frames.csv)"
    if r.truncated:
        msg += f" (truncated input: last good frame {r.last_good_index})"
    if r.touching_roi_edge:
        msg += f" ({r.touching_roi_edge} touch the ROI edge)"
    if r.closing is not None:
        msg += f"; {r.closing}"
    elif r.gamma is not None:
        msg += f"; gamma = {r.gamma:.4g}, l_e = {r.l_e:.4g} cm"
    print(msg)
