"""Interlaced frames: combing measured on the heap, and the capture time of each field.

An interlaced camera takes the two fields of a frame (even and odd rows) half a frame period
apart. When the heap moves between them its edge combs: the surface seen by the odd rows is
displaced from the one seen by the even rows. :func:`field_motion` measures that displacement
directly on the heap surface, in frame rows, which is what matters for the profiles (an image
statistic such as the energy of odd-row differences is swamped by grain texture and noise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pileimg._numeric import robust_std
from pileimg.errors import InputError
from pileimg.surface import extract_surface

__all__ = ["FieldMotion", "field_motion", "field_time", "COMB_THRESHOLD_PX"]

#: Combing is declared when the fields' surfaces differ by more than this (frame rows, median over
#: the heap's columns) and by more than 5 standard errors: below it, analysing whole frames mixes
#: two surfaces less than half a pixel apart.
COMB_THRESHOLD_PX = 0.5


@dataclass(frozen=True)
class FieldMotion:
    """Displacement of the bottom field's surface from the top field's (frame rows).

    Attributes
    ----------
    median_px : float
        Median over heap columns of ``y_bottom - y_top`` (frame rows; < 0: the surface rose).
    stderr_px : float
        Its standard error (MAD-based, columns decorrelated by 4).
    n_columns : int
        Heap columns compared.
    """

    median_px: float
    stderr_px: float
    n_columns: int

    @property
    def combed(self) -> bool:
        """Whether the fields differ measurably: ``|median| > COMB_THRESHOLD_PX`` and > 5 stderr."""
        return (self.n_columns >= 20 and abs(self.median_px) > COMB_THRESHOLD_PX
                and abs(self.median_px) > 5 * self.stderr_px)


def field_motion(
    image: np.ndarray,
    *,
    heap_brighter: bool,
    base_rows: np.ndarray,
    roi: tuple[int, int, int, int] | None = None,
    grain_px: float | None = None,
    min_height_px: float = 6.0,
) -> FieldMotion:
    """Compare the heap surface of the two fields of a frame.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        A whole (interleaved) grey frame.
    heap_brighter : bool
        The heap is brighter than the background (else darker).
    base_rows : ndarray, shape (W,)
        The plate's row per column (frame rows, px).
    roi : (x0, y0, x1, y1), optional
        Region of interest (frame px, half-open).
    grain_px : float, optional
        Grain diameter (px, horizontal).
    min_height_px : float
        Columns where the heap stands less than this above the plate are left out (frame rows).

    Returns
    -------
    FieldMotion

    Raises
    ------
    InputError
        No heap in one of the fields.
    """
    img = np.asarray(image)
    H, W = img.shape[:2]
    x0, y0, x1, y1 = (0, 0, W, H) if roi is None else roi
    base = np.asarray(base_rows, dtype=float)
    ys = []
    for f in (0, 1):
        fld = np.ascontiguousarray(img[f::2])
        h = fld.shape[0]
        r0 = max(0, -(-(y0 - f) // 2))
        r1 = min(h, -(-(min(y1, H) - f) // 2))
        s = extract_surface(fld, heap_brighter=heap_brighter, roi=(x0, r0, min(x1, W), r1),
                            base_y=(base - f) / 2.0, grain_px=grain_px)
        y = np.full(W, np.nan)
        y[s.columns[s.valid]] = 2.0 * s.y[s.valid] + f
        ys.append(y)
    d = ys[1] - ys[0]
    heap = np.isfinite(d) & (base - ys[0] > min_height_px) & (base - ys[1] > min_height_px)
    dd = d[heap]
    if dd.size < 3:
        return FieldMotion(float("nan"), float("nan"), int(dd.size))
    med = float(np.median(dd))
    mad = robust_std(dd, about=med)
    se = 1.2533 * mad / math.sqrt(max(1.0, dd.size / 4.0))  # median's efficiency; ~4 correlated columns
    return FieldMotion(med, se, int(dd.size))


def field_time(index: int, field: int | None, field_order: str = "tff") -> float:
    """Capture time of a frame or field, in frame periods.

    Parameters
    ----------
    index : int
        Frame number.
    field : int or None
        None for a whole frame; 0 = top field (even rows), 1 = bottom field (odd rows).
    field_order : {"tff", "bff"}
        Which field the camera took first.

    Returns
    -------
    float
        ``index`` for a whole frame or the first field, ``index + 0.5`` for the second.
    """
    if field is None:
        return float(index)
    if field_order not in ("tff", "bff"):
        raise InputError(f"field_order must be 'tff' or 'bff', got {field_order!r}")
    first = 0 if field_order == "tff" else 1
    return float(index) + (0.0 if field == first else 0.5)
