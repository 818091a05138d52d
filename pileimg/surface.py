"""The sub-pixel surface y(column) of one frame: :func:`pileimg.surface.extract_surface`.

Coordinates: pixel centres at integer positions, row 0's top edge at y = -0.5,
y grows downwards (image rows).  The surface of a column is the row where the
heap coverage of that pixel column crosses 50% (the area-equivalent step
edge), which is what every sub-pixel method estimates.

The extraction runs coarse to fine, so that it costs about 2 ms per 1.2-megapixel
frame on one core with the default method (``benchmarks/image_bench.py``):

1. *Segmentation* (:mod:`pileimg.segmentation`) on a shrunk copy: the heap mask, the largest
   connected component of two-level columns reaching the base.
2. *Sub-pixel edge* (:mod:`pileimg.subpixel`) in a narrow band of full-resolution rows around
   the coarse edge, vectorised over all columns: local background and heap levels per column,
   then one of :data:`SUBPIXEL_METHODS`.

Columns where the answer is not trustworthy (no heap, too little contrast, the band leaving
the image, a failed fit) get ``valid = False`` and ``y = NaN``: they are flagged, never filled
in. A frame without any valid column raises :class:`~pileimg.errors.NoHeapError`.

The stages' functions are re-exported here (``from pileimg.surface import segment_heap``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pileimg.choices import DEFAULT_METHOD, SUBPIXEL_METHODS
from pileimg.errors import InputError, NoHeapError
from pileimg.segmentation import as_heap_bright, coarse_surface, segment_heap, subtract_background
from pileimg.subpixel import default_half_window, refine_surface

__all__ = [
    "SUBPIXEL_METHODS",
    "DEFAULT_METHOD",
    "Surface",
    "as_heap_bright",
    "subtract_background",
    "segment_heap",
    "coarse_surface",
    "refine_surface",
    "extract_surface",
]

#: Above a known plate, a valid column's heap/background contrast is at least this fraction of the
#: median over the frame's valid columns. The noise criterion alone fails on compressed video:
#: the codec flattens the background (measured noise 0, floored at 0.5 grey level), and its
#: 2-3 grey-level ringing just above a bare plate then passed as surface 3-10 px above the base
#: (seed-13 calibration scenes 11 and 117: their contrast 1.8-3.1, the heap's 58-120).
_MIN_RELATIVE_CONTRAST = 0.25


@dataclass(frozen=True)
class Surface:
    """The surface of one frame.

    Attributes
    ----------
    y : ndarray, shape (W,)
        Surface row per column (px, frame coordinates); NaN where not valid.
    valid : ndarray of bool, shape (W,)
        Whether ``y`` can be trusted.
    columns : ndarray of int, shape (W,)
        Frame column of each entry (the ROI's columns).
    contrast : ndarray, shape (W,)
        Heap minus background level per column (grey levels); NaN without heap.
    method : str
        Sub-pixel method used.
    touches_top, touches_left, touches_right : bool
        The heap reaches that edge of the region of interest (the profile may be cut).
    noise : float
        Robust estimate of the background noise (grey levels, std).
    """

    y: np.ndarray
    valid: np.ndarray
    columns: np.ndarray
    contrast: np.ndarray
    method: str
    touches_top: bool = False
    touches_left: bool = False
    touches_right: bool = False
    noise: float = float("nan")

    @property
    def touches_edge(self) -> bool:
        """The heap reaches the top, left or right edge of the region of interest."""
        return self.touches_top or self.touches_left or self.touches_right

    @property
    def n_valid(self) -> int:
        """Number of valid columns."""
        return int(np.count_nonzero(self.valid))


def _consistent(y: np.ndarray, valid: np.ndarray, *, tol: float, half: int = 3, min_agree: int = 3) -> np.ndarray:
    """Columns that agree with their neighbours: at least ``min_agree`` of the valid columns
    within ``+-half`` lie within ``tol`` px of it.

    A surface is continuous at the scale of a few columns; an isolated crossing (a glass-edge
    reflection, a stray grain above the heap; up to ``min_agree`` columns wide) is flagged rather
    than kept.
    """
    yv = np.where(valid, y, np.nan)
    n = yv.size
    agree = np.zeros(n, dtype=np.int32)
    with np.errstate(invalid="ignore"):
        for d in range(1, half + 1):
            close = np.abs(yv[d:] - yv[:-d]) <= tol  # NaN compares False
            agree[d:] += close
            agree[:-d] += close
    return valid & (agree >= min_agree)


def extract_surface(
    image: np.ndarray,
    *,
    heap_brighter: bool = True,
    method: str = DEFAULT_METHOD,
    roi: tuple[int, int, int, int] | None = None,
    base_y: float | np.ndarray | None = None,
    grain_px: float | None = None,
    scale: int | None = None,
    half_window: int | None = None,
    smooth_columns: int = 3,
    smooth_passes: int = 1,
) -> Surface:
    """Find the heap surface y(column) of one frame to sub-pixel precision.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        The frame (uint8 or float; colour is RGB). A background-corrected float
        image (:func:`subtract_background`) is heap-bright already.
    heap_brighter : bool
        Whether the heap is brighter than the background.
    method : str
        Sub-pixel method, one of :data:`SUBPIXEL_METHODS` (default :data:`DEFAULT_METHOD`).
    roi : (x0, y0, x1, y1), optional
        Region of interest (px, half-open); default the whole frame.
    base_y : float or ndarray of shape (W,), optional
        Row of the plate surface (px, frame coordinates), one value or one per
        frame column (a tilted base); the heap is the component reaching it, and
        heap levels are measured above it. Default: the bottom of the ROI.
    grain_px : float, optional
        Grain diameter (px): sets the coarse grid (about half a grain per coarse px).
    scale : int, optional
        Coarse grid factor; overrides ``grain_px``.
    half_window : int, optional
        Half height (px) of the refinement band; default ``3 * scale + 6`` (at least 24 for ``mass``).
    smooth_columns : int
        Columns averaged around each column before the search (noise; see :func:`refine_surface`).
    smooth_passes : int
        Vertical [1, 2, 1] smoothing passes before the sub-pixel search.

    Returns
    -------
    Surface
        ``y`` and ``valid`` for every ROI column, in frame coordinates.

    Raises
    ------
    NoHeapError
        No heap found (no column with a measurable background-to-heap edge).
    InputError
        Bad image, ROI outside the frame, unknown method.

    Examples
    --------
    A noise-free rendered frame of a dry polenta heap at 40 px/cm, whose true surface row of
    every column is known:

    >>> import numpy as np
    >>> from pileimg.surface import extract_surface
    >>> from pileimg.synthetic import HeapScene, render_frame
    >>> scene = HeapScene(gamma=0.98, l_e_cm=0.15, h_m_cm=3.0, px_per_cm_x=40.0, px_per_cm_y=40.0,
    ...                   width=320, height=200)
    >>> image, truth = render_frame(scene)          # uint8, shape (200, 320)
    >>> surf = extract_surface(image, heap_brighter=True, base_y=truth.base_y_px)
    >>> ok = surf.valid & np.isfinite(truth.y_true_px[surf.columns])
    >>> err = np.abs(surf.y[ok] - truth.y_true_px[surf.columns][ok])   # px
    >>> int(ok.sum()), bool(np.median(err) < 0.05), bool(err.max() < 0.5)
    (284, True, True)
    """
    if method not in SUBPIXEL_METHODS:
        raise InputError(f"unknown sub-pixel method {method!r}; choose one of {', '.join(SUBPIXEL_METHODS)}")
    img = as_heap_bright(image, heap_brighter=heap_brighter)
    H, W = img.shape
    x0, y0r, x1, y1 = (0, 0, W, H) if roi is None else (int(v) for v in roi)
    if not (0 <= x0 < x1 <= W and 0 <= y0r < y1 <= H):
        raise InputError(f"roi {[x0, y0r, x1, y1]} lies outside the {W}x{H} frame")
    sub = img[y0r:y1, x0:x1]
    base_local = None
    floor = None
    if base_y is not None:
        by = np.asarray(base_y, dtype=np.float64)
        if by.ndim == 0:
            floor = np.full(x1 - x0, float(by) - y0r)
        elif by.shape == (W,):
            floor = by[x0:x1] - y0r
        else:
            raise InputError(f"base_y must be a number or have one value per frame column ({W}), got shape {by.shape}")
        if not np.all(np.isfinite(floor)):
            raise InputError("base_y has NaN or infinite values")
        base_local = float(floor.max())
        if not (0 < base_local <= sub.shape[0] + 0.5):
            raise InputError(
                f"base row {base_local + y0r:.1f} px lies outside the region of interest (rows {y0r}..{y1})"
            )
    mask, f = segment_heap(sub, scale=scale, grain_px=grain_px, base_row=base_local)
    if not mask.any():
        raise NoHeapError("no heap in frame (no bright/dark two-level columns reach the base)")
    hw = int(half_window) if half_window is not None else default_half_window(method, f)
    hw = max(3, min(hw, sub.shape[0] // 2 - 2))
    # the levels' along-surface averages span several grains (their texture is noise), >= 33 columns
    level_columns = max(16, int(round(6.0 * grain_px))) if grain_px else 16
    yc, has = coarse_surface(mask, f, sub.shape[1])
    # the opening erodes narrow tops (the apex) by up to ~f px: centre the band a little higher
    y, valid, contrast, noise = refine_surface(
        sub, yc - 0.5 * f, has, method=method, half_window=hw, smooth_columns=smooth_columns,
        smooth_passes=smooth_passes, floor=floor, level_columns=level_columns,
    )
    if floor is not None:
        # the plate itself is not surface; a crossing below the base row is a misfit
        valid &= ~(y > floor + 0.5)
        if valid.any():
            valid &= contrast >= _MIN_RELATIVE_CONTRAST * float(np.median(contrast[valid]))
    valid &= _consistent(y, valid, tol=max(8.0, 2.0 * f))
    y = np.where(valid, y, np.nan)
    if not valid.any():
        raise NoHeapError("no heap in frame (no column with a measurable background-to-heap edge)")
    # edges touched by heap above the plate (a bare plate reaching the sides is normal)
    hs = mask.shape[0]
    bottom_c = hs - 1 if base_local is None else int(min(hs - 1, math.floor(base_local / f)))
    above = mask[: max(1, bottom_c - max(2, hs // 50))]
    top_row_hit = mask[0].any()
    return Surface(
        y=y + y0r,
        valid=valid,
        columns=np.arange(x0, x1),
        contrast=contrast,
        method=method,
        touches_top=bool(top_row_hit),
        touches_left=bool(above[:, 0].any()),
        touches_right=bool(above[:, -1].any()),
        noise=noise,
    )
