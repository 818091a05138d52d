"""What the frames themselves say about the scene: the heap's brightness, the cell's walls, and
where a scene file contradicts them.

``pileimg init`` (:mod:`pileimg.draft`) writes its draft scene from these detections;
:func:`pileimg.calibration.calibrate` calls :func:`check_scene` once per input, so that a
scene that contradicts its frames is named in one line and either still gives the right
answer (a warning) or stops the run (:class:`~pileimg.errors.InputError`, exit 2), never
a silent wrong answer:

* ``heap_brightness`` against the frames: an error (the surface would be the background's);
* ``base_y_px`` far from the detected plate: an error beyond :data:`BASE_ERROR_PX` (and 5
  sigma), a warning beyond :data:`BASE_WARN_PX`;
* a ``roi`` that cuts the tail of a side the scene asks for, or that ends above the plate: an
  error (the profiles would lose their tail, or their foot); a ``roi`` below the apex: a
  warning (the apex is found from the flanks);
* ``interlaced = true`` on frames whose fields do not comb: a warning; each field is analysed
  as the frame's rows at half the vertical resolution, which stays right.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from pileimg._numeric import robust_std
from pileimg.errors import InputError
from pileimg.extraction import frame_surface
from pileimg.io.frames import Frame
from pileimg.scene import Scene

if TYPE_CHECKING:
    from pileimg.camera import Undistorter
    from pileimg.fields import FieldMotion
    from pileimg.geometry import BaseLine

__all__ = ["BrightnessGuess", "detect_heap_brightness", "detect_cell_walls", "roi_inside_walls", "FrameTap",
           "check_scene", "BASE_ERROR_PX", "BASE_WARN_PX", "ROI_WALL_MARGIN_PX"]

log = logging.getLogger(__name__)

#: A scene's ``base_y_px`` this far (px) from the plate detected in the frames, and 5 standard
#: uncertainties, stops the run.
BASE_ERROR_PX = 2.0
#: ... and this far draws a warning (the scene's value is used).
BASE_WARN_PX = 0.5
#: Columns kept free between the cell's walls and the region of interest (px).
ROI_WALL_MARGIN_PX = 4.0
#: A scene's assumed 1-sigma on a typed base row (px), as :data:`pileimg.analysis.SCENE_BASE_SIGMA_PX`.
_TYPED_BASE_SIGMA_PX = 0.3


@dataclass(frozen=True)
class BrightnessGuess:
    """The heap's brightness against the background, as the frame shows it.

    Attributes
    ----------
    heap_brightness : {"brighter", "darker"}
        The verdict.
    fraction : float
        Fraction of the heap's columns that agree (0.5..1).
    n_columns : int
        Columns whose first edge from the top lies above the plate (the heap's).
    why : str
        How it was found, in words.
    """

    heap_brightness: str
    fraction: float
    n_columns: int
    why: str


def _smooth(image: np.ndarray, sigma: float) -> np.ndarray:
    a = np.asarray(image, dtype=np.float32)
    if a.ndim == 3:
        a = np.asarray(cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_RGB2GRAY), dtype=np.float32)
    return np.asarray(cv2.GaussianBlur(a, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE), dtype=np.float32)


def detect_heap_brightness(image: np.ndarray, *, roi: tuple[int, int, int, int] | None = None
                           ) -> BrightnessGuess | None:
    """Whether the heap is brighter or darker than the background, from one frame with a heap.

    Down each column, the first lasting change from the top rows' level (the background) is
    the background's edge with whatever lies below it: the heap, in the columns where that
    edge lies well above the lowest such edges (the plate, beyond the heap's tails). The sign
    of the change there, in most of those columns, is the answer.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        A whole frame (grey or RGB), the heap below the top rows.
    roi : (int, int, int, int), optional
        ``x0, y0, x1, y1`` (px): only these columns and rows are looked at (keep walls out).

    Returns
    -------
    BrightnessGuess or None
        None when the frame does not tell (no heap above a plate, or the columns disagree).
    """
    img = _smooth(image, 2.0)
    if roi is not None:
        x0, y0, x1, y1 = roi
        img = img[max(0, y0):max(0, y1), max(0, x0):max(0, x1)]
    h, w = img.shape
    if h < 16 or w < 16:
        return None
    n_top = max(3, h // 40)
    top = np.median(img[:n_top], axis=0)
    span = float(np.percentile(img, 99) - np.percentile(img, 1))
    noise = robust_std(np.diff(img[:n_top], axis=1), about=0.0) if w > 1 else 0.0
    thr = max(0.2 * span, 6.0 * noise, 5.0)
    dev = img - top[None, :]
    exceed = np.abs(dev) > thr
    run = exceed[:-4] & exceed[1:-3] & exceed[2:-2] & exceed[3:-1] & exceed[4:]
    has = run.any(axis=0)
    if has.sum() < max(10, 0.1 * w):
        return None
    first = np.argmax(run, axis=0)
    lowest = float(np.percentile(first[has], 90))
    heap = has & (first < lowest - max(10.0, 0.05 * h))
    if heap.sum() < max(10, 0.05 * w):
        return None
    cols = np.nonzero(heap)[0]
    sign = np.sign(dev[np.minimum(first[cols] + 4, h - 1), cols])
    frac_bright = float(np.mean(sign > 0))
    frac = max(frac_bright, 1.0 - frac_bright)
    if frac < 0.8:
        return None
    verdict = "brighter" if frac_bright > 0.5 else "darker"
    why = (f"detected: in {int(heap.sum())} columns the first edge below the background lies above the plate (the "
           f"heap's surface), and {100 * frac:.0f} % of them turn {verdict} there")
    return BrightnessGuess(verdict, frac, int(heap.sum()), why)


def detect_cell_walls(image: np.ndarray) -> tuple[float | None, float | None]:
    """The inner faces of the cell's side walls: vertical edges present on every row.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        A whole frame.

    Returns
    -------
    (left, right) : float or None
        Columns (px, between pixel centres) of the innermost steady vertical edge (a peak of
        the median horizontal gradient over the rows) in the outer quarter on each side; None
        where there is none.
    """
    img = _smooth(image, 1.0)
    gx = np.abs(np.diff(img, axis=1))  # boundary j + 0.5
    g = np.median(gx, axis=0)
    floor = float(np.median(g))
    thr = max(8.0 * floor + 2.0, 0.25 * float(g.max()))
    w = img.shape[1]
    peak = (g > thr) & (g >= np.roll(g, 1)) & (g >= np.roll(g, -1))
    strong = np.nonzero(peak)[0]
    left = strong[strong < w // 4]
    right = strong[strong >= w - w // 4 - 1]
    return (float(left.max()) + 0.5 if left.size else None, float(right.min()) + 0.5 if right.size else None)


def roi_inside_walls(image: np.ndarray) -> tuple[tuple[int, int, int, int] | None, str]:
    """A region of interest inside the cell's walls (:data:`ROI_WALL_MARGIN_PX` clear of them).

    Parameters
    ----------
    image : ndarray, shape (H, W)
        A whole frame.

    Returns
    -------
    roi, why
        ``(x0, 0, x1, H)`` (px, half-open) or None when no wall is found, and how it was found.
    """
    h, w = image.shape[:2]
    left, right = detect_cell_walls(image)
    if left is None and right is None:
        return None, "no cell walls found: the whole frame"
    x0 = 0 if left is None else int(math.ceil(left + ROI_WALL_MARGIN_PX))
    x1 = w if right is None else int(math.floor(right - ROI_WALL_MARGIN_PX))
    walls = ", ".join(f"{name} wall's inner face at x = {v:.1f} px" for name, v in (("left", left), ("right", right))
                      if v is not None)
    return (x0, 0, x1, h), f"detected: {walls} (steady vertical edges on every row); {ROI_WALL_MARGIN_PX:g} px kept clear"


class FrameTap:
    """Frames passed on (undistorted when a camera file asks for it), the last few kept for the checks.

    Parameters
    ----------
    frames : iterable of Frame
        Whole frames.
    undistort : Undistorter, optional
        Applied to each frame's image.
    keep : int
        Whole-frame images kept (the most recent ones).
    """

    def __init__(self, frames: Iterable[Frame], undistort: Undistorter | None = None, *, keep: int = 3) -> None:
        self._frames = frames
        self._undistort = undistort
        self._keep = keep
        self.images: list[tuple[int, np.ndarray]] = []

    def __iter__(self) -> Iterator[Frame]:
        for frame in self._frames:
            if self._undistort is not None:
                frame = dataclasses.replace(frame, image=self._undistort.apply(frame.image, field=frame.field))
            if frame.field is None:
                self.images = [*self.images[-(self._keep - 1):], (frame.index, frame.image)] if self._keep > 1 else [
                    (frame.index, frame.image)]
            yield frame


def _check_brightness(images: Sequence[tuple[int, np.ndarray]], scene: Scene, source: str) -> None:
    for index, img in reversed(images):
        guess = detect_heap_brightness(img, roi=scene.scene.roi)
        if guess is None:
            continue
        if guess.heap_brightness != scene.scene.heap_brightness:
            raise InputError(
                f"{source}: the scene says heap_brightness = {scene.scene.heap_brightness!r}, but frame {index} shows "
                f"the heap {guess.heap_brightness} than the background ({100 * guess.fraction:.0f} % of "
                f"{guess.n_columns} columns): set heap_brightness = {guess.heap_brightness!r}")
        return


def _check_base(scene: Scene, detected: BaseLine | None, at_column: float | None, source: str) -> str | None:
    sb = scene.scene.base_y_px
    if sb is None or detected is None:
        return None
    col = at_column if at_column is not None and math.isfinite(at_column) else 0.0
    row = float(detected.y_at(col))
    diff = sb - row
    se = detected.stderr_px if math.isfinite(detected.stderr_px) else 0.0
    sigma = math.hypot(se, _TYPED_BASE_SIGMA_PX)
    where = "above" if diff < 0 else "below"
    text = (f"the scene's base_y_px = {sb:g} lies {abs(diff):.1f} px {where} the plate detected in the frames "
            f"(row {row:.2f} +-{se:.2f} px at column {col:.0f})")
    if abs(diff) > BASE_ERROR_PX and abs(diff) > 5 * sigma:
        raise InputError(f"{source}: {text}: correct base_y_px, or remove it (the plate is then detected)")
    if abs(diff) > BASE_WARN_PX:
        log.warning("%s: %s; the scene's value is used", source, text)
        return text
    return None


def _check_roi(images: Sequence[tuple[int, np.ndarray]], scene: Scene, base: BaseLine | None,
               source: str) -> str | None:
    roi = scene.scene.roi
    if roi is None or not images:
        return None
    index, img = images[-1]
    h, w = img.shape[:2]
    x0, y0, x1, y1 = roi[0], roi[1], min(roi[2], w), min(roi[3], h)
    if base is not None and float(np.max(base.y_at(np.array([x0, x1 - 1])))) > y1:
        raise InputError(f"{source}: the roi [{', '.join(map(str, roi))}] ends at row {y1}, above the plate (row "
                         f"{float(np.ravel(base.y_at((x0 + x1) / 2))[0]):.1f}): the heap's foot is cut; extend the "
                         f"roi down to the plate")
    rows = None if base is None else np.asarray(base.y_at(np.arange(w)), dtype=float)
    try:
        surf = frame_surface(img, scene, base_rows=rows)
    except InputError:
        return None
    left, right = detect_cell_walls(img)
    inner_left = 0.0 if left is None else left
    inner_right = float(w) if right is None else right
    cuts = []  # a side's tail cut by the roi (not by the cell or the frame): that side's l_e is wrong
    if surf.touches_left and x0 > inner_left + 2 * ROI_WALL_MARGIN_PX and "left" in scene.sides:
        cuts.append(f"its left edge (x = {x0})")
    if surf.touches_right and x1 < inner_right - 2 * ROI_WALL_MARGIN_PX and "right" in scene.sides:
        cuts.append(f"its right edge (x = {x1})")
    if cuts:
        walls = ("" if left is None and right is None else
                 f"; the cell's walls are at x = {inner_left:.0f} and {inner_right:.0f}")
        raise InputError(f"{source}: the roi [{', '.join(map(str, roi))}] cuts the heap in frame {index}: the heap "
                         f"reaches {' and '.join(cuts)}{walls}; widen the roi ('pileimg init' suggests one)")
    if surf.touches_top and y0 > 2:
        text = (f"the roi [{', '.join(map(str, roi))}] cuts the heap's top in frame {index}: the apex is found from "
                f"the flanks, and h_m of each profile from the fit")
        log.warning("%s: %s", source, text)
        return text
    if surf.touches_edge:
        text = "the heap reaches the edge of the frame: its profiles are cut there"
        log.warning("%s: %s", source, text)
        return text
    return None


def _check_interlaced(scene: Scene, motions: Sequence[FieldMotion], source: str) -> str | None:
    if scene.scene.interlaced is not True or not motions or any(m.combed for m in motions):
        return None
    comb = ", ".join(f"{m.median_px:+.2f}+-{m.stderr_px:.2f}" for m in motions)
    text = (f"the scene says interlaced = true, but the two fields of {len(motions)} frame(s) do not comb ({comb} "
            f"frame rows): the frames look progressive; each is analysed as two fields at half the vertical "
            f"resolution (drop the key, or set interlaced = false, to use every row at once)")
    log.warning("%s: %s", source, text)
    return text


def check_scene(images: Sequence[tuple[int, np.ndarray]], scene: Scene, *, base: BaseLine | None = None,
                detected_base: BaseLine | None = None, detected_at: float | None = None,
                motions: Sequence[FieldMotion] = (), source: str = "input") -> list[str]:
    """Where the scene contradicts what its frames show (see the module's table).

    Parameters
    ----------
    images : sequence of (int, ndarray)
        Whole frames ``(index, image of shape (H, W))`` from the input's start (undistorted).
    scene : Scene
        The scene.
    base : BaseLine, optional
        The base the run will use (px).
    detected_base : BaseLine, optional
        The plate detected in the frames while the scene gives ``base_y_px``.
    detected_at : float, optional
        Column (px) where ``detected_base`` is best known (the apex).
    motions : sequence of FieldMotion
        The fields' combing measured on the first frames (:func:`pileimg.fields.field_motion`).
    source : str
        Name of the input in messages.

    Returns
    -------
    list of str
        The warnings given (each also logged); empty when the scene agrees with the frames.

    Raises
    ------
    InputError
        A contradiction that would give a wrong answer: the heap's brightness, a base row far
        from the plate, a region of interest that cuts the heap.
    """
    _check_brightness(images, scene, source)
    notes = [_check_base(scene, detected_base, detected_at, source), _check_roi(images, scene, base, source),
             _check_interlaced(scene, motions, source)]
    return [n for n in notes if n]
