"""Heap segmentation: grey conversion, background correction, and the coarse heap mask.

The first, coarse half of :func:`pileimg.surface.extract_surface` (coordinates as there): on a copy
shrunk by ``scale`` (a Gaussian pyramid for 2, 4 and 8, else area averaging; both also smooth grain
texture and noise), a per-column minimum-error threshold (so a horizontal illumination gradient
does not matter), smoothed along x; columns without a clear two-level split (no heap) are left
out; morphological opening/closing; the heap is the largest connected component reaching the base
(the bottom of the region, or the plate row when known). :func:`coarse_surface` maps the mask's
first heap row per column back to full-resolution rows, the first guess that
:func:`pileimg.subpixel.refine_surface` refines.
"""

from __future__ import annotations

import math
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from pileimg._numeric import first_true_rows, median1d, median_rows
from pileimg.errors import InputError

__all__ = ["as_heap_bright", "subtract_background", "segment_heap", "coarse_surface"]


def _to_gray(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        # RGB order, as pileimg.io.frames delivers it
        if a.dtype != np.uint8 and a.dtype != np.float32:
            a = a.astype(np.float32)
        a = cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_RGB2GRAY)
    if a.ndim != 2:
        raise InputError(f"expected a 2-D grey image or an (H, W, 3) colour image, got shape {a.shape}")
    if a.shape[0] < 8 or a.shape[1] < 8:
        raise InputError(f"image too small for surface extraction: {a.shape}")
    return a


def as_heap_bright(image: np.ndarray, *, heap_brighter: bool) -> np.ndarray:
    """Grey image with the heap brighter than the background.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        uint8 or float image (colour is RGB).
    heap_brighter : bool
        Whether the heap is already the brighter part.

    Returns
    -------
    ndarray, shape (H, W)
        uint8 stays uint8 (inverted as ``255 - image``); anything else is float32, negated.
    """
    a = _to_gray(image)
    if a.dtype == np.uint8:
        return a if heap_brighter else cv2.bitwise_not(a)
    a = a.astype(np.float32, copy=False)
    if not np.all(np.isfinite(a)):
        raise InputError("image has NaN or infinite values")
    return a if heap_brighter else -a


def subtract_background(image: np.ndarray, background: np.ndarray, *, heap_brighter: bool) -> np.ndarray:
    """Background correction: the frame minus the empty-cell image.

    Parameters
    ----------
    image, background : ndarray, shape (H, W) or (H, W, 3)
        The frame and an image of the empty cell under the same lighting.
    heap_brighter : bool
        Whether the heap is brighter than the background.

    Returns
    -------
    ndarray of float32, shape (H, W)
        ``image - background`` with the heap positive (sign flipped for darker
        heaps): uneven lighting, glass marks and the plate cancel out.
    """
    a = _to_gray(image).astype(np.float32)
    b = _to_gray(background).astype(np.float32)
    if a.shape != b.shape:
        raise InputError(f"background image has shape {b.shape[::-1]} (W, H) but frames are {a.shape[::-1]}")
    d = a - b
    return d if heap_brighter else -d


def _column_threshold(small: np.ndarray, min_fraction: float = 0.02
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Background/heap threshold of every column at once (minimum-error thresholding).

    Kittler & Illingworth's minimum-error threshold (two Gaussian classes of
    unequal size and spread) of each column, vectorised over columns.  Unlike
    Otsu's, it separates a small, uniform background (the dark strip above a
    tall heap) from a large, textured or layered heap.  Mixed pixels on an
    edge (where the vertical step exceeds a quarter of the column's range) are
    left out of the class statistics: they belong to neither class, and
    would otherwise make a perfectly flat class win by its zero variance.

    Parameters
    ----------
    small : ndarray, shape (n, W)
        Coarse heap-bright image (rows above the base).
    min_fraction : float
        Smallest fraction of a column either class may hold.

    Returns
    -------
    thr, sep, sd0, w_heap : ndarray, shape (W,)
        Threshold, separation of the class means, std of the lower (background) class,
        fraction of the column in the upper (heap) class.
    """
    # (each value is computed with the same float operations as the plain form; fewer passes)
    a = small.astype(np.float64)  # a fresh copy: modified in place below
    n_rows, w = a.shape
    if n_rows >= 3:
        rng_c = a.max(axis=0) - a.min(axis=0)
        step = np.abs(a[2:] - a[:-2])
        step *= 0.5
        np.copyto(a[1:-1], np.nan, where=step > 0.25 * rng_c[None, :])
    s = np.sort(a, axis=0)  # NaN (mixed pixels) last
    fin = np.isfinite(s)
    n = np.count_nonzero(fin, axis=0)
    s0 = np.where(fin, s, 0.0)
    c = np.cumsum(s0, axis=0)
    c2 = np.cumsum(s0 * s0, axis=0)
    cols = np.arange(w)
    last = np.maximum(n - 1, 0)
    tot, tot2 = c[last, cols][None, :], c2[last, cols][None, :]
    nn = n.astype(np.float64)[None, :]
    k = np.arange(1, n_rows, dtype=np.float64)[:, None]
    c_, c2_ = c[:-1], c2[:-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        nk = nn - k
        m0 = c_ / k
        m1 = (tot - c_) / nk
        v0 = c2_ / k - m0 * m0
        v1 = (tot2 - c2_) / nk - m1 * m1
        w0 = k / nn
        w1 = 1.0 - w0
        floor = 0.1  # grey levels^2: quantisation of flat, clipped classes
        crit = w0 * np.log(np.maximum(v0, floor)) + w1 * np.log(np.maximum(v1, floor)) - 2.0 * (
            w0 * np.log(w0) + w1 * np.log(w1)
        )
    kmin = np.maximum(1, np.ceil(min_fraction * nn))
    # classes too small, a split between equal values (meaningless), or no criterion
    excl = (k < kmin) | (k > nn - kmin)
    excl |= ~(s[1:] > s[:-1])
    excl |= ~np.isfinite(crit)
    crit[excl] = np.inf
    kb = np.argmin(crit, axis=0)
    bad = ~np.isfinite(crit[kb, cols])
    kb1 = np.minimum(kb + 1, n_rows - 1)
    # cut halfway between the background mean and the heap's lower quartile: a faint glow
    # just above the background does not count as heap, darker heap layers do
    q = np.minimum(kb1 + np.maximum(n - kb1, 0) // 4, np.maximum(n - 1, 0))
    m0k = m0[kb, cols]
    thr = 0.5 * (m0k + s0[q, cols])
    sep = m1[kb, cols] - m0k
    sd0 = np.sqrt(np.maximum(v0[kb, cols], 0.1))
    sep[bad] = 0.0
    thr[bad] = np.inf
    w_heap = 1.0 - (kb + 1.0) / np.maximum(n, 1)
    return thr.astype(np.float32), sep.astype(np.float32), sd0.astype(np.float32), w_heap


def _auto_scale(shape: tuple[int, int], grain_px: float | None) -> int:
    if grain_px is not None and grain_px > 0:
        f = int(round(grain_px / 2.0))
    else:
        f = 4
    # keep at least ~48 coarse rows and columns
    f = min(f, max(1, min(shape) // 48))
    return int(max(1, min(f, 8)))


def segment_heap(
    image: np.ndarray,
    *,
    scale: int | None = None,
    grain_px: float | None = None,
    base_row: float | None = None,
    min_separation: float = 5.0,
) -> tuple[np.ndarray, int]:
    """Coarse heap mask of a heap-bright image.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey image with the heap brighter (see :func:`as_heap_bright`).
    scale : int, optional
        Shrink factor of the coarse grid (px per coarse px); default from ``grain_px`` (about half a grain), else 4.
    grain_px : float, optional
        Grain diameter (px).
    base_row : float, optional
        Row of the plate surface (px, image coordinates); the heap must reach it.
        Default: the bottom of the image.
    min_separation : float
        A column holds heap only if its two classes are separated by this
        many standard deviations of the background class (pure noise gives about 2.5).

    Returns
    -------
    mask : ndarray of bool, shape (ceil(H/scale), ceil(W/scale))
        The heap on the coarse grid (one connected component).
    scale : int
        The shrink factor used.
    """
    img = np.asarray(image)
    h, w = img.shape
    f = scale if scale is not None else _auto_scale((h, w), grain_px)
    if f < 1:
        raise InputError(f"scale must be >= 1, got {f}")
    hs, ws = -(-h // f), -(-w // f)
    if f in (2, 4, 8):
        # Gaussian pyramid: a grain-scale low-pass and decimation, twice as fast as area averaging
        small = img
        for _ in range(int(round(math.log2(f)))):
            small = cv2.pyrDown(small)
    elif f > 1:
        pad_h, pad_w = hs * f - h, ws * f - w
        src = img if (pad_h == 0 and pad_w == 0) else cv2.copyMakeBorder(img, 0, pad_h, 0, pad_w, cv2.BORDER_REPLICATE)
        small = cv2.resize(src, (ws, hs), interpolation=cv2.INTER_AREA)
    else:
        small = img
    bottom = hs - 1 if base_row is None else int(min(max(math.floor(base_row / f), 0), hs - 1))
    rows = small[: bottom + 1]
    # the light changes slowly along x: thresholds on every `cstep`-th column are enough (speed)
    cstep = max(1, ws // 64)
    xs = np.arange(0, ws, cstep)
    rstep = max(1, rows.shape[0] // 64)
    # only the sample is made float: the whole image is compared as it is (uint8 grey levels
    # are exact in float32, so the comparison is the same)
    thr, sep, sd0, w_heap = _column_threshold(rows[::rstep, xs].astype(np.float32, copy=False))
    # sd floor 0.5 grey level: uint8 rounding of the shrunk image quantises flat backgrounds
    bimodal = sep > min_separation * np.maximum(sd0, 0.5)
    if bimodal.any():
        # a split inside the background (a light gradient on a very flat background) is far
        # weaker than the heap's contrast seen in the other columns
        bimodal &= sep > 0.3 * float(np.percentile(sep[bimodal], 90))
    # thresholds of columns with plenty of both classes are trusted; other columns (a thin
    # foot, bare plate, no heap) take their neighbours' value unless their own split agrees
    strong = bimodal & (w_heap >= 0.1) & (w_heap <= 0.95)
    if not strong.any():
        strong = bimodal
    if strong.sum() < max(2, xs.size // 100):  # a heap spans more than a few stray columns
        return np.zeros((hs, ws), dtype=bool), f
    k = max(3, (xs.size // 40) | 1)
    idx = np.flatnonzero(strong)
    thr_s = np.interp(np.arange(xs.size), idx, thr[idx]).astype(np.float32)
    if k == 3:
        # the same values as ndimage.median_filter(size=3, mode="nearest"), without its overhead
        p = np.concatenate((thr_s[:1], thr_s, thr_s[-1:]))
        thr_s = median_rows(np.stack((p[:-2], p[1:-1], p[2:])))
    else:
        thr_s = ndimage.median_filter(thr_s, size=k, mode="nearest")
    tol = 0.25 * float(median1d(sep[strong]))
    own = bimodal & (np.abs(thr - thr_s) <= tol)
    thr_f = np.interp(np.arange(ws), xs, np.where(own, thr, thr_s)).astype(np.float32)
    if small.dtype == np.uint8 and bool(np.isfinite(thr_f).all()):
        # integer grey levels: v > t exactly when v > floor(t); int16 thresholds compare at twice the speed
        raw = small > np.clip(np.floor(thr_f), -1, 255).astype(np.int16)[None, :]
    else:
        raw = small > thr_f[None, :]
    raw[bottom + 1 :] = False
    # rows above the first heap-bright one take no part: the morphology and the labelling run
    # below it (3 rows of margin keep the 3 x 3 closing exact; the labels are the same components)
    bright = np.flatnonzero(raw.any(axis=1))
    if bright.size == 0:
        return np.zeros((hs, ws), dtype=bool), f
    top = max(int(bright[0]) - 3, 0)
    m = raw[top:].view(np.uint8)
    # opening with a horizontal 3-px line: removes specks and thin vertical lines (glass-edge
    # reflections) but keeps the thin foot of the heap; closing fills gaps between grains
    # cv2's stubs type every image as MatLike; morphology keeps the uint8 dtype
    m = cast("NDArray[np.uint8]", cv2.morphologyEx(m, cv2.MORPH_OPEN, np.ones((1, 3), np.uint8)))
    m = cast("NDArray[np.uint8]", cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)))
    # plain labelling is several times faster than WithStats; the only statistics needed
    # (which components reach the base, and their areas when several do) are cheap to get here
    n, labels = cv2.connectedComponents(m, connectivity=8)
    if n <= 1:
        return np.zeros((hs, ws), dtype=bool), f
    tol = max(2, hs // 50)
    # a component reaches the base when its lowest row is at or below `bottom - tol`
    cand = np.flatnonzero(np.bincount(labels[max(0, bottom - tol - top) :].ravel(), minlength=n)[1:]) + 1
    if cand.size == 0:
        cand = np.arange(1, n)
    if cand.size == 1:
        best = int(cand[0])
    else:
        area = np.bincount(labels.ravel(), minlength=n)
        best = int(cand[np.argmax(area[cand])])  # the first of equal areas, as before
    mask = np.zeros((hs, ws), dtype=bool)
    mask[top:] = labels == best
    return mask, f


def coarse_surface(mask: np.ndarray, scale: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """First heap row per column of a coarse mask, mapped to full-resolution rows.

    Parameters
    ----------
    mask : ndarray of bool, shape (H // scale, W // scale)
        Heap mask of the downscaled frame (:func:`segment_heap`).
    scale : int
        Downscaling factor of the mask (full-resolution px per coarse cell).
    width : int
        Width ``W`` of the full-resolution frame (px).

    Returns
    -------
    y0 : ndarray, shape (width,)
        Approximate surface row (px, centre of the coarse cell's top edge region).
    has : ndarray of bool, shape (width,)
        Whether the column holds heap.
    """
    mask = np.asarray(mask, dtype=bool)
    top_c = first_true_rows(mask)
    has_c = mask[top_c, np.arange(mask.shape[1])]  # the first True row is True iff there is one
    # the coarse edge row r holds the 50% crossing somewhere in [r*f - f/2, r*f + f/2 + f/2]
    y_c = top_c * scale - 0.5 + 0.5 * scale
    cols = np.minimum(np.arange(width) // scale, mask.shape[1] - 1)
    return y_c[cols].astype(np.float64), has_c[cols] & (top_c[cols] > 0)
