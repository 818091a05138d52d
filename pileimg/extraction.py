"""Surface and profiles of each frame, streamed: the per-frame half of the image pipeline.

:func:`extract_profiles` takes any iterable of frames (grey arrays or
:class:`pileimg.io.frames.Frame` objects) and a :class:`pileimg.calibration.Calibration`
and yields one :class:`FrameResult` per frame (per field, for interlaced input), in the
style of trackpy's ``batch``: nothing is written, nothing is kept, memory does not grow
with the length of the input. A frame in which no heap is found gives
``status = "skipped"`` with the reason; it never raises for that.

Writing the results (tables, checkpoints, ``run.json``) is :mod:`pileimg.runs.profiles`'s job.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from pileimg.errors import InputError
from pileimg.fields import field_time
from pileimg.geometry import TILT_THRESHOLD_DEG, find_apex, split_sides, to_base_frame
from pileimg.io.frames import Frame
from pileimg.profiles import ProfileTable
from pileimg.scene import Scene
from pileimg.surface import DEFAULT_METHOD, SUBPIXEL_METHODS, Surface, extract_surface, subtract_background

if TYPE_CHECKING:
    from pileimg.calibration import Calibration

__all__ = ["ExtractOptions", "FrameResult", "extract_profiles", "extract_frame", "frame_surface", "as_frames",
           "clipped_roi", "profile_table"]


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
    min_ok_fraction : float
        A run in which fewer than this fraction of the selected frames (fields) give profiles
        fails (:class:`~pileimg.errors.InputError`), naming the reasons.
    """

    method: str = DEFAULT_METHOD
    h_min_px: float = 1.0
    apex_method: str = "lines"
    tilt_threshold_deg: float = TILT_THRESHOLD_DEG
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


@dataclass(frozen=True)
class FrameResult:
    """What one frame (or field) gave.

    Attributes
    ----------
    frame : int
        Frame index in the input.
    field : int or None
        None for a whole frame; 0 = top field, 1 = bottom field.
    time : float
        Capture time in frames (a field is half a frame: :func:`pileimg.fields.field_time`).
    status : str
        ``"ok"`` or ``"skipped"``.
    reason : str
        Why a frame was skipped (empty when ``"ok"``).
    surface : Surface or None
        The surface in frame coordinates (px; frame rows also for a field).
    profiles : dict
        Side -> ``(h, x)``, arrays of shape (n,) in cm, x from the frame's apex axis.
    apex_u_cm, h_apex_cm : float
        Apex position along the base and its height (cm); NaN when not found.
    image : ndarray or None
        The frame's (field's) pixels, shape (H, W), for writers that keep a picture.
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
    image: np.ndarray | None = dataclasses.field(default=None, repr=False, compare=False)

    def profile_rows(self, sample: str) -> list[pd.DataFrame]:
        """The frame's rows of a profile table.

        Parameters
        ----------
        sample : str
            The sample's name, written into every row.

        Returns
        -------
        list of DataFrame
            One per side with points: sample, time, side, h, x (cm).
        """
        return [pd.DataFrame({"sample": sample, "time": self.time, "side": side, "h": hh, "x": xx})
                for side, (hh, xx) in self.profiles.items() if hh.size]

    @property
    def ok(self) -> bool:
        """Whether the frame gave profiles."""
        return self.status == "ok"

    def row(self) -> dict[str, Any]:
        """The frame's line of ``frames.csv``.

        Returns
        -------
        dict
            frame, field (-1 for a whole frame), time, status, reason, n_valid, apex_u_cm,
            h_apex_cm (cm), touches_edge.
        """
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


def clipped_roi(scene: Scene, shape: tuple[int, ...]) -> tuple[int, int, int, int] | None:
    """The scene's region of interest clipped to frames of one size.

    Parameters
    ----------
    scene : Scene
        The scene; its ``roi`` (px, half-open), if any.
    shape : tuple of int
        ``(H, W, ...)`` of the frames (px).

    Returns
    -------
    (x0, y0, x1, y1) or None
        Columns ``x0:x1`` and rows ``y0:y1`` (px); None when the scene gives no roi.
    """
    roi = scene.scene.roi
    if roi is None:
        return None
    return roi[0], roi[1], min(roi[2], shape[1]), min(roi[3], shape[0])


def frame_surface(image: np.ndarray, scene: Scene, *, method: str = DEFAULT_METHOD, field: int | None = None,
                  base_rows: np.ndarray | float | None = None, background: np.ndarray | None = None) -> Surface:
    """The heap's surface in one frame or field, with the scene's background and region of interest.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey pixels of a whole frame, or of one field (then ``H`` is half the frame's height).
    scene : Scene
        Brightness, region of interest and grain size.
    method : str
        Sub-pixel method (:data:`pileimg.surface.SUBPIXEL_METHODS`).
    field : int or None
        Which field *image* is (0 top, 1 bottom), None for a whole frame.
    base_rows : float or ndarray of shape (W,), optional
        Base line in frame rows (px); converted to field rows for a field.
    background : ndarray, shape (2 H, W) or (H, W), optional
        Empty-cell image of whole frames, subtracted first.

    Returns
    -------
    Surface
        In frame coordinates (a field's rows are mapped to ``2 y + field``).

    Raises
    ------
    InputError
        No heap edge in the image.
    """
    img: np.ndarray = image
    heap_brighter = scene.heap_is_brighter
    if background is not None:
        bg = background if field is None else background[field::2]
        img = subtract_background(image, bg, heap_brighter=heap_brighter)
        heap_brighter = True
    base_f = base_rows
    roi: tuple[int, int, int, int] | None
    if field is not None:
        roi = _field_roi(scene.scene.roi, field, img.shape[:2])
        if base_rows is not None:
            base_f = (np.asarray(base_rows, dtype=float) - field) / 2.0
    else:
        roi = clipped_roi(scene, img.shape)
    surf = extract_surface(img, heap_brighter=heap_brighter, method=method, roi=roi, base_y=base_f,
                           grain_px=scene.grain_px)
    if field is not None:
        surf = dataclasses.replace(surf, y=2.0 * surf.y + field)
    return surf


def _base_rows(cal: Calibration, width: int) -> np.ndarray | float:
    if cal.base.slope == 0.0:
        return float(cal.base.intercept_px)
    return np.asarray(cal.base.y_at(np.arange(width)), dtype=float)


def extract_frame(frame: Frame, scene: Scene, calibration: Calibration, *,
                  options: ExtractOptions | None = None) -> FrameResult:
    """Surface, base frame, apex and sides of one frame (or field).

    Parameters
    ----------
    frame : Frame
        A whole frame (``field`` None) or one field; grey pixels, shape (H, W).
    scene : Scene
        Scale (px per cm), brightness, region of interest, sides.
    calibration : Calibration
        Base line, tilt decision, pivot and field order of the input.
    options : ExtractOptions, optional
        Sub-pixel method, h_min and apex method; default :class:`ExtractOptions`.

    Returns
    -------
    FrameResult
        ``status = "skipped"`` with the reason when the frame shows no heap.

    Raises
    ------
    InputError
        The calibration's background image, or its camera file, does not match the frame's size.

    Notes
    -----
    A calibration with a lens correction (``calibration.undistort``) undoes the distortion first.
    """
    opts = options or ExtractOptions()
    cal = calibration
    f = frame.field
    img = frame.image if cal.undistort is None else cal.undistort.apply(frame.image, field=f)
    res = FrameResult(frame=frame.index, field=f, time=field_time(frame.index, f, cal.field_order), image=img)
    if cal.background is not None:
        bg_shape = cal.background.shape if f is None else cal.background[f::2].shape
        if bg_shape != img.shape[:2]:
            raise InputError(f"background image is {bg_shape[1]}x{bg_shape[0]} px but the frames are "
                             f"{img.shape[1]}x{img.shape[0]} px")
    try:
        surf = frame_surface(img, scene, method=opts.method, field=f, base_rows=_base_rows(cal, img.shape[1]),
                             background=cal.background)
    except InputError as exc:
        return dataclasses.replace(res, status="skipped", reason=str(exc))
    res = dataclasses.replace(res, surface=surf)
    v = surf.valid
    if v.sum() < 10:
        return dataclasses.replace(res, status="skipped", reason=f"only {int(v.sum())} valid surface columns")
    u, h = to_base_frame(surf.columns[v], surf.y[v], base=cal.base, px_per_cm_x=scene.px_per_cm_x,
                         px_per_cm_y=scene.px_per_cm_y, correct_tilt=cal.correct_tilt,
                         pivot_column=cal.pivot_column)
    h_min = opts.h_min_px / scene.px_per_cm_y
    heap = h > h_min
    try:
        ua, ha = find_apex(u[heap], h[heap], method=opts.apex_method)
    except InputError as exc:
        return dataclasses.replace(res, status="skipped", reason=f"no heap above the base ({exc})")
    return dataclasses.replace(res, apex_u_cm=ua, h_apex_cm=ha,
                               profiles=split_sides(u, h, u_apex=ua, sides=scene.sides, h_min=h_min))


def as_frames(frames: Iterable[Frame | np.ndarray], *, fields: bool = False) -> Iterator[Frame]:
    """Frames of an iterable of arrays or :class:`Frame` objects.

    Parameters
    ----------
    frames : iterable of ndarray of shape (H, W), or of Frame
        An array gets its position in *frames* as its index.
    fields : bool
        Split whole frames into their two fields (rows ``0::2`` then ``1::2``); a
        :class:`Frame` that already is a field is passed on as it is.

    Yields
    ------
    Frame
    """
    for k, fr in enumerate(frames):
        frame = fr if isinstance(fr, Frame) else Frame(index=k, image=np.asarray(fr), field=None, source="")
        if fields and frame.field is None:
            for f in (0, 1):
                yield dataclasses.replace(frame, image=np.ascontiguousarray(frame.image[f::2]), field=f)
        else:
            yield frame


def extract_profiles(frames: Iterable[Frame | np.ndarray], scene: Scene, calibration: Calibration, *,
                     options: ExtractOptions | None = None, workers: int = 1,
                     chunk: int = 4, keep_images: bool = True) -> Iterator[FrameResult]:
    """Surface and profiles of each frame, one :class:`FrameResult` at a time.

    Parameters
    ----------
    frames : iterable of ndarray of shape (H, W), or of Frame
        Grey frames in capture order. Arrays are numbered by their position; whole frames of
        interlaced input (``calibration.fields``) are split into their two fields.
    scene : Scene
        Scale (px per cm), brightness, region of interest, sides.
    calibration : Calibration
        From :func:`pileimg.calibration.calibrate` on the same input.
    options : ExtractOptions, optional
        Sub-pixel method, h_min, apex method.
    workers : int
        Processes extracting chunks of frames: ``workers - 1`` worker processes (through shared
        memory: ``pileimg._parallel.map_arrays_ordered``), and this one, which reads the frames and
        extracts a chunk itself whenever the workers are all busy; 1: all in this process. The
        results are the same, bit for bit, and come in the same order.
    chunk : int
        Frames (fields) per task of a worker.
    keep_images : bool
        Give each result its frame's pixels (``FrameResult.image``); with workers that costs a
        copy per frame.

    Yields
    ------
    FrameResult
        One per frame, or two per frame (fields 0 then 1) for interlaced input.

    Examples
    --------
    >>> from pileimg.calibration import calibrate
    >>> from pileimg.scene import scene_from_mapping
    >>> from pileimg.synthetic import HeapScene, render_sequence
    >>> hs = HeapScene(width=320, height=200, h_m_cm=3.0, base_y_px=180.0, apex_x_px=160.0)
    >>> frames = [img for img, _ in render_sequence(hs, [0.0, 1.0], seed=0)]
    >>> scene = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter",
    ...                                       "base_y_px": 180.0}})
    >>> cal = calibrate(frames, scene)
    >>> results = list(extract_profiles(frames, scene, cal))
    >>> [(r.frame, r.status) for r in results]
    [(0, 'ok'), (1, 'ok')]
    >>> h, x = results[0].profiles["right"]
    >>> bool(abs(h.max() - 3.0) < 0.1)  # cm: the apex height
    True
    >>> from pileimg.analysis import analyze
    >>> res = analyze(profile_table(results), model="dry")
    >>> round(res.fit.params["gamma"].value, 2)  # HeapScene's default: the polenta heap
    0.98
    """
    opts = options or ExtractOptions()
    frames_in = as_frames(frames, fields=calibration.fields)
    if workers <= 1:
        for frame in frames_in:
            res = extract_frame(frame, scene, calibration, options=opts)
            yield res if keep_images else dataclasses.replace(res, image=None)
        return
    from pileimg._parallel import map_arrays_ordered

    items = ((f.image, (f.index, f.field, f.source)) for f in frames_in)
    # workers - 1 processes, and this one between reading frames when they are all busy
    for _, image, res in map_arrays_ordered(_extract_chunk, items, workers=workers - 1, chunk=chunk,
                                            args=(scene, calibration, opts), preload=WORKER_MODULES,
                                            copy_back=keep_images, local=True):
        yield dataclasses.replace(res, image=image) if keep_images else res


#: Modules the extraction's worker processes import as they start (``pileimg._parallel.start_workers``).
WORKER_MODULES = ("pileimg.extraction", "pileimg.calibration")  # the second: the chunks' Calibration


def _extract_chunk(images: list[np.ndarray], metas: list[tuple[int, int | None, str]], scene: Scene,
                   calibration: Calibration, options: ExtractOptions) -> list[FrameResult]:
    """A worker's share of :func:`extract_profiles`: the frames' results without their pixels."""
    out = []
    for img, (index, field_, source) in zip(images, metas):
        res = extract_frame(Frame(index=index, image=img, field=field_, source=source), scene, calibration,
                            options=options)
        out.append(dataclasses.replace(res, image=None))  # the pixels are the caller's already
    return out


def profile_table(results: Iterable[FrameResult], *, sample: str = "0",
                  meta: Mapping[str, Any] | None = None) -> ProfileTable | None:
    """The profiles of frame results as one table (cm; time in frames), for :func:`pileimg.analysis.analyze`.

    Parameters
    ----------
    results : iterable of FrameResult
        Skipped frames add nothing.
    sample : str
        The table's ``sample``.
    meta : mapping, optional
        Table metadata; default the units (h, x in cm, time in frames).

    Returns
    -------
    ProfileTable or None
        None when no frame gave profile points.
    """
    rows = [df for r in results if r.ok for df in r.profile_rows(sample)]
    if not rows:
        return None
    return ProfileTable(pd.concat(rows, ignore_index=True),
                        dict(meta) if meta is not None else {"units": {"h": "cm", "x": "cm", "time": "frame"}})
