"""From frames to profiles, and on to aligned, averaged and fitted tails: the scene decides the stages.

Stages and when they run (each one is logged at INFO and listed in ``run.json``
under ``stages_run`` / ``stages_skipped`` with the reason):

============  =====================================================================
stage         runs when
============  =====================================================================
deinterlace   the scene sets ``interlaced = true``; or, with the key absent, the container flags the
              stream interlaced, else the fields' surfaces comb (each frame analysed as two fields,
              timed in capture order: :func:`pileimg.fields.field_time`)
background    the scene names a ``background`` image (subtracted from every frame)
roi           the scene gives a ``roi``
base          always: from ``base_y_px``, else detected once on whole frames (background image, else the
              first frame with a heap on a visible plate, :func:`pileimg.geometry.detect_plate`) and
              carried to the fields; when no frame shows a plate the run stops (give ``base_y_px``)
tilt          the base is measurably tilted (:func:`pileimg.geometry.BaseLine.measurably_tilted`)
side:left     ``sides`` lists it (default: right only)
side:right    ``sides`` lists it (default)
resume        ``--resume`` and a checkpoint of the same input, scene and options in ``DIR/.partial``
common-axis   ``analyze``: x measured from the median apex of all frames for the alignment
align         ``analyze`` and at least 2 frames
average       ``analyze`` (after the fit, which gives gamma and h_m)
edge-spread   ``analyze``: up to 3 frames re-extracted with the other sub-pixel methods (error budget)
outliers      ``analyze``, when points lie more than 10 robust sigma from the wet fit (dropped)
fit           ``analyze``: both models with error budgets and the dry/wet verdict (``--model auto``)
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
from pileimg.fit.budget import OUTLIER_MADS, Systematics, drop_outliers
from pileimg.average import deviation_from_fit
from pileimg.errors import InputError
from pileimg.fields import FieldMotion, field_motion, field_time
from pileimg.geometry import (TILT_THRESHOLD_DEG, BaseLine, combine_base_lines, detect_base, detect_plate, find_apex,
                              split_sides, to_base_frame)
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
    "InputPlan",
    "plan_input",
    "drop_summary",
    "iter_frames",
    "run_profiles",
    "analyze_table",
    "analysis_systematics",
    "with_edge_spread",
    "run_analyze",
    "SURFACE_COLUMNS",
    "FRAME_COLUMNS",
]

log = logging.getLogger(__name__)

SURFACE_COLUMNS = ("frame", "column", "y_px", "valid")
FRAME_COLUMNS = ("frame", "field", "time", "status", "reason", "n_valid", "apex_u_cm", "h_apex_cm", "touches_edge")
_PARTS_DIR = ".partial"  # checkpoint parts of an unfinished run
#: Whole frames the base is detected on and averaged over (the plate does not move; noise does)
BASE_FRAMES = 5
#: Systematic error (px) added in quadrature to the stderr of a base from the surface's bare-plate
#: stretch: its sub-pixel edge was measured 0.010-0.012 px off on a plate brighter than the pile
#: (noise 3, blur 1, 24 px/cm), where the image's edge (detect_plate) is unbiased
SURFACE_BASE_SYSTEMATIC_PX = 0.012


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
    min_ok_fraction : float
        A run in which fewer than this fraction of the selected frames (fields) give profiles
        fails (:class:`~pileimg.errors.InputError`), naming the reasons.
    """

    method: str = DEFAULT_METHOD
    h_min_px: float = 1.0
    apex_method: str = "lines"
    tilt_threshold_deg: float = TILT_THRESHOLD_DEG
    start: int = 0
    stop: int | None = None
    step: int = 1
    min_ok_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_ok_fraction) and 0 <= self.min_ok_fraction <= 1):
            raise InputError(f"min_ok_fraction must be in [0, 1], got {self.min_ok_fraction!r}")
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
        #: which field the camera took first (``"tff"`` or ``"bff"``): sets the fields' times
        self.field_order = "tff"
        #: apex column of the frame the base was detected on (where ``base.stderr_px`` holds)
        self.base_apex_column: float | None = None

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

    def find_base(self, image: np.ndarray, index: int) -> str | None:
        """Detect the base on a whole frame and keep it; returns None when found, else why not.

        See :meth:`detect_on`.
        """
        if self._base_done:
            return None
        base, how, apex = self.detect_on(image)
        if base is None:
            return how
        self.keep_base([(base, index, how, apex)])
        return None

    def keep_base(self, found: list[tuple[BaseLine, int, str, float]]) -> None:
        """Set the base from detections ``(base, frame, how, apex column)`` on one or more frames
        (combined by :func:`pileimg.geometry.combine_base_lines` at their median apex column)."""
        apex = float(np.median([f[3] for f in found]))
        base = combine_base_lines([f[0] for f in found], at_column=apex)
        self.base_apex_column = apex
        if base.n_points < 60 * len(found):
            log.warning("base detected from only %d bare-plate columns (residual %.2f px): heights may be "
                        "off by a fraction of a pixel; give base_y_px in the scene for accuracy",
                        base.n_points, base.residual_rms_px)
        frames = ", ".join(str(f[1]) for f in found)
        hows = sorted({f[2] for f in found})
        self._set_base(base, f"base_y_px absent: detected on frame(s) {frames} ({'; '.join(hows)}, "
                             f"{base.n_points} columns, y = {base.intercept_px:.2f} + {base.slope:.5f} x px, "
                             f"+-{base.stderr_px:.3f} px at the apex column {apex:.0f})")

    def detect_on(self, image: np.ndarray) -> tuple[BaseLine | None, str, float]:
        """Detect the base on one whole frame without keeping it.

        The plate's edge is found in the image (:func:`pileimg.geometry.detect_plate`), then fitted
        again without the columns where the heap (its surface measured on that line) lies on it;
        where the image shows no such edge, the flat bare-plate stretch of the heap's surface
        (:func:`pileimg.geometry.detect_base`) is tried.

        Returns
        -------
        (base, how, apex_column)
            ``base`` None when not found, and then ``how`` says why.
        """
        width = image.shape[1]
        nan = float("nan")
        roi = self.scene.scene.roi
        if roi is not None:
            roi = (roi[0], roi[1], min(roi[2], width), min(roi[3], image.shape[0]))
        try:
            first = detect_plate(image, roi=roi)
        except InputError as exc:
            first, plate_why = None, str(exc)
        if first is not None:
            try:
                surf = self._extract(image, None, np.asarray(first.y_at(np.arange(width)), dtype=float))
            except InputError as exc:
                return None, f"no heap above a plate yet ({exc})", nan
            v = surf.valid
            above = np.zeros(width, dtype=bool)
            above[surf.columns[v]] = (np.asarray(first.y_at(surf.columns[v])) - surf.y[v]) > 0.5
            if (np.asarray(first.y_at(surf.columns[v])) - surf.y[v] > 2.0).sum() < 10:
                return None, "no heap above a plate yet (the plate is bare)", nan
            apex = float(surf.columns[v][np.argmin(surf.y[v])])
            try:
                base = detect_plate(image, roi=roi, heap_columns=above, at_column=apex)
            except InputError:
                base = first
            how = "plate edge in the image"
            # where the surface shows a long bare-plate stretch, its sub-pixel edge is often less noisy
            # than the edge's area estimate: of two agreeing estimates keep the one of smaller stderr
            try:
                plain = self._extract(image, None, None)
                alt = detect_base(plain.columns, plain.y, plain.valid, at_column=apex)
            except InputError:
                alt = None
            if alt is not None:
                # the surface's sub-pixel edge is biased on some plates: a systematic term
                alt = dataclasses.replace(alt, stderr_px=math.hypot(alt.stderr_px, SURFACE_BASE_SYSTEMATIC_PX))
            if alt is not None and math.isfinite(alt.stderr_px) and alt.stderr_px < base.stderr_px:
                gap = abs(float(alt.y_at(apex)) - float(base.y_at(apex)))
                if gap <= 3.0 * math.hypot(alt.stderr_px, base.stderr_px) + 0.05 and abs(alt.slope - base.slope) < 0.002:
                    base, how = alt, "bare-plate stretch of the surface, agreeing with the plate edge"
        else:
            try:
                surf = self._extract(image, None, None)
                v = surf.valid
                apex = float(surf.columns[v][np.argmin(surf.y[v])])
                base = detect_base(surf.columns, surf.y, surf.valid)
            except InputError as exc:
                if "no heap" in str(exc):
                    return None, f"no heap above a plate yet ({exc})", nan
                return None, f"{plate_why}; from the surface: {exc}", nan
            how = "bare-plate stretch of the surface"
        return base, how, apex

    def detect_base_from_background(self) -> None:
        """Detect the base in the empty-cell image (the plate is its only edge)."""
        if self.background is None or self._base_done or self.scene.scene.base_y_px is not None:
            return
        try:
            base = detect_plate(self.background, roi=self.scene.scene.roi)
        except InputError as exc:
            log.info("base not found in the background image (%s); trying the first frame", exc)
            return
        self._set_base(base, f"base_y_px absent: detected in the background image ({base.n_points} plate points, "
                             f"y = {base.intercept_px:.2f} + {base.slope:.5f} x px)")

    # --- per frame ---------------------------------------------------------------------------
    def process(self, frame: Frame) -> FrameResult:
        """Surface, base frame, apex and sides of one frame (or field).

        A frame without a heap gives ``status = "skipped"`` and the reason; it never raises for that.
        """
        f = frame.field
        t = field_time(frame.index, f, self.field_order)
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
        if not self._base_done:
            if f is not None:
                # a field is too coarse for the plate's edge: the base comes from whole frames
                res.status, res.reason = "skipped", "no base yet (it is detected on whole frames)"
                return res
            why = self.find_base(img, frame.index)
            if why is not None:
                res.status, res.reason = "skipped", f"no base yet: {why}"
                return res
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


@dataclass
class InputPlan:
    """What the input is and how it is read: decided from the scene, the container and the first frames.

    Attributes
    ----------
    fields : bool
        Analyse each frame as its two fields.
    field_order : str
        ``"tff"`` or ``"bff"``: which field was captured first (sets the fields' times).
    frame_rate : float or None
        Frames/s (scene, else container); profile times stay in frames.
    info : dict
        ``run.json``'s ``video`` entry: container facts, the decisions and why, combing measured.
    """

    fields: bool
    field_order: str
    frame_rate: float | None
    info: dict[str, Any]


def _motion_sign(prev: np.ndarray, cur: np.ndarray, base: np.ndarray) -> float:
    """Sign of the surface's motion between two frames' top fields (< 0: rising), 0 when unclear."""
    ok = np.isfinite(prev) & np.isfinite(cur) & (base - prev > 6) & (base - cur > 6)
    if ok.sum() < 20:
        return 0.0
    d = cur[ok] - prev[ok]
    med = float(np.median(d))
    se = 1.2533 * 1.4826 * float(np.median(np.abs(d - med))) / math.sqrt(ok.sum() / 4.0)
    return float(np.sign(med)) if abs(med) > max(0.3, 5 * se) else 0.0


def plan_input(source: str | Path, scene: Scene, opts: ExtractOptions, extractor: ProfileExtractor,
               record: RunRecord) -> InputPlan:
    """Read what the container says, find the base on whole frames, decide fields and their order.

    The container (:func:`pileimg.io.container.probe_container`) gives field order, sample aspect
    ratio, frame rate, time stamps and frame count; the scene overrides them (``interlaced``,
    ``field_order``, ``frame_rate``). Whole frames are read until the base is found (all of them
    when no frame shows one: then :class:`InputError` naming ``base_y_px``); the fields of up to
    three frames with a heap are compared (:func:`pileimg.fields.field_motion`) when the scene
    and the container leave interlacing open, or to warn when the scene says ``interlaced = false``.
    Where both fields comb and the heap moves between frames, the direction of motion also tells
    which field came first, which checks the container's field order.
    """
    from pileimg.io.container import probe_container, sar_mismatch

    sc = scene.scene
    reader = FrameReader(source, start=opts.start, stop=opts.stop, step=opts.step, fields=False, gray=True)
    info: dict[str, Any] = {"kind": reader.kind}
    cinfo = None
    if reader.kind == "video":
        try:
            cinfo = probe_container(source)
        except (InputError, ImportError) as exc:
            log.warning("%s: container not readable by PyAV (%s): field order, aspect and rate unknown", source, exc)
        if cinfo is not None:
            info["container"] = cinfo.to_dict()
            sar = cinfo.sar
            if sar is not None:
                bad = sar_mismatch(scene.px_per_cm_x, scene.px_per_cm_y, sar)
                if bad is not None:
                    n, d = cinfo.sample_aspect_ratio  # type: ignore[misc]
                    msg = (f"the scene's px_per_cm_y / px_per_cm_x = {scene.px_per_cm_y:g} / {scene.px_per_cm_x:g} = "
                           f"{scene.px_per_cm_y / scene.px_per_cm_x:.4f} contradicts the container's sample aspect "
                           f"ratio {n}:{d} = {sar:.4f}: for these pixels px_per_cm_x should be "
                           f"{scene.px_per_cm_y / sar:.4g} if px_per_cm_y = {scene.px_per_cm_y:g} is right; slopes "
                           f"(gamma) will be off by about {100 * (1 / (1 + bad) - 1):+.1f} %")
                    log.warning("%s: %s", source, msg)
                    info["sar_warning"] = msg
    # --- frame rate ------------------------------------------------------------------------------
    if sc.frame_rate is not None:
        rate, rate_src = float(sc.frame_rate), "scene"
        if cinfo is not None and cinfo.frame_rate is not None and abs(cinfo.frame_rate / rate - 1) > 0.001:
            log.warning("%s: the scene's frame_rate = %g differs from the container's %g frames/s (the scene's is "
                        "used)", source, rate, cinfo.frame_rate)
    elif cinfo is not None and cinfo.frame_rate is not None:
        rate, rate_src = cinfo.frame_rate, "container"
    else:
        rate, rate_src = None, "unknown (times in frames only)"
    info["frame_rate"] = rate
    info["frame_rate_source"] = rate_src
    if cinfo is not None and cinfo.constant_rate is False:
        log.warning("%s: the first frames' time stamps (%s s) do not step by 1 / %g s: profile times are frame "
                    "numbers and may not be proportional to capture time", source,
                    ", ".join(f"{t:.4f}" for t in cinfo.first_pts_s), cinfo.frame_rate)
        info["time_stamp_warning"] = "irregular time stamps: times in frames are not proportional to capture time"
    # --- base on whole frames, and the fields compared ---------------------------------------------
    need_comb = sc.interlaced is not True and not (sc.interlaced is None and cinfo is not None
                                                   and cinfo.interlaced is not None)
    measure = sc.interlaced is not False or need_comb  # also for the field order check
    motions: list[FieldMotion] = []
    signs: list[float] = []
    prev_top: np.ndarray | None = None
    scanned = 0
    first_reason: str | None = None
    found: list[tuple[BaseLine, int, str, float]] = []  # detections on whole frames, combined at the end
    first_found = -1
    for frame in reader:
        scanned += 1
        img = frame.image
        if not extractor._base_done and sc.base_y_px is not None:
            extractor._set_base(BaseLine.horizontal(sc.base_y_px), f"base_y_px = {sc.base_y_px} from the scene")
        if not extractor._base_done and len(found) < BASE_FRAMES:
            b, why, apex = extractor.detect_on(img)
            if b is not None:
                found.append((b, frame.index, why, apex))
                first_found = scanned if first_found < 0 else first_found
            else:
                first_reason = first_reason or f"frame {frame.index}: {why}"
        base_done = extractor._base_done or len(found) >= BASE_FRAMES or (found and scanned - first_found >= 10)
        if base_done and (not measure or len(motions) >= 3 or scanned > 50):
            break
        if not (extractor._base_done or found) or not measure or len(motions) >= 3:
            continue
        base = extractor.base if extractor._base_done else found[0][0]
        assert base is not None
        rows = np.asarray(base.y_at(np.arange(img.shape[1])), dtype=float)
        try:
            m = field_motion(img, heap_brighter=scene.heap_is_brighter, base_rows=rows, roi=sc.roi,
                             grain_px=scene.grain_px)
        except InputError:
            prev_top = None
            continue
        motions.append(m)
        try:
            top = extract_surface(img, heap_brighter=scene.heap_is_brighter, roi=None if sc.roi is None else (
                sc.roi[0], sc.roi[1], min(sc.roi[2], img.shape[1]), min(sc.roi[3], img.shape[0])),
                base_y=rows, grain_px=scene.grain_px)
            cur = np.full(img.shape[1], np.nan)
            cur[top.columns[top.valid]] = top.y[top.valid]
        except InputError:
            cur = None
        if prev_top is not None and cur is not None:
            signs.append(_motion_sign(prev_top, cur, rows))
        prev_top = cur
        if scanned > 50:
            break
    if not extractor._base_done and found:
        extractor.keep_base(found)
    if not extractor._base_done:
        raise InputError(f"{source}: no frame of the {scanned} read shows the plate, so the base cannot be found "
                         f"(give base_y_px in the scene{'; ' + first_reason if first_reason else ''})")
    combed = [m for m in motions if m.combed]
    comb_seen = bool(motions) and len(combed) * 2 > len(motions)
    info["field_motion_px"] = [{"median_px": m.median_px, "stderr_px": m.stderr_px, "n_columns": m.n_columns}
                               for m in motions]
    comb_txt = (", ".join(f"{m.median_px:+.2f}+-{m.stderr_px:.2f}" for m in motions) or "no frame with a heap")
    # field order that the motion implies: the later field sees the surface further along
    motion_order = None
    if comb_seen and signs and any(signs):
        g = float(np.sign(sum(signs)))
        d = float(np.median([m.median_px for m in combed]))
        if g != 0:
            motion_order = "tff" if np.sign(d) == g else "bff"
    info["field_order_from_motion"] = motion_order
    # --- decisions ---------------------------------------------------------------------------------
    order_names = {"top": "tff", "bottom": "bff"}
    if sc.interlaced is True:
        fields, why = True, "scene sets interlaced = true"
    elif sc.interlaced is False:
        fields, why = False, "scene sets interlaced = false"
        if comb_seen:
            log.warning("%s: the scene says interlaced = false, but the two fields of the frames differ by %s "
                        "frame rows (median over the heap): the frames comb; set interlaced = true (or drop the "
                        "key) to analyse the fields", source, comb_txt)
            info["comb_warning"] = f"frames comb ({comb_txt} frame rows) although the scene says interlaced = false"
    elif cinfo is not None and cinfo.interlaced is not None:
        fields = bool(cinfo.interlaced)
        why = (f"container flags the stream {cinfo.field_order} ({cinfo.field_order_source}; "
               f"{cinfo.interlaced_frames} of {cinfo.frames_probed} frames flagged interlaced)")
        if not fields and comb_seen:
            log.warning("%s: the container says progressive, but the two fields of the frames differ by %s frame "
                        "rows (median over the heap): interlaced footage stored as progressive? Set interlaced = "
                        "true in the scene to analyse the fields", source, comb_txt)
            info["comb_warning"] = f"frames comb ({comb_txt} frame rows) although the container says progressive"
    else:
        fields = comb_seen
        why = (f"interlaced unset and the container does not say: the fields' surfaces differ by {comb_txt} "
               f"frame rows ({'combing' if comb_seen else f'no combing: below {0.5} px or not significant'})")
    if sc.field_order is not None:
        order, order_why = order_names[sc.field_order], f"scene sets field_order = {sc.field_order!r}"
    elif cinfo is not None and cinfo.field_order in ("tff", "bff"):
        order, order_why = cinfo.field_order, f"container: {cinfo.field_order} ({cinfo.field_order_source})"
    elif motion_order is not None:
        order, order_why = motion_order, "from the direction the heap moves between frames and between fields"
    else:
        order, order_why = "tff", "nothing says: top field first assumed"
    if fields and motion_order is not None and motion_order != order:
        log.warning("%s: field order %s (%s) contradicts the motion of the heap, which shows %s first", source,
                    order, order_why, "the top field" if motion_order == "tff" else "the bottom field")
        info["field_order_warning"] = f"{order} ({order_why}) but the motion shows {motion_order}"
    if fields:
        extractor._ran("deinterlace", f"{why}: each frame analysed as its two fields, {order} ({order_why})")
    else:
        extractor._skipped("deinterlace", why)
    extractor.field_order = order
    info.update({"fields": fields, "fields_why": why, "field_order": order if fields else None,
                 "field_order_why": order_why if fields else None, "frames_scanned_for_base": scanned})
    return InputPlan(fields, order, rate, info)


def drop_summary(frames_df: pd.DataFrame, reader: FrameReader) -> dict[str, Any]:
    """Frames (fields) that gave no profiles, counted by reason, and frames lost to damage.

    Returns
    -------
    dict
        ``dropped`` (count), ``by_reason`` (reason -> count, reasons cut at their first parenthesis),
        ``lost_to_damage`` (frames announced but not decoded, or None when unknown).
    """
    bad = frames_df[frames_df["status"] != "ok"]
    reasons = bad["reason"].astype(str).str.split(" (", n=1, regex=False).str[0]
    lost = None
    if reader.truncated and reader.expected_count is not None and reader.last_good_index is not None:
        lost = max(0, int(reader.expected_count) - int(reader.last_good_index) - 1)
    return {"dropped": int(len(bad)), "by_reason": {str(k): int(v) for k, v in reasons.value_counts().items()},
            "lost_to_damage": lost}


def _check_enough(source: str | Path, n_ok: int, n: int, min_fraction: float, drops: dict[str, Any]) -> None:
    """Fail with one line when fewer than *min_fraction* of the *n* frames gave profiles."""
    if n > 0 and n_ok < min_fraction * n:
        top = "; ".join(f"{k} x {r}" for r, k in list(drops["by_reason"].items())[:3])
        raise InputError(f"{source}: only {n_ok} of {n} selected frame(s) gave profiles (< {min_fraction:g} of them; "
                         f"ExtractOptions.min_ok_fraction): {top}")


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
    # container facts, the base on whole frames, fields and their order (pileimg.fields)
    plan = plan_input(source, scene, opts, extractor, record)
    interlaced = plan.fields
    reader = FrameReader(source, start=opts.start, stop=opts.stop, step=opts.step, fields=interlaced, gray=True)
    units_meta = {
        "source": str(source), "sample": sample, "px_per_cm_x": scene.px_per_cm_x, "px_per_cm_y": scene.px_per_cm_y,
        "frame_rate_hz": plan.frame_rate,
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
    drops = drop_summary(frames_df, reader)
    if drops["dropped"] or drops["lost_to_damage"]:
        log.warning("%s: %d of %d frame(s)%s gave no profiles: %s%s", sample, drops["dropped"], len(frame_rows),
                    " (fields)" if interlaced else "",
                    "; ".join(f"{n} x {r}" for r, n in drops["by_reason"].items()) or "none",
                    f"; {drops['lost_to_damage']} frame(s) lost to damage at the end" if drops["lost_to_damage"] else "")
    if n_ok == 0:
        raise InputError(f"{source}: no heap found in any of the {len(frame_rows)} selected frame(s)"
                         + (f" (first: {frame_rows[0]['reason']})" if frame_rows else ""))
    _check_enough(source, n_ok, len(frame_rows), opts.min_ok_fraction, drops)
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
            "dropped": drops,
        },
        "video": plan.info,
        "base": None if base is None else {
            "intercept_px": base.intercept_px, "slope": base.slope, "slope_ci95": list(base.slope_ci),
            "source": base.source, "n_points": base.n_points,
            "tilt_deg": base.tilt_deg(scene.px_per_cm_x, scene.px_per_cm_y),
            "residual_rms_px": None if not math.isfinite(base.residual_rms_px) else base.residual_rms_px,
            "stderr_px": None if not math.isfinite(base.stderr_px) else base.stderr_px,
            "stderr_column_px": None if not math.isfinite(base.stderr_column_px) else base.stderr_column_px,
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


#: Standard uncertainty assumed for a base row typed into the scene (``base_y_px``), px.
SCENE_BASE_SIGMA_PX = 0.3
#: Lower end of the fitted h-window above the base, px: the lowest few px, where blur mixes heap and
#: plate, bias the edge (l_e by up to 20 % on blurred scenes of benchmarks/calibration.py).
HMIN_PX = 6.0
#: Other lower ends tried for the budget's h-window sensitivity, px.
HMIN_ALTERNATIVES_PX = (9.0, 12.0)


def analysis_systematics(scene: Scene, base: dict[str, Any] | None) -> Systematics:
    """The systematic uncertainties of one run, for the error budget (cm).

    Parameters
    ----------
    scene : Scene
        ``[scene] px_per_cm_rel_uncertainty`` (when the scene has it) is the calibration's.
    base : dict or None
        ``run.json``'s ``base`` block: a detected base uses its ``stderr_px`` (else
        ``residual_rms_px / sqrt(n_points)``); a base from the scene :data:`SCENE_BASE_SIGMA_PX`.
        The value used is written back into the block as ``sigma_px_used``.
    """
    ppy = scene.px_per_cm_y
    sigma_px, note = 0.0, "no base line"
    if base is not None:
        if base.get("source") == "scene":
            sigma_px, note = SCENE_BASE_SIGMA_PX, f"base_y_px typed in the scene, taken as known to {SCENE_BASE_SIGMA_PX} px"
        elif base.get("stderr_px") is not None and math.isfinite(float(base["stderr_px"])):
            sigma_px, note = float(base["stderr_px"]), "detected base line, its stderr_px"
        else:
            rms, n = base.get("residual_rms_px"), int(base.get("n_points") or 0)
            if rms is not None and n > 0 and math.isfinite(float(rms)):
                sigma_px, note = float(rms) / math.sqrt(n), f"detected base line, residual rms / sqrt({n} points)"
            else:
                sigma_px, note = SCENE_BASE_SIGMA_PX, "detected base line without a residual: assumed"
        base["sigma_px_used"] = sigma_px
    rel = getattr(scene.scene, "px_per_cm_rel_uncertainty", None)
    return Systematics(
        base_sigma=sigma_px / ppy, base_note=f"{note}; {sigma_px:.3g} px", scale_rel=float(rel or 0.0),
        hmin=HMIN_PX / ppy, rms_limit=RMS_LIMIT_PX / ppy,
        hmin_alternatives=tuple(s / ppy for s in HMIN_ALTERNATIVES_PX),
    )


#: Residual RMS (px) above which a fit is flagged as unreliable (edge noise is a fraction of a px).
RMS_LIMIT_PX = 1.5
#: Sub-pixel methods compared with the run's own for the budget's edge-method spread: every one of
#: :data:`pileimg.surface.SUBPIXEL_METHODS` but ``threshold`` (integer crossings, not a sub-pixel
#: estimate). ``mass`` is in: it is the method for fits that use the foot, and the median over the
#: others keeps one method that fails on a scene from blowing the spread up.
EDGE_METHODS = ("linear", "area", "parabola", "erf", "mass")
#: Frames re-extracted with each method for the spread.
EDGE_FRAMES = 3


def with_edge_spread(source: str | Path, scene: Scene, options: ExtractOptions, pr: ProfilesRun,
                      systematics: Systematics, record: RunRecord) -> Systematics:
    """Add the spread between sub-pixel edge methods (re-extracting a few frames) to the systematics."""
    import tempfile

    from pileimg.fit import fit_profiles

    ok = pr.frames[pr.frames["status"] == "ok"]
    frames = sorted({int(f) for f in ok["frame"]})
    if not frames or pr.table is None:
        record.skipped("edge-spread", "no analysed frame")
        return systematics
    pick = sorted({frames[int(round(i))] for i in np.linspace(0, len(frames) - 1, min(EDGE_FRAMES, len(frames)))})
    t0 = _time.perf_counter()
    tables: dict[str, ProfileTable] = {}
    with tempfile.TemporaryDirectory(prefix="pileimg-edge-") as tmp:
        for method in EDGE_METHODS:
            parts = []
            for k, fr in enumerate(pick):
                opts = dataclasses.replace(options, method=method, start=fr, stop=fr + 1, step=1)
                try:
                    sub = run_profiles(source, scene, Path(tmp) / f"{method}_{k}", options=opts, keep_table=True,
                                       write_record=False)
                except InputError as exc:
                    log.info("edge spread: %s on frame %d failed (%s)", method, fr, exc)
                    continue
                if sub.table is not None:
                    parts.append(sub.table.data)
            if parts:
                tables[method] = ProfileTable(pd.concat(parts, ignore_index=True), pr.table.meta)
    if len(tables) < 2:
        record.skipped("edge-spread", "fewer than two sub-pixel methods gave profiles")
        return systematics
    spread: dict[str, dict[str, float]] = {}
    kw: dict[str, Any] = {"hmin": systematics.hmin}
    if scene.material.grain_size_cm is not None:
        kw["grain_size"] = scene.material.grain_size_cm
    ref = options.method if options.method in tables else next(iter(tables))
    for model in ("dry", "wet"):
        vals: dict[str, dict[str, float]] = {}
        for method, t in tables.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    f = fit_profiles(drop_outliers(t, **kw)[0], model=model, **kw)
                except InputError:
                    continue
            for name, p in f.params.items():
                if "[" not in name and name != "h_m":
                    vals.setdefault(name, {})[method] = p.value
        # median distance from the run's own method: one method that fails on a scene cannot blow it up
        spread[model] = {k: float(np.median([abs(x - v[ref]) for m, x in v.items() if m != ref]))
                         for k, v in vals.items() if ref in v and len(v) >= 2}
    note = (f"median |change| of the fit when the sub-pixel method {ref} is replaced by "
            f"{', '.join(m for m in tables if m != ref)}, on frame(s) "
            f"{', '.join(map(str, pick))}")
    record.ran("edge-spread", f"{note} ({_time.perf_counter() - t0:.2g} s)")
    return dataclasses.replace(systematics, edge_method=spread, edge_note=note)


def analyze_table(
    table: ProfileTable,
    *,
    model: str = "auto",
    bin_width: float | None = None,
    h_range: tuple[float, float] | None = None,
    grain_size: float | None = None,
    apex: pd.DataFrame | None = None,
    record: RunRecord | None = None,
    systematics: Systematics | None = None,
) -> dict[str, Any]:
    """Alignment, fit with its error budget and deviation profile of a profile table (one sample).

    Parameters
    ----------
    table : ProfileTable
        Profiles of one sample (cm).
    model : {"auto", "dry", "wet"}
        ``auto`` fits both and chooses (:func:`pileimg.fit.select.select_model`); ``wet`` is the
        wet fit held at the physical bound ``c >= 0``.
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
    systematics : Systematics, optional
        Systematic uncertainties of the measurement chain for the error budget
        (:func:`pileimg.fit.budget.fit_with_budget`).

    Returns
    -------
    dict
        ``alignment`` (DataFrame: sample, time, side, shift_cm, residual_rms_cm, n_points),
        ``aligned`` (ProfileTable), ``fit`` (FitResult: the chosen model, ci95 = total),
        ``fits`` (``{"dry": ..., "wet": ...}``, both with ``auto``), ``deviation`` (DataFrame: side, h, mean, std, count).
    """
    from pileimg.fit.select import select_model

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
    if systematics is not None and systematics.hmin is not None:
        kw["hmin"] = systematics.hmin
    if grain_size is not None:
        kw["grain_size"] = grain_size
    if model not in ("auto", "dry", "wet"):
        raise InputError(f"model must be 'auto', 'dry' or 'wet', got {model!r}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clean, n_out = drop_outliers(table, **kw)
        if n_out:
            ran("outliers", f"{n_out} point(s) more than {OUTLIER_MADS:g} robust sigma from the wet fit dropped "
                            "(stray edges)")
        else:
            skipped("outliers", f"no point more than {OUTLIER_MADS:g} robust sigma from the wet fit")
        fit, fits = select_model(clean, systematics=systematics, **kw)
        if model != "auto":
            fit = fits[model]
            fits = {model: fit}
    fit_warnings = sorted({f"{w.category.__name__}: {w.message}" for w in caught})
    for msg in fit_warnings:
        log.warning("fit: %s", msg)
    if systematics is not None and systematics.rms_limit is not None:
        rms = float(np.sqrt(np.mean(np.square(fit.residuals)))) if fit.n_points else math.nan
        if rms > systematics.rms_limit:
            msg = (f"the profiles scatter about the fitted curve by {rms:.3g} {unit} RMS, more than "
                   f"{systematics.rms_limit:.3g} {unit} (about {RMS_LIMIT_PX:g} px): the surface extraction has "
                   "probably gone wrong (tilt, stray edges); these numbers are not reliable")
            log.warning(msg)
            fits = {k: dataclasses.replace(f, info={**f.info, "flags": [*f.info.get("flags", []), msg]})
                    for k, f in fits.items()}
            fit = fits[fit.model] if fit.model in fits else fit
    sel = fit.selection or {}
    stat = fit.info.get("budget", {}).get("statistical", {}).get("method", "?")
    ran("fit", f"model {model}, {fit.n_points} points in {len(fit.groups)} profile(s); verdict "
               f"{sel.get('chosen')} ({sel.get('reasons', '')}); ci95 = total error budget, statistical part: {stat}")
    gamma = float(fit.params["gamma"].value)
    if bin_width is None:
        bin_width = grain_size / 2 if grain_size is not None else float(df["h"].max()) / 50.0
    deviation = deviation_from_fit(table, fit, bin_width=bin_width, by="side")
    ran("average", f"delta(h) = x - (h_m - h)/gamma with the fitted gamma = {gamma:.4g} and per-frame h_m, "
                   f"bins of {bin_width:.3g} {unit}")
    aligned_table = ProfileTable(aligned.reset_index(drop=True), dict(table.meta))
    return {"alignment": alignment, "aligned": aligned_table, "fit": fit, "fits": fits, "deviation": deviation,
            "fit_warnings": fit_warnings}


def run_analyze(
    source: str | Path,
    scene: Scene,
    out_dir: str | Path,
    *,
    options: ExtractOptions | None = None,
    model: str = "auto",
    bin_width: float | None = None,
    progress: Callable[[int], None] | None = None,
    resume: bool = False,
    checkpoint_every: int | None = None,
) -> dict[str, Any]:
    """:func:`run_profiles` plus alignment, fit and averaging: adds ``alignment.csv``,
    ``profiles_aligned.csv``, ``fit.json`` (``FitResult.summary()``: the chosen model, ci95 = total
    budget, ``selection``), ``fit_dry.json`` and ``fit_wet.json`` (``auto``) and ``deviation.csv``.

    The budget's systematics come from the run (:func:`analysis_systematics`): the base line's
    uncertainty, the scene's ``px_per_cm_rel_uncertainty``, the h-window's lower end (fitted from
    :data:`HMIN_PX` above the base; 9 and 12 px tried).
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
        systematics = analysis_systematics(scene, record.extra.get("base"))
        systematics = with_edge_spread(source, scene, options or ExtractOptions(), pr, systematics, record)
        record.extra.setdefault("budget", {})["systematics"] = systematics.to_dict()
        res = analyze_table(pr.table, model=model, bin_width=bin_width, grain_size=scene.material.grain_size_cm,
                            apex=apex, record=record, systematics=systematics)
    write_table(res["alignment"], out / "alignment.csv", meta={"units": {"shift_cm": "cm", "residual_rms_cm": "cm"},
                                                               "sign": "shift = displacement from the reference "
                                                                       "(first) frame, positive away from the axis"})
    write_profiles(res["aligned"], out / "profiles_aligned.csv")
    write_table(res["deviation"], out / "deviation.csv", meta={"units": {"h": "cm", "mean": "cm", "std": "cm"}})
    write_json_atomic(out / "fit.json", res["fit"].summary())
    fit_files = ["fit.json"]
    if model == "auto":
        for name, f in res["fits"].items():
            write_json_atomic(out / f"fit_{name}.json", f.summary())
            fit_files.append(f"fit_{name}.json")
    record.extra["selection"] = res["fit"].selection
    write_table(res["fit"].residual_table(), out / "residuals.csv", meta={"units": {"h": "cm", "residual": "cm"}})
    record.extra["fit_warnings"] = res["fit_warnings"]
    record.extra["outputs"] = sorted({*record.extra.get("outputs", []), "alignment.csv", "profiles_aligned.csv",
                                      "deviation.csv", *fit_files, "residuals.csv"})
    record.write(out)
    res["profiles_run"] = pr
    return res
