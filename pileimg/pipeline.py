"""From frames to profiles, and on to aligned, averaged and fitted tails: the scene decides the stages.

Stages and when they run (each one is logged at INFO and listed in ``run.json``
under ``stages_run`` / ``stages_skipped`` with the reason):

============  =====================================================================
stage         runs when
============  =====================================================================
deinterlace   the scene sets ``interlaced = true`` (each frame analysed as two fields)
background    the scene names a ``background`` image (subtracted from every frame)
roi           the scene gives a ``roi``
base          always: from ``base_y_px``, else detected once (background image, else the first frame
              with a heap on a visible plate); without a plate: skipped, surface only
profiles      skipped (with the reason) only when there is no base line: no heights without it
tilt          the base is measurably tilted (:func:`pileimg.geometry.BaseLine.measurably_tilted`)
side:left     ``sides`` lists it (default: right only)
side:right    ``sides`` lists it (default)
resume        ``--resume`` and a checkpoint of the same input, scene and options in ``DIR/.partial``
common-axis   ``analyze``: x measured from the median apex of all frames for the alignment
align         ``analyze`` and at least 2 frames
average       ``analyze`` (after the fit, which gives gamma and h_m)
fit           ``analyze``
============  =====================================================================

Frames are read one at a time (:class:`pileimg.io.frames.FrameReader`) and
results streamed to the output tables, so memory does not grow with the
length of the input (only the profile points kept for ``analyze`` do).  A
frame in which no heap is found is reported and skipped; a heap touching the
edge of the region of interest is flagged per frame.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import shutil
import time as _time
import warnings
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd

from pileimg.align import align_profiles
from pileimg.average import deviation_profile
from pileimg.errors import InputError
from pileimg.geometry import TILT_THRESHOLD_DEG, BaseLine, detect_base, find_apex, split_sides, to_base_frame
from pileimg.io.frames import Frame, FrameReader, write_frames
from pileimg.io.tables import CsvTableWriter, read_table, write_profiles, write_table
from pileimg.io.atomic import write_json_atomic
from pileimg.io.files import input_fingerprint
from pileimg.io.outdir import check_resumable
from pileimg.profiles import COLUMNS, ProfileTable
from pileimg.provenance import RunRecord
from pileimg.scene import Scene
from pileimg.surface import DEFAULT_METHOD, SUBPIXEL_METHODS, Surface, extract_surface, subtract_background

__all__ = [
    "ExtractOptions",
    "FrameResult",
    "ProfileExtractor",
    "ProfilesRun",
    "iter_frames",
    "run_profiles",
    "analyze_table",
    "run_analyze",
    "SURFACE_COLUMNS",
    "FRAME_COLUMNS",
]

log = logging.getLogger(__name__)

SURFACE_COLUMNS = ("frame", "column", "y_px", "valid")
FRAME_COLUMNS = ("frame", "field", "time", "status", "reason", "n_valid", "apex_u_cm", "h_apex_cm", "touches_edge")
_PARTS_DIR = ".partial"  # checkpoint parts of an unfinished run


@dataclass(frozen=True)
class ExtractOptions:
    """Options of the extraction that are not properties of the scene.

    Parameters
    ----------
    method : str
        Sub-pixel method (:data:`pileimg.surface.SUBPIXEL_METHODS`).
    h_min_px : float
        Surface points less than this above the base (px) are plate, not heap.
    apex_method : str
        ``"lines"`` or ``"max"`` (:func:`pileimg.geometry.find_apex`).
    tilt_threshold_deg : float
        Smallest tilt corrected (degrees), see :data:`pileimg.geometry.TILT_THRESHOLD_DEG`.
    start, stop, step : int
        Frame selection (``range(start, stop, step)`` over frame indices).
    """

    method: str = DEFAULT_METHOD
    h_min_px: float = 1.0
    apex_method: str = "lines"
    tilt_threshold_deg: float = TILT_THRESHOLD_DEG
    start: int = 0
    stop: int | None = None
    step: int = 1

    def __post_init__(self) -> None:
        if self.method not in SUBPIXEL_METHODS:
            raise InputError(f"unknown sub-pixel method {self.method!r}; choose one of {', '.join(SUBPIXEL_METHODS)}")
        if not (math.isfinite(self.h_min_px) and self.h_min_px >= 0):
            raise InputError(f"h_min_px must be >= 0, got {self.h_min_px!r}")
        if self.apex_method not in ("lines", "max"):
            raise InputError(f"apex method must be 'lines' or 'max', got {self.apex_method!r}")


@dataclass
class FrameResult:
    """What one frame (or field) gave.

    ``surface`` is in frame coordinates; ``profiles`` maps side -> (h, x) in cm.
    """

    frame: int
    field: int | None
    time: float
    status: str = "ok"
    reason: str = ""
    surface: Surface | None = None
    # dataclasses.field: the attribute ``field`` above shadows the name in this class body
    profiles: dict[str, tuple[np.ndarray, np.ndarray]] = dataclasses.field(default_factory=dict)
    apex_u_cm: float = float("nan")
    h_apex_cm: float = float("nan")
    image: np.ndarray | None = None

    def row(self) -> dict[str, Any]:
        """The frame's line of ``frames.csv``."""
        s = self.surface
        return {
            "frame": self.frame, "field": -1 if self.field is None else self.field, "time": self.time,
            "status": self.status, "reason": self.reason, "n_valid": 0 if s is None else s.n_valid,
            "apex_u_cm": self.apex_u_cm, "h_apex_cm": self.h_apex_cm,
            "touches_edge": bool(s is not None and s.touches_edge),
        }


def _field_roi(roi: tuple[int, int, int, int] | None, field_: int, shape: tuple[int, int]) -> tuple[int, int, int, int]:
    """ROI of a field (half-height rows ``r`` with ``2 r + field`` inside the frame ROI)."""
    h, w = shape
    x0, y0, x1, y1 = (0, 0, w, 2 * h) if roi is None else roi
    r0 = max(0, -(-(y0 - field_) // 2))
    r1 = min(h, -(-(y1 - field_) // 2))
    return x0, r0, min(x1, w), r1


class ProfileExtractor:
    """Per-input state of the extraction: scene, background, base line and tilt decision.

    Parameters
    ----------
    scene : Scene
    options : ExtractOptions
    record : RunRecord, optional
        Stages are recorded here (once per extractor).
    background : ndarray, optional
        Empty-cell image (grey), when the scene names one.
    """

    def __init__(self, scene: Scene, options: ExtractOptions, *, record: RunRecord | None = None,
                 background: np.ndarray | None = None) -> None:
        self.scene = scene
        self.options = options
        self.record = record
        self.background = background
        self.base: BaseLine | None = None
        self.correct_tilt = False
        self.pivot_column: float | None = None
        self._base_done = False
        self._no_base: str | None = None

    # --- stage bookkeeping -------------------------------------------------------------------
    def _ran(self, stage: str, why: str) -> None:
        log.info("stage %s: ran (%s)", stage, why)
        if self.record is not None:
            self.record.ran(stage, why)

    def _skipped(self, stage: str, why: str) -> None:
        log.info("stage %s: skipped (%s)", stage, why)
        if self.record is not None:
            self.record.skipped(stage, why)

    def record_static_stages(self) -> None:
        """Record the stages decided by the scene alone."""
        sc = self.scene.scene
        if sc.interlaced:
            self._ran("deinterlace", "scene sets interlaced = true: each frame analysed as its two fields")
        else:
            self._skipped("deinterlace", "scene does not set interlaced")
        if self.background is not None:
            self._ran("background", f"scene names background = {sc.background!r}: subtracted from every frame")
        else:
            self._skipped("background", "scene names no background image")
        if sc.roi is not None:
            self._ran("roi", f"scene gives roi = {list(sc.roi)}")
        else:
            self._skipped("roi", "scene gives no roi: whole frame")
        for side in ("left", "right"):
            if side in self.scene.sides:
                self._ran(f"side:{side}", f"sides = {list(self.scene.sides)}")
            else:
                self._skipped(f"side:{side}", f"sides = {list(self.scene.sides)} does not ask for it")

    def _set_base(self, base: BaseLine, why: str) -> None:
        self.base = base
        self._base_done = True
        self._ran("base", why)
        ppx, ppy = self.scene.px_per_cm_x, self.scene.px_per_cm_y
        tilt = base.tilt_deg(ppx, ppy)
        thr = self.options.tilt_threshold_deg
        if base.source == "scene":
            self.correct_tilt = False
            self._skipped("tilt", "base_y_px from the scene is a horizontal line")
        elif base.measurably_tilted(ppx, ppy, threshold_deg=thr):
            self.correct_tilt = True
            lo, hi = (math.degrees(math.atan(s * ppx / ppy)) for s in base.slope_ci)
            self._ran("tilt", f"base tilted by {tilt:.3f} deg (95% CI {lo:.3f}..{hi:.3f}) > {thr} deg: "
                              "surface points rotated")
        else:
            self.correct_tilt = False
            self._skipped("tilt", f"base tilt {tilt:.3f} deg not measurable (95% CI includes 0 or |tilt| <= {thr} deg)")

    def _base_rows(self, width: int) -> np.ndarray | float | None:
        if self.base is None:
            return None
        if self.base.slope == 0.0:
            return float(self.base.intercept_px)
        return np.asarray(self.base.y_at(np.arange(width)), dtype=float)

    def _extract(self, image: np.ndarray, field_: int | None, base_rows: np.ndarray | float | None) -> Surface:
        sc = self.scene
        img: np.ndarray = image
        heap_brighter = sc.heap_is_brighter
        if self.background is not None:
            bg = self.background if field_ is None else self.background[field_::2]
            img = subtract_background(image, bg, heap_brighter=heap_brighter)
            heap_brighter = True
        roi = sc.scene.roi
        base_f = base_rows
        if field_ is not None:
            roi = _field_roi(roi, field_, img.shape[:2])
            if base_rows is not None:
                base_f = (np.asarray(base_rows, dtype=float) - field_) / 2.0
        elif roi is not None:
            x0, y0, x1, y1 = roi
            roi = (x0, y0, min(x1, img.shape[1]), min(y1, img.shape[0]))
        surf = extract_surface(img, heap_brighter=heap_brighter, method=self.options.method, roi=roi,
                               base_y=base_f, grain_px=sc.grain_px)
        if field_ is not None:
            surf = Surface(y=2.0 * surf.y + field_, valid=surf.valid, columns=surf.columns, contrast=surf.contrast,
                           method=surf.method, touches_top=surf.touches_top, touches_left=surf.touches_left,
                           touches_right=surf.touches_right, noise=surf.noise)
        return surf

    def detect_base_from_background(self) -> None:
        """Detect the base in the empty-cell image (the plate is its only edge)."""
        if self.background is None or self._base_done or self.scene.scene.base_y_px is not None:
            return
        try:
            surf = self._extract_plain(self.background)
            base = detect_base(surf.columns, surf.y, surf.valid, require_heap=False)
        except InputError as exc:
            log.info("base not found in the background image (%s); trying the first frame", exc)
            return
        self._set_base(base, f"base_y_px absent: detected in the background image ({base.n_points} plate points, "
                             f"y = {base.intercept_px:.2f} + {base.slope:.5f} x px)")

    def _extract_plain(self, image: np.ndarray) -> Surface:
        sc = self.scene
        roi = sc.scene.roi
        if roi is not None:
            roi = (roi[0], roi[1], min(roi[2], image.shape[1]), min(roi[3], image.shape[0]))
        return extract_surface(image, heap_brighter=sc.heap_is_brighter, method=self.options.method, roi=roi,
                               grain_px=sc.grain_px)

    # --- per frame ---------------------------------------------------------------------------
    def process(self, frame: Frame) -> FrameResult:
        """Surface, base frame, apex and sides of one frame (or field).

        A frame without a heap gives ``status = "skipped"`` and the reason; it never raises for that.
        """
        f = frame.field
        t = float(frame.index) + (0.0 if f is None else 0.5 * f)
        res = FrameResult(frame=frame.index, field=f, time=t)
        img = frame.image
        width = img.shape[1]
        if not self._base_done:
            sb = self.scene.scene.base_y_px
            if sb is not None:
                self._set_base(BaseLine.horizontal(sb), f"base_y_px = {sb} from the scene")
        if self.background is not None:
            bg_shape = self.background.shape if f is None else self.background[f::2].shape
            if bg_shape != img.shape[:2]:
                raise InputError(f"background image is {bg_shape[1]}x{bg_shape[0]} px but the frames are "
                                 f"{img.shape[1]}x{img.shape[0]} px")
        if self._no_base is not None:
            # no base: the surface is still measured, heights are not (flagged, not guessed)
            try:
                res.surface = self._extract(img, f, None)
            except InputError as exc:
                res.status, res.reason = "skipped", str(exc)
            return res
        if not self._base_done:
            try:
                first = self._extract(img, f, None)
            except InputError as exc:
                res.status, res.reason = "skipped", str(exc)
                return res
            try:
                base = detect_base(first.columns, first.y, first.valid)
            except InputError as exc:
                if "no heap stands above" in str(exc):
                    # the empty cell before the pouring starts: try the next frame
                    res.status, res.reason = "skipped", f"no heap above a plate yet ({exc})"
                    return res
                self._no_base = str(exc)
                self._skipped("base", f"{exc}: surface only, no profiles")
                self._skipped("profiles", "no base line, so no heights")
                log.warning("%s: surface.csv is written, profiles are not", exc)
                res.surface = first
                return res
            if base.n_points < 60:
                log.warning("base detected from only %d bare-plate columns (residual %.2f px): heights may be "
                            "off by a fraction of a pixel; give base_y_px in the scene for accuracy",
                            base.n_points, base.residual_rms_px)
            self._set_base(base, f"base_y_px absent: detected on frame {frame.index} ({base.n_points} plate "
                                 f"points, y = {base.intercept_px:.2f} + {base.slope:.5f} x px)")
        try:
            surf = self._extract(img, f, self._base_rows(width))
        except InputError as exc:
            res.status, res.reason = "skipped", str(exc)
            return res
        res.surface = surf
        assert self.base is not None
        v = surf.valid
        if v.sum() < 10:
            res.status, res.reason = "skipped", f"only {int(v.sum())} valid surface columns"
            return res
        if self.pivot_column is None:
            self.pivot_column = float(np.mean(surf.columns))
        sc = self.scene
        u, h = to_base_frame(surf.columns[v], surf.y[v], base=self.base, px_per_cm_x=sc.px_per_cm_x,
                             px_per_cm_y=sc.px_per_cm_y, correct_tilt=self.correct_tilt,
                             pivot_column=self.pivot_column)
        h_min = self.options.h_min_px / sc.px_per_cm_y
        heap = h > h_min
        try:
            ua, ha = find_apex(u[heap], h[heap], method=self.options.apex_method)
        except InputError as exc:
            res.status, res.reason = "skipped", f"no heap above the base ({exc})"
            return res
        res.apex_u_cm, res.h_apex_cm = ua, ha
        res.profiles = split_sides(u, h, u_apex=ua, sides=sc.sides, h_min=h_min)
        return res


def iter_frames(reader: FrameReader) -> Iterator[Frame]:
    """The reader's frames (a seam for tests)."""
    yield from reader


def _load_background(scene: Scene) -> np.ndarray | None:
    path = scene.background_path
    if path is None:
        return None
    if not path.is_file():
        raise InputError(f"background image {path} (from the scene) does not exist")
    return next(iter(FrameReader(path, gray=True))).image


def _sample_name(source: str | Path) -> str:
    p = Path(source)
    return p.name if p.is_dir() else p.stem


@dataclass
class ProfilesRun:
    """Summary of :func:`run_profiles`."""

    out_dir: Path
    sample: str
    n_frames: int
    n_ok: int
    n_skipped: int
    n_touching: int
    table: ProfileTable | None
    frames: pd.DataFrame
    record: RunRecord
    truncated: bool = False
    last_good_index: int | None = None
    no_base: str | None = None


def run_profiles(
    source: str | Path,
    scene: Scene,
    out_dir: str | Path,
    *,
    options: ExtractOptions | None = None,
    command: str = "profiles",
    keep_table: bool = False,
    progress: Callable[[int], None] | None = None,
    record: RunRecord | None = None,
    write_record: bool = True,
    checkpoint_every: int | None = None,
    checkpoint_seconds: float = 30.0,
    resume: bool = False,
) -> ProfilesRun:
    """Extract surface and profiles of every selected frame of *source* into *out_dir*.

    Writes ``surface.csv`` (frame, column, y_px, valid [, field]), ``profiles.csv``
    (the shared profile table, cm; time in frames), ``frames.csv`` (per-frame
    status, apex and edge flag), ``frame.png`` (the first analysed frame) and
    ``run.json``.

    Parameters
    ----------
    source : str or path
        Video, image, image directory or multi-page TIFF.
    scene : Scene
    out_dir : str or path
    options : ExtractOptions, optional
    command : str
        Name recorded in ``run.json``.
    keep_table : bool
        Also return the profiles as a :class:`ProfileTable` (memory grows with the points).
    progress : callable, optional
        Called with 1 after each frame or field (for progress bars).
    record : RunRecord, optional
        Record to fill (a new one by default).
    write_record : bool
        Write ``run.json`` at the end.
    checkpoint_every : int, optional
        Frames per checkpoint part (``DIR/.partial``); an interrupted run continues with ``resume``.
        Default: a part every ``checkpoint_seconds``.
    checkpoint_seconds : float
        Wall-clock seconds between checkpoints when ``checkpoint_every`` is not given.
    resume : bool
        Continue an interrupted run from its checkpoint (same input, scene and options).

    Raises
    ------
    InputError
        Unreadable input, bad scene for these frames, no heap in any frame.
    """
    opts = options or ExtractOptions()
    if checkpoint_every is not None and not checkpoint_every >= 1:
        raise InputError(f"checkpoint_every (--checkpoint-every) must be >= 1 frame, got {checkpoint_every}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sample = _sample_name(source)
    interlaced = scene.scene.interlaced
    reader = FrameReader(source, start=opts.start, stop=opts.stop, step=opts.step, fields=interlaced, gray=True)
    if record is None:
        record = RunRecord(command=command, parameters={})
    params = dict(record.parameters)
    params.update({
        "input": str(source), "sample": sample, "scene": scene.to_dict(), "options": asdict(opts),
        "notes": scene.scene.notes,
    })
    record.parameters = params
    background = _load_background(scene)
    extractor = ProfileExtractor(scene, opts, record=record, background=background)
    extractor.record_static_stages()
    extractor.detect_base_from_background()
    units_meta = {
        "source": str(source), "sample": sample, "px_per_cm_x": scene.px_per_cm_x, "px_per_cm_y": scene.px_per_cm_y,
        "h_origin": "plate surface (base line)", "x_origin": "apex axis of each frame",
    }
    prof_meta = {"units": {"h": "cm", "x": "cm", "time": "frame"}, **units_meta}
    surf_cols = list(SURFACE_COLUMNS) + (["field"] if interlaced else [])
    surf_meta = {"units": {"y_px": "px (frame rows)"}, **units_meta}
    # checkpoint: results go to numbered part files under DIR/.partial, with a state table after
    # each part; --resume continues after the last part (decoding sequentially up to it, no seeking)
    parts = out / _PARTS_DIR
    fingerprint = {"input": str(Path(source).resolve()), "options": asdict(opts), "scene": scene.to_dict(),
                   "input_file": input_fingerprint(source)}
    n_parts, done_key, first_image_written = 0, None, False
    if resume and (parts / "state.csv").is_file():
        _, state = read_table(parts / "state.csv")
        check_resumable(state.get("fingerprint"), json.loads(json.dumps(fingerprint, default=str)), source, parts)
        if state.get("fingerprint") != json.loads(json.dumps(fingerprint, default=str)):
            raise InputError(f"{parts}: the checkpoint is for another input, scene or options "
                             "(run without --resume to start again)")
        n_parts, done_key = int(state["n_parts"]), tuple(state["done"]) if state["done"] is not None else None
        first_image_written = bool(state["first_image"])
        if state["base"] is not None:
            b = state["base"]
            extractor._set_base(BaseLine(b["intercept_px"], b["slope"], tuple(b["slope_ci"]), b["n_points"],
                                         b["source"], b["residual_rms_px"] if b["residual_rms_px"] is not None
                                         else float("nan")), b["why"] + " (restored from the checkpoint)")
            extractor.pivot_column = state["pivot_column"]
        record.ran("resume", f"continued after frame {done_key} from {n_parts} checkpoint part(s)")
        log.info("resuming after frame %s (%d parts)", done_key, n_parts)
    else:
        if parts.exists():
            shutil.rmtree(parts)
    parts.mkdir(parents=True, exist_ok=True)
    pending_field0: np.ndarray | None = None
    n_new = 0
    t0 = _time.perf_counter()
    s_buf: list[pd.DataFrame] = []
    p_buf: list[pd.DataFrame] = []
    f_buf: list[dict[str, Any]] = []

    def flush(last_key: tuple[int, int]) -> None:
        nonlocal n_parts
        if not f_buf:
            return
        tag = f"{n_parts:05d}"
        write_table(pd.concat(s_buf, ignore_index=True) if s_buf else pd.DataFrame(columns=surf_cols),
                    parts / f"surface_{tag}.csv")
        write_table(pd.concat(p_buf, ignore_index=True) if p_buf else pd.DataFrame(columns=list(COLUMNS)),
                    parts / f"profiles_{tag}.csv")
        write_table(pd.DataFrame(f_buf, columns=list(FRAME_COLUMNS)), parts / f"frames_{tag}.csv")
        n_parts += 1
        base = extractor.base
        write_table(pd.DataFrame({"n_parts": [n_parts]}), parts / "state.csv", meta={
            "fingerprint": fingerprint, "n_parts": n_parts, "done": list(last_key), "first_image": first_image_written,
            "pivot_column": extractor.pivot_column,
            "base": None if base is None else {
                "intercept_px": base.intercept_px, "slope": base.slope, "slope_ci": list(base.slope_ci),
                "n_points": base.n_points, "source": base.source,
                "residual_rms_px": None if not math.isfinite(base.residual_rms_px) else base.residual_rms_px,
                "why": next((r["why"] for r in record.stages_run if r["stage"] == "base"), "base"),
            },
        })
        s_buf.clear()
        p_buf.clear()
        f_buf.clear()

    key = (-1, -1)
    last_flush = [_time.perf_counter()]
    with record.timer.stage("extract"):
        for frame in iter_frames(reader):
            key = (frame.index, -1 if frame.field is None else frame.field)
            if done_key is not None and key <= done_key:
                continue  # already in a checkpoint part
            res = extractor.process(frame)
            f_buf.append(res.row())
            n_new += 1
            if res.status != "ok":
                log.warning("frame %d%s skipped: %s", frame.index,
                            "" if frame.field is None else f" field {frame.field}", res.reason)
            else:
                s = res.surface
                assert s is not None
                if s.touches_edge:
                    log.info("frame %d: the heap touches the edge of the region of interest", frame.index)
                sd = {"frame": np.full(s.columns.size, frame.index), "column": s.columns,
                      "y_px": s.y, "valid": s.valid.astype(np.int8)}
                if interlaced:
                    sd["field"] = np.full(s.columns.size, frame.field)
                s_buf.append(pd.DataFrame(sd))
                for side, (hh, xx) in res.profiles.items():
                    if hh.size:
                        p_buf.append(pd.DataFrame({"sample": sample, "time": res.time, "side": side,
                                                   "h": hh, "x": xx}))
            # the report overlays the first analysed frame's surface on frame.png
            if not first_image_written and res.status == "ok":
                img = frame.image
                if frame.field is not None:
                    if frame.field == 0:
                        pending_field0 = img
                        img = None  # type: ignore[assignment]
                    elif pending_field0 is not None and pending_field0.shape[1] == img.shape[1]:
                        full = np.empty((pending_field0.shape[0] + img.shape[0], img.shape[1]), np.uint8)
                        full[0::2], full[1::2] = pending_field0, img
                        img = full
                if img is not None:
                    write_frames([np.ascontiguousarray(img)], out, "frame.png")
                    first_image_written = True
            due = (len(f_buf) >= checkpoint_every if checkpoint_every is not None
                   else _time.perf_counter() - last_flush[0] >= checkpoint_seconds)
            if due and (frame.field is None or frame.field == 1):
                flush(key)
                last_flush[0] = _time.perf_counter()
            if progress is not None:
                progress(1)
        flush(key)
    # merge the parts into the outputs (streamed: one part in memory at a time)
    kept: list[pd.DataFrame] = []
    frame_parts: list[pd.DataFrame] = []
    with (
        CsvTableWriter(out / "surface.csv", columns=surf_cols, meta=surf_meta) as sw,
        CsvTableWriter(out / "profiles.csv", columns=list(COLUMNS), meta=prof_meta) as pw,
    ):
        for k in range(n_parts):
            tag = f"{k:05d}"
            sdf, _ = read_table(parts / f"surface_{tag}.csv")
            sw.write(sdf)
            pdf, _ = read_table(parts / f"profiles_{tag}.csv")
            pw.write(pdf)
            if keep_table and len(pdf):
                kept.append(pdf)
            fdf, _ = read_table(parts / f"frames_{tag}.csv")
            frame_parts.append(fdf)
    frames_df = (pd.concat(frame_parts, ignore_index=True) if frame_parts
                 else pd.DataFrame(columns=list(FRAME_COLUMNS)))
    frame_rows = frames_df.to_dict("records")
    n_ok = int((frames_df["status"] == "ok").sum())
    n_skip = len(frames_df) - n_ok
    n_touch = int(frames_df["touches_edge"].astype(bool).sum())
    if n_touch:
        log.warning("%s: the heap touches the edge of the region of interest in %d frame(s) (flagged in "
                    "frames.csv; their profiles may be cut)", sample, n_touch)
    if n_ok == 0:
        raise InputError(f"{source}: no heap found in any of the {len(frame_rows)} selected frame(s)"
                         + (f" (first: {frame_rows[0]['reason']})" if frame_rows else ""))
    write_table(frames_df, out / "frames.csv", meta={"units": {"apex_u_cm": "cm", "h_apex_cm": "cm", "time": "frame"}})
    shutil.rmtree(parts, ignore_errors=True)
    elapsed = _time.perf_counter() - t0
    base = extractor.base
    record.extra.update({
        "frames": {
            "selected": len(frame_rows), "ok": n_ok, "skipped": n_skip, "touching_roi_edge": n_touch,
            "kind": reader.kind, "expected_count": reader.expected_count,
            "last_good_index": reader.last_good_index, "truncated": bool(reader.truncated),
            "skipped_list": [{"frame": r["frame"], "field": r["field"], "reason": r["reason"]}
                             for r in frame_rows if r["status"] != "ok"][:1000],
            "frames_per_s": (n_new / elapsed) if elapsed > 0 else None,
            "checkpoint_parts": n_parts,
        },
        "base": None if base is None else {
            "intercept_px": base.intercept_px, "slope": base.slope, "slope_ci95": list(base.slope_ci),
            "source": base.source, "n_points": base.n_points,
            "tilt_deg": base.tilt_deg(scene.px_per_cm_x, scene.px_per_cm_y),
            "residual_rms_px": None if not math.isfinite(base.residual_rms_px) else base.residual_rms_px,
            "tilt_corrected": extractor.correct_tilt,
        },
        "outputs": sorted({*record.extra.get("outputs", []), "surface.csv", "profiles.csv", "frames.csv",
                           *(["frame.png"] if first_image_written else [])}),
    })
    # (a truncated video is reported by the reader itself; here it goes into run.json)
    table = None
    if keep_table:
        data = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame(columns=list(COLUMNS))
        table = ProfileTable(data, prof_meta) if len(data) else None
    if write_record:
        record.write(out)
    log.info("%s: %d frame(s) analysed, %d skipped, %d touching the ROI edge", sample, n_ok, n_skip, n_touch)
    return ProfilesRun(out, sample, len(frame_rows), n_ok, n_skip, n_touch, table, frames_df, record,
                       bool(reader.truncated), reader.last_good_index, extractor._no_base)


def analyze_table(
    table: ProfileTable,
    *,
    model: str = "dry",
    bin_width: float | None = None,
    h_range: tuple[float, float] | None = None,
    grain_size: float | None = None,
    apex: pd.DataFrame | None = None,
    record: RunRecord | None = None,
) -> dict[str, Any]:
    """Alignment, fit and deviation profile of a profile table (one sample).

    Parameters
    ----------
    table : ProfileTable
        Profiles of one sample (cm).
    model : {"dry", "wet"}
    bin_width : float, optional
        Bin width of δ(h) (length unit); default ``grain_size / 2``, else 1/50 of the tallest profile.
    h_range : (float, float), optional
        Straight part used for the alignment (default :func:`pileimg.align.straight_range`).
    grain_size : float, optional
        Grain diameter (for ``r = grain / l_e`` in the fit).
    apex : DataFrame, optional
        Per-frame apex positions (columns ``time``, ``apex_u_cm``, as in ``frames.csv``). When given,
        the alignment measures x from one common axis, the median apex, so that the scatter of
        the per-frame apex estimates does not enter the shifts (the source, hence the axis, is fixed).
    record : RunRecord, optional

    Returns
    -------
    dict
        ``alignment`` (DataFrame: sample, time, side, shift_cm, residual_rms_cm, n_points),
        ``aligned`` (ProfileTable), ``fit`` (FitResult), ``deviation`` (DataFrame: side, h, mean, std, count).
    """
    from pileimg.fit import fit_profiles

    def ran(stage: str, why: str) -> None:
        log.info("stage %s: ran (%s)", stage, why)
        if record is not None:
            record.ran(stage, why)

    def skipped(stage: str, why: str) -> None:
        log.info("stage %s: skipped (%s)", stage, why)
        if record is not None:
            record.skipped(stage, why)

    df = table.data
    if len(df) == 0:
        raise InputError("no profile points to analyse")
    unit = table.length_unit
    rows: list[dict[str, Any]] = []
    aligned = df.copy()
    if apex is not None:
        ap = apex[np.isfinite(apex["apex_u_cm"].to_numpy(dtype=float))]
        if len(ap):
            u_axis = float(np.median(ap["apex_u_cm"]))
            off = aligned["time"].map(dict(zip(ap["time"], ap["apex_u_cm"] - u_axis))).fillna(0.0).to_numpy(float)
            sign = np.where(aligned["side"].to_numpy() == "right", 1.0, -1.0)
            aligned["x"] = aligned["x"].to_numpy(float) + sign * off
            ran("common-axis", f"x measured from the median apex of {len(ap)} frames (u = {u_axis:.4g} {unit})")
    src = aligned.copy()
    for side, sub in src.groupby("side", sort=True):
        keys = sorted(cast("Iterable[tuple[str, float]]", sub.groupby(["sample", "time"]).groups.keys()))
        profiles = []
        for key in keys:
            g = sub[(sub["sample"] == key[0]) & (sub["time"] == key[1])]
            profiles.append((g["h"].to_numpy(), g["x"].to_numpy()))
        if len(profiles) < 2:
            skipped(f"align:{side}", "a single frame: nothing to align")
            for key in keys:
                rows.append({"frame": int(math.floor(key[1])), "sample": key[0], "time": key[1], "side": side,
                             "shift_cm": 0.0, "residual_rms_cm": float("nan"), "n_points": len(sub)})
            continue
        al = align_profiles(profiles, h_range=h_range)
        ran(f"align:{side}", f"{len(profiles)} frames, least squares on h in [{al.h_range[0]:.3g}, "
                             f"{al.h_range[1]:.3g}] {unit}")
        for key, s, r, n in zip(keys, al.shift, al.residual_rms, al.n_points):
            rows.append({"frame": int(math.floor(key[1])), "sample": key[0], "time": key[1], "side": side,
                         "shift_cm": float(s), "residual_rms_cm": float(r), "n_points": int(n)})
            if np.isfinite(s):
                m = (aligned["side"] == side) & (aligned["sample"] == key[0]) & (aligned["time"] == key[1])
                aligned.loc[m, "x"] = aligned.loc[m, "x"] - s
    alignment = pd.DataFrame(rows, columns=["frame", "sample", "time", "side", "shift_cm", "residual_rms_cm",
                                            "n_points"])
    kw: dict[str, Any] = {}
    if grain_size is not None:
        kw["grain_size"] = grain_size
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_profiles(table, model=model, **kw)
    fit_warnings = [f"{w.category.__name__}: {w.message}" for w in caught]
    for msg in fit_warnings:
        log.warning("fit: %s", msg)
    ran("fit", f"model {model}, {fit.n_points} points in {len(fit.groups)} profile(s)")
    gamma = float(fit.params["gamma"].value)
    hm_map = fit.h_m
    labels = (df["sample"].astype(str) + "/" + df["time"].map(lambda t: f"{float(t):g}") + "/"
              + df["side"].astype(str))
    hm = labels.map(hm_map).to_numpy(dtype=float)
    if bin_width is None:
        bin_width = grain_size / 2 if grain_size is not None else float(df["h"].max()) / 50.0
    devs = []
    for side in sorted(df["side"].unique()):
        m = (df["side"] == side).to_numpy() & np.isfinite(hm)
        d = deviation_profile(df["h"].to_numpy()[m], df["x"].to_numpy()[m], gamma=gamma, h_m=hm[m],
                              bin_width=bin_width)
        d.insert(0, "side", side)
        devs.append(d)
    deviation = pd.concat(devs, ignore_index=True)
    ran("average", f"delta(h) = x - (h_m - h)/gamma with the fitted gamma = {gamma:.4g} and per-frame h_m, "
                   f"bins of {bin_width:.3g} {unit}")
    aligned_table = ProfileTable(aligned.reset_index(drop=True), dict(table.meta))
    return {"alignment": alignment, "aligned": aligned_table, "fit": fit, "deviation": deviation,
            "fit_warnings": fit_warnings}


def run_analyze(
    source: str | Path,
    scene: Scene,
    out_dir: str | Path,
    *,
    options: ExtractOptions | None = None,
    model: str = "dry",
    bin_width: float | None = None,
    progress: Callable[[int], None] | None = None,
    resume: bool = False,
    checkpoint_every: int | None = None,
) -> dict[str, Any]:
    """:func:`run_profiles` plus alignment, fit and averaging: adds ``alignment.csv``,
    ``profiles_aligned.csv``, ``fit.json`` (``FitResult.summary()``) and ``deviation.csv``.
    """
    record = RunRecord(command="analyze", parameters={"model": model, "bin_width": bin_width})
    pr = run_profiles(source, scene, out_dir, options=options, command="analyze", keep_table=True,
                      progress=progress, record=record, write_record=False, resume=resume,
                      checkpoint_every=checkpoint_every)
    out = Path(out_dir)
    if pr.table is None:
        if pr.no_base is not None:
            raise InputError(f"{source}: {pr.no_base}")
        raise InputError(f"{source}: no profile points above h_min in any frame")
    with record.timer.stage("analyze"):
        apex = pr.frames[pr.frames["status"] == "ok"][["time", "apex_u_cm"]]
        res = analyze_table(pr.table, model=model, bin_width=bin_width, grain_size=scene.material.grain_size_cm,
                            apex=apex, record=record)
    write_table(res["alignment"], out / "alignment.csv", meta={"units": {"shift_cm": "cm", "residual_rms_cm": "cm"},
                                                               "sign": "shift = displacement from the reference "
                                                                       "(first) frame, positive away from the axis"})
    write_profiles(res["aligned"], out / "profiles_aligned.csv")
    write_table(res["deviation"], out / "deviation.csv", meta={"units": {"h": "cm", "mean": "cm", "std": "cm"}})
    write_json_atomic(out / "fit.json", res["fit"].summary())
    write_table(res["fit"].residual_table(), out / "residuals.csv", meta={"units": {"h": "cm", "residual": "cm"}})
    record.extra["fit_warnings"] = res["fit_warnings"]
    record.extra["outputs"] = sorted({*record.extra.get("outputs", []), "alignment.csv", "profiles_aligned.csv",
                                      "deviation.csv", "fit.json", "residuals.csv"})
    record.write(out)
    res["profiles_run"] = pr
    return res
