"""What an input is and how its frames are measured: base line, tilt, pivot, fields and their order.

:func:`calibrate` reads whole frames from the start of an input until the base line is
found, and decides once for the input what the per-frame extraction
(:func:`pileimg.extraction.extract_profiles`) then applies to every frame:

* the **base** (the plate's line, px): the scene's ``base_y_px``; else detected in the
  empty-cell ``background`` image; else on up to :data:`BASE_FRAMES` whole frames with a heap
  on a visible plate (:func:`detect_base_on`), combined at their median apex column. When no
  frame shows a plate, :class:`~pileimg.errors.NoPlateError` names ``base_y_px``;
* the **tilt** decision: the points are rotated when the base is measurably tilted
  (:meth:`pileimg.geometry.BaseLine.measurably_tilted`) about the region of interest's middle
  column (the **pivot**);
* **fields**: whether each frame is analysed as its two fields, and which came first (scene,
  else the container, else the combing of the fields, :func:`pileimg.fields.field_motion`).

The result is a frozen :class:`Calibration`; the stages it decided are in
``Calibration.stages`` (a writer copies them into ``run.json``). Nothing is written here.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from pileimg._numeric import robust_std
from pileimg.camera import Undistorter
from pileimg.errors import InputError, NoHeapError, NoPlateError
from pileimg.extraction import ExtractOptions, as_frames, clipped_roi, frame_surface
from pileimg.fields import FieldMotion, field_motion
from pileimg.geometry import BaseLine, combine_base_lines
from pileimg.io.container import ContainerInfo, sar_mismatch
from pileimg.io.frames import Frame, FrameReader
from pileimg.plate import detect_base, detect_plate
from pileimg.probe import FrameTap, check_scene
from pileimg.scene import Scene
from pileimg.surface import DEFAULT_METHOD, extract_surface

__all__ = ["StageDecision", "log_stage", "Calibration", "calibrate", "detect_base_on", "load_background", "BASE_FRAMES",
           "SURFACE_BASE_SYSTEMATIC_PX"]

log = logging.getLogger(__name__)

#: Whole frames the base is detected on and averaged over (the plate does not move; noise does)
BASE_FRAMES = 5
#: Systematic error (px) added in quadrature to the stderr of a base from the surface's bare-plate
#: stretch: its sub-pixel edge was measured 0.010-0.012 px off on a plate brighter than the pile
#: (noise 3, blur 1, 24 px/cm), where the image's edge (detect_plate) is unbiased
SURFACE_BASE_SYSTEMATIC_PX = 0.012
#: Frames read at most for the field comparison once the base is known
_SCAN_LIMIT = 50


@dataclass(frozen=True)
class StageDecision:
    """A stage decided for a run: its name, whether it ran, and why (as ``run.json`` lists it).

    Attributes
    ----------
    name : str
        The stage (``"background"``, ``"base"``, ``"tilt"``, ...).
    ran : bool
        Whether it ran (else it was skipped).
    why : str
        The reason, in words.
    """

    name: str
    ran: bool
    why: str


def log_stage(name: str, ran: bool, why: str) -> StageDecision:
    """Log a stage decision at INFO (as ``stage NAME: ran (why)``) and return it.

    Parameters
    ----------
    name : str
        The stage.
    ran : bool
        Whether it ran (else it was skipped).
    why : str
        The reason, in words.

    Returns
    -------
    StageDecision
        The decision.
    """
    log.info("stage %s: %s (%s)", name, "ran" if ran else "skipped", why)
    return StageDecision(name, ran, why)


@dataclass(frozen=True, eq=False)
class Calibration:
    """The per-input decisions of the image pipeline (see :func:`calibrate`).

    Attributes
    ----------
    base : BaseLine
        The plate's line in frame coordinates (px).
    base_why : str
        Where the base came from.
    correct_tilt : bool
        Rotate the surface points about ``pivot_column`` into the base's frame.
    pivot_column : float or None
        Column (px) the tilt correction turns about: the middle of the region of interest.
    fields : bool
        Analyse each frame as its two fields.
    field_order : str
        ``"tff"`` or ``"bff"``: which field was captured first (sets the fields' times).
    frame_rate : float or None
        Frames/s (scene, else container); profile times stay in frames.
    base_apex_column : float or None
        Apex column (px) of the frames the base was detected on, where ``base.stderr_px`` holds.
    background : ndarray of shape (H, W), or None
        Empty-cell image (grey) subtracted from every frame.
    info : mapping
        ``run.json``'s ``video`` entry: container facts, the decisions and why, combing measured.
    stages : tuple of StageDecision
        The stages decided, in order.
    undistort : Undistorter or None
        Undoes the lens distortion of the scene's camera file on every frame before its
        surface is measured (:class:`pileimg.camera.Undistorter`); None without distortion.
    """

    base: BaseLine
    base_why: str
    correct_tilt: bool
    pivot_column: float | None
    fields: bool = False
    field_order: str = "tff"
    frame_rate: float | None = None
    base_apex_column: float | None = None
    background: np.ndarray | None = dataclasses.field(default=None, repr=False)
    info: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    stages: tuple[StageDecision, ...] = ()
    undistort: Undistorter | None = dataclasses.field(default=None, repr=False)

    def with_base(self, base: BaseLine, why: str, scene: Scene, *,
                  tilt_threshold_deg: float = ExtractOptions.tilt_threshold_deg) -> Calibration:
        """This calibration with another base (e.g. restored from a checkpoint), the tilt decided again.

        Parameters
        ----------
        base : BaseLine
            The new base line (px, frame coordinates).
        why : str
            Where the base came from (the ``base`` stage's reason).
        scene : Scene
            Its scale converts the slope to degrees.
        tilt_threshold_deg : float
            Smallest tilt corrected (degrees).

        Returns
        -------
        Calibration
            The ``base`` and ``tilt`` entries of ``stages`` replaced in place.
        """
        got = _base_stages(base, why, scene, tilt_threshold_deg)
        correct, new = got[0], {s.name: s for s in got[1:]}
        stages = tuple(new.pop(s.name) if s.name in new else s for s in self.stages) + tuple(new.values())
        return dataclasses.replace(self, base=base, base_why=why, correct_tilt=correct, stages=stages)

    def base_record(self, scene: Scene) -> dict[str, Any]:
        """``run.json``'s ``base`` block.

        Parameters
        ----------
        scene : Scene
            Its scale converts the slope to degrees.

        Returns
        -------
        dict
            intercept_px, slope, slope_ci95, source, n_points, tilt_deg, residual_rms_px,
            stderr_px (with systematic_px, its systematic allowance, in quadrature), stderr_column_px
            (px; None where unknown), tilt_corrected.
        """
        b = self.base

        def num(v: float) -> float | None:
            return None if not math.isfinite(v) else v

        return {
            "intercept_px": b.intercept_px, "slope": b.slope, "slope_ci95": list(b.slope_ci),
            "source": b.source, "n_points": b.n_points,
            "tilt_deg": b.tilt_deg(scene.px_per_cm_x, scene.px_per_cm_y),
            "residual_rms_px": num(b.residual_rms_px), "stderr_px": num(b.stderr_px),
            "stderr_column_px": num(b.stderr_column_px), "systematic_px": b.systematic_px,
            "tilt_corrected": self.correct_tilt,
        }


def _base_stages(base: BaseLine, why: str, scene: Scene, threshold: float) -> tuple[Any, ...]:
    """``(correct_tilt, base stage, tilt stage)`` of a base line."""
    ppx, ppy = scene.px_per_cm_x, scene.px_per_cm_y
    first = log_stage("base", True, why)
    tilt = base.tilt_deg(ppx, ppy)
    if base.source == "scene":
        return False, first, log_stage("tilt", False, "base_y_px from the scene is a horizontal line")
    if base.measurably_tilted(ppx, ppy, threshold_deg=threshold):
        lo, hi = (math.degrees(math.atan(s * ppx / ppy)) for s in base.slope_ci)
        return True, first, log_stage("tilt", True, f"base tilted by {tilt:.3f} deg (95% CI {lo:.3f}..{hi:.3f}) > "
                                                 f"{threshold} deg: surface points rotated")
    return False, first, log_stage("tilt", False, f"base tilt {tilt:.3f} deg not measurable (95% CI includes 0 or "
                                               f"|tilt| <= {threshold} deg)")


def _static_stages(scene: Scene, background: np.ndarray | None) -> list[StageDecision]:
    """The stages decided by the scene alone."""
    sc = scene.scene
    out = [log_stage("background", True, f"scene names background = {sc.background!r}: subtracted from every frame")
           if background is not None else log_stage("background", False, "scene names no background image")]
    out.append(log_stage("roi", True, f"scene gives roi = {list(sc.roi)}") if sc.roi is not None
               else log_stage("roi", False, "scene gives no roi: whole frame"))
    for side in ("left", "right"):
        out.append(log_stage(f"side:{side}", side in scene.sides, f"sides = {list(scene.sides)}"
                          if side in scene.sides else f"sides = {list(scene.sides)} does not ask for it"))
    return out


def load_background(scene: Scene) -> np.ndarray | None:
    """The scene's empty-cell image.

    Parameters
    ----------
    scene : Scene
        The scene; its ``background`` names the image file.

    Returns
    -------
    ndarray of uint8, shape (H, W), or None
        Grey pixels; None when the scene names no ``background``.

    Raises
    ------
    InputError
        The scene names a file that does not exist.
    """
    path = scene.background_path
    if path is None:
        return None
    if not path.is_file():
        raise InputError(f"background image {path} (from the scene) does not exist")
    return next(iter(FrameReader(path, gray=True))).image


def _base_from_background(scene: Scene, background: np.ndarray | None) -> tuple[BaseLine, str] | None:
    """The base in the empty-cell image (the plate is its only edge), when the scene leaves it open."""
    if background is None or scene.scene.base_y_px is not None:
        return None
    try:
        base = detect_plate(background, roi=scene.scene.roi)
    except InputError as exc:
        log.info("base not found in the background image (%s); trying the first frame", exc)
        return None
    return base, (f"base_y_px absent: detected in the background image ({base.n_points} plate points, "
                  f"y = {base.intercept_px:.2f} + {base.slope:.5f} x px)")


def _plate_then_surface(image: np.ndarray, scene: Scene, first: BaseLine, *, method: str,
                        background: np.ndarray | None) -> tuple[BaseLine | None, str, float]:
    """The base from the plate's edge *first*, refitted without the heap's columns (see :func:`detect_base_on`)."""
    width = image.shape[1]
    nan = float("nan")
    roi = clipped_roi(scene, image.shape)
    try:
        surf = frame_surface(image, scene, method=method, base_rows=np.asarray(first.y_at(np.arange(width)), float),
                             background=background)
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
        plain = frame_surface(image, scene, method=method, background=background)
        alt = detect_base(plain.columns, plain.y, plain.valid, at_column=apex)
    except InputError:
        alt = None
    if alt is not None:
        # the surface's sub-pixel edge is biased on some plates: a systematic term
        alt = dataclasses.replace(alt, stderr_px=math.hypot(alt.stderr_px, SURFACE_BASE_SYSTEMATIC_PX),
                                  systematic_px=SURFACE_BASE_SYSTEMATIC_PX)
    if alt is not None and math.isfinite(alt.stderr_px) and alt.stderr_px < base.stderr_px:
        gap = abs(float(alt.y_at(apex)) - float(base.y_at(apex)))
        if gap <= 3.0 * math.hypot(alt.stderr_px, base.stderr_px) + 0.05 and abs(alt.slope - base.slope) < 0.002:
            base, how = alt, "bare-plate stretch of the surface, agreeing with the plate edge"
    return base, how, apex


def detect_base_on(image: np.ndarray, scene: Scene, *, method: str = DEFAULT_METHOD,
                   background: np.ndarray | None = None) -> tuple[BaseLine | None, str, float]:
    """Detect the base on one whole frame.

    The plate's edge is found in the image (:func:`pileimg.plate.detect_plate`), then fitted
    again without the columns where the heap (its surface measured on that line) lies on it;
    where the image shows no such edge, the flat bare-plate stretch of the heap's surface
    (:func:`pileimg.plate.detect_base`) is tried.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        A whole grey frame.
    scene : Scene
        Region of interest, brightness and grain size of the input.
    method : str
        Sub-pixel method of the surface.
    background : ndarray, shape (H, W), optional
        Empty-cell image, subtracted before the surface is measured.

    Returns
    -------
    (base, how, apex_column)
        ``base`` None when not found, and then ``how`` says why; ``apex_column`` in px.
    """
    try:
        first = detect_plate(image, roi=clipped_roi(scene, image.shape))
    except InputError as exc:
        first, plate_why = None, str(exc)
    if first is not None:
        return _plate_then_surface(image, scene, first, method=method, background=background)
    try:
        surf = frame_surface(image, scene, method=method, background=background)
        v = surf.valid
        apex = float(surf.columns[v][np.argmin(surf.y[v])])
        base = detect_base(surf.columns, surf.y, surf.valid)
    except NoHeapError as exc:
        return None, f"no heap above a plate yet ({exc})", float("nan")
    except InputError as exc:
        return None, f"{plate_why}; from the surface: {exc}", float("nan")
    return base, "bare-plate stretch of the surface", apex


def _combined_base(found: list[tuple[BaseLine, int, str, float]]) -> tuple[BaseLine, str, float]:
    """The base from detections ``(base, frame, how, apex column)`` on one or more frames, combined by
    :func:`pileimg.geometry.combine_base_lines` at their median apex column; with its why and that column."""
    apex = float(np.median([f[3] for f in found]))
    base = combine_base_lines([f[0] for f in found], at_column=apex)
    if base.n_points < 60 * len(found):
        log.warning("base detected from only %d bare-plate columns (residual %.2f px): heights may be "
                    "off by a fraction of a pixel; give base_y_px in the scene for accuracy",
                    base.n_points, base.residual_rms_px)
    frames = ", ".join(str(f[1]) for f in found)
    hows = sorted({f[2] for f in found})
    why = (f"base_y_px absent: detected on frame(s) {frames} ({'; '.join(hows)}, {base.n_points} columns, "
           f"y = {base.intercept_px:.2f} + {base.slope:.5f} x px, +-{base.stderr_px:.3f} px at the apex column "
           f"{apex:.0f})")
    return base, why, apex


def _container_facts(scene: Scene, cinfo: ContainerInfo | None, source: str) -> tuple[dict[str, Any], float | None]:
    """``run.json``'s container facts (sample aspect ratio check, frame rate, time stamps) and the frame rate."""
    sc = scene.scene
    info: dict[str, Any] = {}
    if cinfo is not None:
        info["container"] = cinfo.to_dict()
        sar = cinfo.sar
        bad = None if sar is None else sar_mismatch(scene.px_per_cm_x, scene.px_per_cm_y, sar)
        if sar is not None and bad is not None:
            n, d = cinfo.sample_aspect_ratio  # type: ignore[misc]
            msg = (f"the scene's px_per_cm_y / px_per_cm_x = {scene.px_per_cm_y:g} / {scene.px_per_cm_x:g} = "
                   f"{scene.px_per_cm_y / scene.px_per_cm_x:.4f} contradicts the container's sample aspect "
                   f"ratio {n}:{d} = {sar:.4f}: for these pixels px_per_cm_x should be "
                   f"{scene.px_per_cm_y / sar:.4g} if px_per_cm_y = {scene.px_per_cm_y:g} is right; slopes "
                   f"(gamma) will be off by about {100 * (1 / (1 + bad) - 1):+.1f} %")
            log.warning("%s: %s", source, msg)
            info["sar_warning"] = msg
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
    return info, rate


def _motion_sign(prev: np.ndarray, cur: np.ndarray, base: np.ndarray) -> float:
    """Sign of the surface's motion between two frames' top fields (< 0: rising), 0 when unclear."""
    ok = np.isfinite(prev) & np.isfinite(cur) & (base - prev > 6) & (base - cur > 6)
    if ok.sum() < 20:
        return 0.0
    d = cur[ok] - prev[ok]
    med = float(np.median(d))
    se = 1.2533 * robust_std(d) / math.sqrt(ok.sum() / 4.0)
    return float(np.sign(med)) if abs(med) > max(0.3, 5 * se) else 0.0


@dataclass
class _Scan:
    """What the whole frames read for the calibration showed."""

    known: tuple[BaseLine, str] | None  # base from the scene or the background
    found: list[tuple[BaseLine, int, str, float]] = dataclasses.field(default_factory=list)
    motions: list[FieldMotion] = dataclasses.field(default_factory=list)
    signs: list[float] = dataclasses.field(default_factory=list)
    prev_top: np.ndarray | None = None
    scanned: int = 0
    first_found: int = -1
    first_reason: str | None = None
    width: int = 0

    def base_done(self) -> bool:
        return self.known is not None or len(self.found) >= BASE_FRAMES or bool(
            self.found and self.scanned - self.first_found >= 10)


def _measure_fields(img: np.ndarray, scene: Scene, scan: _Scan) -> None:
    """Compare the two fields of a frame with a heap (combing), and the top surface with the last frame's."""
    base = scan.known[0] if scan.known is not None else scan.found[0][0]
    rows = np.asarray(base.y_at(np.arange(img.shape[1])), dtype=float)
    try:
        m = field_motion(img, heap_brighter=scene.heap_is_brighter, base_rows=rows, roi=scene.scene.roi,
                         grain_px=scene.grain_px)
    except InputError:
        scan.prev_top = None
        return
    scan.motions.append(m)
    try:
        top = extract_surface(img, heap_brighter=scene.heap_is_brighter, roi=clipped_roi(scene, img.shape),
                              base_y=rows, grain_px=scene.grain_px)
        cur: np.ndarray | None = np.full(img.shape[1], np.nan)
        cur[top.columns[top.valid]] = top.y[top.valid]  # type: ignore[index]
    except InputError:
        cur = None
    if scan.prev_top is not None and cur is not None:
        scan.signs.append(_motion_sign(scan.prev_top, cur, rows))
    scan.prev_top = cur


def _scan(frames: Iterable[Frame], scene: Scene, scan: _Scan, *, measure: bool, method: str,
          background: np.ndarray | None) -> None:
    """Read whole frames until the base is found and (when *measure*) up to 3 frames' fields compared."""
    for frame in frames:
        scan.scanned += 1
        img = frame.image
        scan.width = img.shape[1]
        if scan.known is None and len(scan.found) < BASE_FRAMES:
            b, why, apex = detect_base_on(img, scene, method=method, background=background)
            if b is not None:
                scan.found.append((b, frame.index, why, apex))
                scan.first_found = scan.scanned if scan.first_found < 0 else scan.first_found
            else:
                scan.first_reason = scan.first_reason or f"frame {frame.index}: {why}"
        if scan.base_done() and (not measure or len(scan.motions) >= 3 or scan.scanned > _SCAN_LIMIT):
            break
        if not (scan.known is not None or scan.found) or not measure or len(scan.motions) >= 3:
            continue
        _measure_fields(img, scene, scan)
        if scan.scanned > _SCAN_LIMIT:
            break


def _motion_order(motions: list[FieldMotion], signs: list[float]) -> tuple[bool, str | None]:
    """Whether the frames comb, and the field order that the motion implies (the later field sees the
    surface further along), None when it does not tell."""
    combed = [m for m in motions if m.combed]
    comb_seen = bool(motions) and len(combed) * 2 > len(motions)
    if comb_seen and signs and any(signs):
        g = float(np.sign(sum(signs)))
        d = float(np.median([m.median_px for m in combed]))
        if g != 0:
            return comb_seen, "tff" if np.sign(d) == g else "bff"
    return comb_seen, None


def _decide_fields(scene: Scene, cinfo: ContainerInfo | None, comb_seen: bool, comb_txt: str, source: str,
                   info: dict[str, Any]) -> tuple[bool, str]:
    """Whether to analyse fields, and why (scene, else container, else combing); warns on contradictions."""
    sc = scene.scene
    if sc.interlaced is True:
        return True, "scene sets interlaced = true"
    if sc.interlaced is False:
        if comb_seen:
            log.warning("%s: the scene says interlaced = false, but the two fields of the frames differ by %s "
                        "frame rows (median over the heap): the frames comb; set interlaced = true (or drop the "
                        "key) to analyse the fields", source, comb_txt)
            info["comb_warning"] = f"frames comb ({comb_txt} frame rows) although the scene says interlaced = false"
        return False, "scene sets interlaced = false"
    if cinfo is not None and cinfo.interlaced is not None:
        fields = bool(cinfo.interlaced)
        why = (f"container flags the stream {cinfo.field_order} ({cinfo.field_order_source}; "
               f"{cinfo.interlaced_frames} of {cinfo.frames_probed} frames flagged interlaced)")
        if not fields and comb_seen:
            log.warning("%s: the container says progressive, but the two fields of the frames differ by %s frame "
                        "rows (median over the heap): interlaced footage stored as progressive? Set interlaced = "
                        "true in the scene to analyse the fields", source, comb_txt)
            info["comb_warning"] = f"frames comb ({comb_txt} frame rows) although the container says progressive"
        return fields, why
    return comb_seen, (f"interlaced unset and the container does not say: the fields' surfaces differ by {comb_txt} "
                       f"frame rows ({'combing' if comb_seen else f'no combing: below {0.5} px or not significant'})")


def _decide_order(scene: Scene, cinfo: ContainerInfo | None, motion_order: str | None) -> tuple[str, str]:
    """Which field came first, and why (scene, else container, else the heap's motion, else top)."""
    sc = scene.scene
    if sc.field_order is not None:
        return {"top": "tff", "bottom": "bff"}[sc.field_order], f"scene sets field_order = {sc.field_order!r}"
    if cinfo is not None and cinfo.field_order in ("tff", "bff"):
        return cinfo.field_order, f"container: {cinfo.field_order} ({cinfo.field_order_source})"
    if motion_order is not None:
        return motion_order, "from the direction the heap moves between frames and between fields"
    return "tff", "nothing says: top field first assumed"


def _fields_plan(scene: Scene, cinfo: ContainerInfo | None, scan: _Scan, source: str,
                 info: dict[str, Any]) -> tuple[bool, str, StageDecision]:
    """Fields, their order and the ``deinterlace`` stage, from the scene, the container and the scan."""
    comb_seen, motion_order = _motion_order(scan.motions, scan.signs)
    info["field_motion_px"] = [{"median_px": m.median_px, "stderr_px": m.stderr_px, "n_columns": m.n_columns}
                               for m in scan.motions]
    comb_txt = (", ".join(f"{m.median_px:+.2f}+-{m.stderr_px:.2f}" for m in scan.motions) or "no frame with a heap")
    info["field_order_from_motion"] = motion_order
    fields, why = _decide_fields(scene, cinfo, comb_seen, comb_txt, source, info)
    order, order_why = _decide_order(scene, cinfo, motion_order)
    if fields and motion_order is not None and motion_order != order:
        log.warning("%s: field order %s (%s) contradicts the motion of the heap, which shows %s first", source,
                    order, order_why, "the top field" if motion_order == "tff" else "the bottom field")
        info["field_order_warning"] = f"{order} ({order_why}) but the motion shows {motion_order}"
    stage = (log_stage("deinterlace", True, f"{why}: each frame analysed as its two fields, {order} ({order_why})")
             if fields else log_stage("deinterlace", False, why))
    info.update({"fields": fields, "fields_why": why, "field_order": order if fields else None,
                 "field_order_why": order_why if fields else None, "frames_scanned_for_base": scan.scanned})
    return fields, order, stage


def _pivot(scene: Scene, width: int) -> float | None:
    """The tilt correction's pivot: the mean column of the region of interest (px); None without frames."""
    if width == 0:
        return None
    roi = scene.scene.roi
    x0, x1 = (0, width) if roi is None else (roi[0], min(roi[2], width))
    return float(np.mean(np.arange(x0, x1)))


def calibrate(frames: Iterable[Frame | np.ndarray], scene: Scene, *, options: ExtractOptions | None = None,
              container: ContainerInfo | None = None, background: np.ndarray | None = None,
              source: str = "input") -> Calibration:
    """Decide base line, tilt, pivot, fields and field order of one input from its first whole frames.

    Parameters
    ----------
    frames : iterable of ndarray of shape (H, W), or of whole-frame Frame
        Grey frames from the start of the input; read only until the base is found and up to
        three frames' fields compared (at most about 50).
    scene : Scene
        Scale, brightness, region of interest, base and field settings of the input.
    options : ExtractOptions, optional
        Sub-pixel method (of the base detection) and the tilt threshold.
    container : ContainerInfo, optional
        What the video container says (:func:`pileimg.io.container.probe_container`): field
        order, sample aspect ratio, frame rate.
    background : ndarray of shape (H, W), optional
        Empty-cell image; default: the scene's ``background`` (:func:`load_background`).
    source : str
        Name of the input in messages.

    Returns
    -------
    Calibration

    Raises
    ------
    NoPlateError
        No frame shows the plate (give ``base_y_px``).
    InputError
        The scene's background is missing.

    Examples
    --------
    >>> from pileimg.scene import scene_from_mapping
    >>> from pileimg.synthetic import HeapScene, render_sequence
    >>> hs = HeapScene(width=320, height=200, h_m_cm=3.0, base_y_px=180.0, apex_x_px=160.0, tilt_deg=2.0)
    >>> frames = [img for img, _ in render_sequence(hs, [0.0], seed=0)]
    >>> scene = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter"}})
    >>> cal = calibrate(frames, scene)
    >>> round(cal.base.tilt_deg(40.0, 40.0), 1), cal.correct_tilt, cal.fields
    (-2.0, True, False)
    """
    opts = options or ExtractOptions()
    if background is None:
        background = load_background(scene)
    undistort, und_stage = _undistort_plan(scene)
    if undistort is not None and background is not None:
        background = undistort.apply(background)
    stages = [*_static_stages(scene, background), und_stage]
    sb = scene.scene.base_y_px
    known = ((BaseLine.horizontal(sb), f"base_y_px = {sb} from the scene") if sb is not None
             else _base_from_background(scene, background))
    info, rate = _container_facts(scene, container, source)
    sc = scene.scene
    need_comb = sc.interlaced is not True and not (sc.interlaced is None and container is not None
                                                   and container.interlaced is not None)
    scan = _Scan(known=known)
    tap = FrameTap(as_frames(frames), undistort)
    _scan(tap, scene, scan, measure=sc.interlaced is not False or need_comb, method=opts.method,
          background=background)
    if known is not None:
        base, why, apex = known[0], known[1], None
    elif scan.found:
        base, why, apex = _combined_base(scan.found)
    else:
        check_scene(tap.images, scene, source=source)  # a contradiction names the cause better
        raise NoPlateError(f"{source}: no frame of the {scan.scanned} read shows the plate, so the base cannot be found "
                         f"(give base_y_px in the scene{'; ' + scan.first_reason if scan.first_reason else ''})")
    correct, *base_st = _base_stages(base, why, scene, opts.tilt_threshold_deg)
    fields, order, deint = _fields_plan(scene, container, scan, source, info)
    info["scene_warnings"] = _check(tap, scene, base, scan, opts.method, background, source)
    return Calibration(base=base, base_why=why, correct_tilt=correct, pivot_column=_pivot(scene, scan.width),
                       fields=fields, field_order=order, frame_rate=rate, base_apex_column=apex,
                       background=background, info=info, stages=(*stages, *base_st, deint), undistort=undistort)


def _undistort_plan(scene: Scene) -> tuple[Undistorter | None, StageDecision]:
    """The lens correction the scene's camera file asks for, and its stage."""
    cam = scene.camera
    if cam is None:
        return None, log_stage("undistort", False, "scene names no camera file")
    if not cam.has_distortion:
        return None, log_stage("undistort", False, f"camera file ({cam.method}) has no lens distortion")
    return Undistorter(cam), log_stage(
        "undistort", True, f"camera file ({cam.method} {cam.source}): lens distortion up to "
                           f"{cam.max_distortion_px:.2f} px undone on every frame before its surface is measured")


def _check(tap: FrameTap, scene: Scene, base: BaseLine, scan: _Scan, method: str, background: np.ndarray | None,
           source: str) -> list[str]:
    """:func:`pileimg.probe.check_scene` on the frames read, with the plate detected where the scene gives it."""
    detected, at = None, None
    if scene.scene.base_y_px is not None and tap.images:
        roi = scene.scene.roi  # the plate may lie below a roi that cuts it off: look at every row
        bare = dataclasses.replace(scene, scene=dataclasses.replace(
            scene.scene, base_y_px=None, roi=None if roi is None else (roi[0], 0, roi[2], tap.images[-1][1].shape[0])))
        detected, _, at = detect_base_on(tap.images[-1][1], bare, method=method, background=background)
    return check_scene(tap.images, scene, base=detected or base, detected_base=detected, detected_at=at,
                       motions=scan.motions, source=source)
