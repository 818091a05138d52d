"""Many inputs at once: ``pileimg profiles|analyze A B C --jobs N``.

Each input goes to its own sub-directory of the output; inputs run in parallel
through joblib (worker processes, or a Dask cluster). A failing input does not
stop the others: its error comes back in its result row.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import shutil
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import joblib

from pileimg._parallel import BACKENDS, cap_jobs, loky_backend
from pileimg.checks import POSITIVE, WORKERS
from pileimg.errors import InputError, NotFoundError, PileimgError
from pileimg.extraction import ExtractOptions
from pileimg.fit.rounding import closing_line
from pileimg.io.frames import FrameReader, FrameSelection
from pileimg.progress import Progress
from pileimg.provenance import RunRecord
from pileimg.runs.analyze import run_analyze
from pileimg.runs.profiles import run_profiles
from pileimg.scene import load_scene
from pileimg.surface import extract_surface

__all__ = ["InputResult", "process_input", "run_batch", "unique_out_dirs", "resolve_frames", "preflight",
           "brightness_hint", "discard_failed"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class InputResult:
    """What became of one input of a batch (:func:`process_input`).

    Attributes
    ----------
    input, out : str
        The input and its output directory.
    ok : bool
        Whether it gave profiles (and, for ``analyze``, a fit).
    error : str or None
        The one-line error when it failed.
    frames, analysed, skipped, touching_roi_edge : int
        Frames (fields) selected, giving profiles, skipped, with the heap at the roi's edge.
    truncated : bool
        The video ended early (damaged).
    last_good_index : int or None
        The last decoded frame of a truncated video.
    gamma, l_e : float or None
        ``analyze``: the fitted gamma and l_e (cm).
    closing : str or None
        ``analyze``: the fit's one-line summary (:func:`pileimg.fit.rounding.closing_line`).
    """

    input: str
    out: str
    ok: bool
    error: str | None = None
    frames: int = 0
    analysed: int = 0
    skipped: int = 0
    touching_roi_edge: int = 0
    truncated: bool = False
    last_good_index: int | None = None
    gamma: float | None = None
    l_e: float | None = None
    closing: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the batch ``run.json``'s ``results``).

        Returns
        -------
        dict
            The fields by name; a failed input's counts are left out.
        """
        d = dataclasses.asdict(self)
        if not self.ok:
            return {k: d[k] for k in ("input", "out", "ok", "error")}
        return {k: v for k, v in d.items() if k != "error" and (v is not None or k == "last_good_index")}


def resolve_frames(source: str | os.PathLike[str], start: int, stop: int | None, step: int) -> FrameSelection:
    """Resolve negative START/STOP (counted from the end, as a Python slice) against the input's frame count.

    Parameters
    ----------
    source : str or os.PathLike
        The input.
    start : int
        First frame; negative: counted from the end.
    stop : int or None
        End of the selection (exclusive); negative: counted from the end; None: to the end.
    step : int
        Frames between two selected frames.

    Returns
    -------
    FrameSelection
        The selection with non-negative indices (unchanged when they were non-negative already).

    Raises
    ------
    InputError
        Negative indices on an input whose frame count is unknown, or an empty selection.
    """
    if start >= 0 and (stop is None or stop >= 0):
        return FrameSelection(start, stop, step)

    n = FrameReader(source).expected_count
    if n is None:
        raise InputError(f"{source}: a frame selection with negative indices needs the frame count, which this input "
                         "does not announce; give non-negative indices")
    r0, r1, _ = slice(start, stop, step).indices(n)
    if r1 <= r0:
        raise InputError(f"{source}: the frame selection {start}:{'' if stop is None else stop}:{step} selects no frame of {n}")
    return FrameSelection(r0, r1, step)


def preflight(source: str | os.PathLike[str], scene: Any, frames: FrameSelection) -> None:
    """Check the scene against the first selected frame, before any work.

    Errors: a region of interest, base line or background image that does not fit the frame.
    Warnings: a region of interest clipped to the frame.

    Parameters
    ----------
    source : str or os.PathLike
        The input.
    scene : Scene
        Its scene.
    frames : FrameSelection
        The frames selected (the first is read).

    Raises
    ------
    InputError
        Naming the setting and the frame size.
    """

    reader = FrameReader(source, start=frames.start, stop=frames.start + 1, gray=True)
    first = next(iter(reader), None)
    if first is None:
        raise InputError(f"{source}: no frame at index {frames.start} (the frame selection selects none)")
    h, w = first.image.shape[:2]
    sc = scene.scene
    if sc.roi is not None:
        x0, y0, x1, y1 = sc.roi
        if x0 >= w or y0 >= h:
            raise InputError(f"scene roi = {list(sc.roi)} lies outside the {w}x{h} px frames of {source}")
        if x1 > w or y1 > h:
            log.warning("scene roi = %s extends beyond the %dx%d px frames of %s: clipped to %s", list(sc.roi), w, h,
                        source, [x0, y0, min(x1, w), min(y1, h)])
    if sc.base_y_px is not None and not sc.base_y_px < h:
        raise InputError(f"scene base_y_px = {sc.base_y_px} is below the {h} px tall frames of {source}")
    if sc.roi is not None and sc.base_y_px is not None and not sc.roi[1] <= sc.base_y_px <= sc.roi[3]:
        log.warning("scene base_y_px = %s lies outside the roi rows %d..%d", sc.base_y_px, sc.roi[1], sc.roi[3])
    bg_path = scene.background_path
    if bg_path is not None and bg_path.is_file():
        bg = next(iter(FrameReader(bg_path, gray=True))).image
        if bg.shape[:2] != (h, w):
            raise InputError(f"background image {bg_path} is {bg.shape[1]}x{bg.shape[0]} px but the frames of "
                             f"{source} are {w}x{h} px")


def brightness_hint(source: str | os.PathLike[str], scene: Any, options: Any,
                    frames: FrameSelection | None = None) -> str:
    """A hint for "no heap found": whether the first frame shows a heap edge across it with the brightness swapped.

    Parameters
    ----------
    source : str or os.PathLike
        The input.
    scene : Scene
        Its scene (brightness, region of interest, grain size).
    options : ExtractOptions
        The sub-pixel method.
    frames : FrameSelection, optional
        The frames selected (the first is read; default: frame 0).

    Returns
    -------
    str
        ``"; the heap is found with heap_brightness = ..."`` to append to the message, or ``""``.
    """

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # a hint: the fitters' complaints about an empty frame don't matter
            start = frames.start if frames is not None else 0
            first = next(iter(FrameReader(source, start=start, stop=start + 1, gray=True)))
            img = first.image
            roi = scene.scene.roi
            if roi is not None:
                roi = (roi[0], roi[1], min(roi[2], img.shape[1]), min(roi[3], img.shape[0]))

            def edges(brighter: bool) -> int:
                try:
                    surf = extract_surface(img, heap_brighter=brighter, method=options.method, roi=roi,
                                           grain_px=scene.grain_px)
                except PileimgError:
                    return 0
                return int(surf.valid.sum())

            width = img.shape[1] if roi is None else roi[2] - roi[0]
            n_now, n_swapped = edges(scene.heap_is_brighter), edges(not scene.heap_is_brighter)
    except Exception:  # noqa: BLE001 - no hint rather than a new error
        return ""
    if not (n_swapped >= max(10, width // 2) and n_swapped > n_now):
        return ""
    now = scene.scene.heap_brightness
    other = "darker" if now == "brighter" else "brighter"
    return (f"; the heap is found with heap_brightness = \"{other}\" (the scene says \"{now}\"): "
            "is it swapped?")


def process_input(
    source: str | os.PathLike[str],
    scene_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    command: str = "profiles",
    options: ExtractOptions | Mapping[str, Any] | None = None,
    frames: tuple[int, int | None, int] | None = None,
    model: str = "auto",
    bin_width: float | None = None,
    resume: bool = False,
    progress: Progress | None = None,
    log_level: int | None = None,
    checkpoint_every: int | None = None,
    check_first: bool = True,
    workers: int | None = None,
) -> InputResult:
    """Run ``profiles`` or ``analyze`` on one input; errors come back as data (``ok=False``).

    Parameters
    ----------
    source : path
        Video, image, image directory or multi-page TIFF.
    scene_path : path
        The scene TOML.
    out_dir : path
        Output directory of this input.
    command : {"profiles", "analyze"}
        The run made of the input.
    options : ExtractOptions or mapping, optional
        The extraction's options, or their fields.
    frames : (start, stop, step), optional
        The frames read, like a Python slice (negative START/STOP count from the end:
        :func:`resolve_frames`); default all.
    model : {"auto", "dry", "wet"}
        For ``analyze``: the tail model.
    bin_width : float, optional
        For ``analyze``: the bin width of δ(h) (cm).
    resume : bool
        Continue from ``out_dir/.partial``.
    progress : callable, optional
        ``progress(stage, done, total)`` (:mod:`pileimg.progress`) of the run's stages.
    log_level : int, optional
        Level of the ``pileimg`` logger in a worker process.
    checkpoint_every : int, optional
        Frames per checkpoint (default: about every 30 s).
    check_first : bool
        Check scene and options against the first frame before the work (:func:`preflight`).
    workers : int, optional
        Processes extracting chunks of the input's frames (default: one per core for a long input).

    Returns
    -------
    InputResult
        ``ok`` and either ``error`` or the frame counts (and, for ``analyze``, ``gamma``, ``l_e``, ``closing``).
    """

    if log_level is not None:
        logging.getLogger("pileimg").setLevel(log_level)
    source, out = str(source), str(out_dir)
    opts = None
    scene = None
    sel = None
    try:
        if command not in ("profiles", "analyze"):
            raise InputError(f"command must be 'profiles' or 'analyze', got {command!r}")
        if bin_width is not None:
            POSITIVE.check(bin_width, "bin_width")
        scene = load_scene(scene_path)
        start, stop, step = frames if frames is not None else (0, None, 1)
        sel = resolve_frames(source, start, stop, step)
        opts = options if isinstance(options, ExtractOptions) else ExtractOptions(**dict(options or {}))
        if check_first:
            preflight(source, scene, sel)
        res = _run_one(command, source, scene, out, opts, sel, model=model, bin_width=bin_width, progress=progress,
                       resume=resume, checkpoint_every=checkpoint_every, workers=workers)
    except PileimgError as exc:
        msg = str(exc)
        if isinstance(exc, NotFoundError) and scene is not None and opts is not None:
            msg += brightness_hint(source, scene, opts, sel)
        return InputResult(input=source, out=out, ok=False, error=msg)
    return dataclasses.replace(res, input=source, out=out)


def _run_one(command: str, source: str, scene: Any, out: str, opts: ExtractOptions, sel: FrameSelection, *,
             model: str, bin_width: float | None, progress: Progress | None, resume: bool,
             checkpoint_every: int | None, workers: int | None) -> InputResult:
    """One ``profiles`` or ``analyze`` run: its counts and, for ``analyze``, the fit's gamma, l_e and closing line."""

    ck: dict[str, Any] = {} if checkpoint_every is None else {"checkpoint_every": checkpoint_every}
    fit = None
    if command != "analyze":
        pr = run_profiles(source, scene, out, options=opts, frames=sel, progress=progress, resume=resume,
                          workers=workers, **ck)
    else:
        res = run_analyze(source, scene, out, options=opts, frames=sel, model=model, bin_width=bin_width,
                          progress=progress, resume=resume, workers=workers, **ck)
        pr, fit = res.profiles_run, res.fit
    return InputResult(
        input=source, out=out, ok=True, frames=pr.n_frames, analysed=pr.n_ok, skipped=pr.n_skipped,
        touching_roi_edge=pr.n_touching, truncated=pr.truncated, last_good_index=pr.last_good_index,
        gamma=None if fit is None else float(fit.params["gamma"].value),
        l_e=None if fit is None else float(fit.params["l_e"].value),
        closing=None if fit is None else closing_line(fit))


def unique_out_dirs(inputs: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str]) -> list[Path]:
    """One sub-directory of *out_dir* per input, named by its stem and made unique.

    Parameters
    ----------
    inputs : sequence of path
        The inputs.
    out_dir : str or os.PathLike
        The batch directory.

    Returns
    -------
    list of pathlib.Path
        ``out_dir/<stem>``, with ``_2``, ``_3``, ... appended to repeated stems.
    """
    outs, seen = [], set()
    for src in inputs:
        stem = Path(src).stem or Path(src).name
        cand, k = stem, 1
        while cand in seen:
            k += 1
            cand = f"{stem}_{k}"
        seen.add(cand)
        outs.append(Path(out_dir) / cand)
    return outs


def _dispatch(jobs_in: list[tuple[Any, Path]], scene_path: Any, kw: dict[str, Any], *, jobs: int, backend: str,
              client: Any, on_result: Callable[[InputResult], None] | None) -> list[InputResult]:
    """:func:`process_input` on each ``(input, out)``, in this process or through joblib; results in input order."""
    results: list[InputResult] = []

    def collect(stream: Any) -> None:
        for r in stream:
            results.append(r)
            if on_result is not None:
                on_result(r)

    if jobs == 1 or backend == "sequential":
        collect(process_input(s, scene_path, o, **kw) for s, o in jobs_in)
    else:
        tasks = [joblib.delayed(process_input)(s, scene_path, o, **kw) for s, o in jobs_in]
        if backend == "dask":
            with joblib.parallel_config(backend="dask", client=client):
                collect(joblib.Parallel(n_jobs=jobs, return_as="generator")(tasks))
        else:  # workers that exit with a killed parent
            collect(joblib.Parallel(n_jobs=jobs, backend=loky_backend(), return_as="generator")(tasks))
    return results


def run_batch(
    inputs: Sequence[str | os.PathLike[str]],
    scene_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    command: str = "profiles",
    options: ExtractOptions | Mapping[str, Any] | None = None,
    frames: tuple[int, int | None, int] | None = None,
    model: str = "auto",
    bin_width: float | None = None,
    jobs: int = 1,
    backend: str = "loky",
    client: Any = None,
    resume: bool = False,
    checkpoint_every: int | None = None,
    on_result: Callable[[InputResult], None] | None = None,
    workers: int | None = None,
) -> list[InputResult]:
    """Process several inputs into ``out_dir/<name>/`` and write a batch ``run.json``.

    Parameters
    ----------
    inputs : sequence of path
        The inputs.
    scene_path : path
        The scene TOML (one for all inputs).
    out_dir : path
        The batch directory: one sub-directory per input (:func:`unique_out_dirs`) and the batch ``run.json``.
    command : {"profiles", "analyze"}
        The run made of each input.
    options : ExtractOptions or mapping, optional
        The extraction's options, or their fields.
    frames : (start, stop, step), optional
        The frames read of each input (:func:`resolve_frames`); default all.
    model : {"auto", "dry", "wet"}
        For ``analyze``: the tail model.
    bin_width : float, optional
        For ``analyze``: the bin width of δ(h) (cm).
    jobs : int
        Parallel workers (1: in this process); capped at the number of inputs and of cores.
        With one job, each input's frames are extracted by one process per core; with several,
        each input in one process.
    backend : {"sequential", "loky", "dask"}
        joblib backend; ``"dask"`` needs *client* (see ``pileimg._parallel.dask_cluster``).
    client : dask.distributed.Client, optional
        The client of the ``"dask"`` backend.
    resume : bool
        Continue each input's interrupted run from its checkpoint.
    checkpoint_every : int, optional
        Frames per checkpoint (default: about every 30 s).
    on_result : callable, optional
        Called with each input's result as it arrives.
    workers : int, optional
        Processes extracting chunks of each input's frames (default: one per core with one job,
        else 1).

    Returns
    -------
    list of InputResult
        One result per input, in input order.
    """

    jobs, note = cap_jobs(WORKERS.check(jobs, "jobs"), len(inputs))
    if note:
        log.info("jobs: %s", note)
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "dask" and client is None:
        raise InputError("the dask backend needs a dask.distributed client")
    outs = unique_out_dirs(inputs, out_dir)
    level = logging.getLogger("pileimg").level
    fields = dataclasses.asdict(options) if isinstance(options, ExtractOptions) else dict(options or {})
    record = RunRecord(command=command, parameters={"inputs": [str(s) for s in inputs], "scene_file": str(scene_path),
                                                    **fields,
                                                    "frames": None if frames is None else list(frames),
                                                    "model": model, "bin_width": bin_width,
                                                    "jobs": jobs, "backend": backend})
    if workers is None and not (jobs == 1 or backend == "sequential"):
        workers = 1  # the inputs take the cores already
    kw: dict[str, Any] = dict(command=command, options=options, frames=frames, model=model, bin_width=bin_width,
                              resume=resume, log_level=level, checkpoint_every=checkpoint_every, workers=workers)
    with record.timer.stage("batch"):
        results = _dispatch([(s, o) for s, o in zip(inputs, outs)], scene_path, kw, jobs=jobs, backend=backend,
                            client=client, on_result=on_result)
    record.ran("batch", f"{len(outs)} inputs, {jobs} job(s), {backend} backend")
    # sub-directory names, not paths: the directory may be staged and moved (pileimg.io.outdir)
    record.extra["results"] = [{**r.to_dict(), "out": Path(r.out).name} for r in results]
    record.write(out_dir)
    return results


def discard_failed(results: Sequence[InputResult], inputs: Sequence[str | os.PathLike[str]], stage: Any) -> None:
    """Remove the staged sub-directories of the inputs that failed, keeping their earlier outputs.

    Parameters
    ----------
    results : sequence of InputResult
        :func:`run_batch`'s results, in input order (``ok`` says whether each succeeded).
    inputs : sequence of path
        The inputs, in the same order (their sub-directory names come from :func:`unique_out_dirs`).
    stage : Stage
        The staged output directory (``pileimg.io.outdir.staged_output``): a failed input's
        name goes into its ``keep`` set, so that what an earlier run wrote there stays.
    """
    for r, sub in zip(results, unique_out_dirs(inputs, stage.path)):
        if not r.ok:  # its earlier outputs (if any) stay; nothing of this failed run
            stage.keep.add(sub.name)
            shutil.rmtree(sub, ignore_errors=True)
