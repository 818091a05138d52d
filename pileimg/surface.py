"""Heap segmentation and the sub-pixel surface y(column).

Coordinates: pixel centres at integer positions, row 0's top edge at y = -0.5,
y grows downwards (image rows).  The surface of a column is the row where the
heap coverage of that pixel column crosses 50% (the area-equivalent step
edge), which is what every sub-pixel method below estimates.

The extraction runs coarse to fine, so that it costs about 2 ms per 1.2-megapixel
frame on one core with the default method (``benchmarks/image_bench.py``):

1. *Segmentation* on a copy shrunk by ``scale`` (a Gaussian pyramid for 2, 4
   and 8, else area averaging; both also smooth grain texture and noise): a
   per-column minimum-error threshold
   (so a horizontal illumination gradient does not matter), smoothed along x;
   columns without a clear two-level split (no heap) are left out;
   morphological opening/closing; the heap is the largest connected component
   reaching the base (the bottom of the region, or the plate row when known).
2. *Sub-pixel edge* in a narrow band of full-resolution rows around the coarse
   edge, vectorised over all columns: local background and heap levels per
   column, then one of :data:`SUBPIXEL_METHODS`. Only the band is read at full
   resolution, gathered column-major (each column's rows contiguous).

Columns where the answer is not trustworthy (no heap, too little contrast, the
band leaving the image, a failed fit) get ``valid = False`` and ``y = NaN``:
they are flagged, never filled in.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy import ndimage, special

from pileimg.errors import InputError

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

log = logging.getLogger(__name__)

#: Sub-pixel methods: ``threshold`` (integer crossing of the mid level, reported
#: at the pixel boundary), ``linear`` (linear interpolation of the mid-level
#: crossing), ``area`` (area-equivalent step edge: the coverage summed over a
#: window, which is the definition of the surface), ``parabola`` (vertex of a
#: parabola through the peak of the vertical gradient), ``erf``
#: (least-squares fit of a Gaussian-blurred step) and ``mass`` (the area-equivalent
#: edge from a column window's summed intensity with background, heap and plate
#: levels measured along the surface; exact for any blur, at the thin foot too).
SUBPIXEL_METHODS: tuple[str, ...] = ("threshold", "linear", "area", "parabola", "erf", "mass")
#: The default: ``linear``, for the fit the pipeline makes, which leaves out the foot below
#: 6 px (``HMIN_PX`` of the profile pipeline). ``linear`` reads its heap level inside the blurred
#: thin foot: with the foot down to 1 px fitted, its l_e is high by 0.6-0.8 % (0.7 px blur, 0.5 and
#: 2 mm grains) and 5.3 % (1.5 px blur), where ``mass`` is within 0.5 %. Above 6 px that bias is gone
#: (``linear`` within 0.6 %, ``mass`` 0.3-0.9 %), and ``mass``, which sums the foot's grain texture
#: whole, scatters more per heap (l_e sd 0.8-1.4 % against 0.2-1.3 %; ``python
#: benchmarks/edge_bias.py --quick --heaps 8 --hmin-px 6``, and without ``--hmin-px``). Through the
#: pipeline (2 mm grains) ``mass`` gave the wider intervals: total ci95 half-width of l_e 17 %
#: against 10 % (median of 6 wet stills like the calibration test's scene 4). ``mass`` is the
#: method for fits that use the foot below 6 px.
DEFAULT_METHOD = "linear"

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
    small = small.astype(np.float32, copy=False)
    bottom = hs - 1 if base_row is None else int(min(max(math.floor(base_row / f), 0), hs - 1))
    rows = small[: bottom + 1]
    # the light changes slowly along x: thresholds on every `cstep`-th column are enough (speed)
    cstep = max(1, ws // 64)
    xs = np.arange(0, ws, cstep)
    rstep = max(1, rows.shape[0] // 64)
    thr, sep, sd0, w_heap = _column_threshold(rows[::rstep, xs])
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
        thr_s = _median_rows(np.stack((p[:-2], p[1:-1], p[2:])))
    else:
        thr_s = ndimage.median_filter(thr_s, size=k, mode="nearest")
    tol = 0.25 * float(_median1d(sep[strong]))
    own = bimodal & (np.abs(thr - thr_s) <= tol)
    thr_f = np.interp(np.arange(ws), xs, np.where(own, thr, thr_s)).astype(np.float32)
    raw = small > thr_f[None, :]
    raw[bottom + 1 :] = False
    m = raw.view(np.uint8)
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
    cand = np.flatnonzero(np.bincount(labels[max(0, bottom - tol) :].ravel(), minlength=n)[1:]) + 1
    if cand.size == 0:
        cand = np.arange(1, n)
    if cand.size == 1:
        best = int(cand[0])
    else:
        area = np.bincount(labels.ravel(), minlength=n)
        best = int(cand[np.argmax(area[cand])])  # the first of equal areas, as before
    return labels == best, f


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
    top_c = _first_true_rows(mask)
    has_c = mask[top_c, np.arange(mask.shape[1])]  # the first True row is True iff there is one
    # the coarse edge row r holds the 50% crossing somewhere in [r*f - f/2, r*f + f/2 + f/2]
    y_c = top_c * scale - 0.5 + 0.5 * scale
    cols = np.minimum(np.arange(width) // scale, mask.shape[1] - 1)
    return y_c[cols].astype(np.float64), has_c[cols] & (top_c[cols] > 0)


def _iclip(a: np.ndarray, lo, hi) -> np.ndarray:
    """``np.clip`` of an integer array (the same values), without its per-call overhead."""
    return np.minimum(np.maximum(a, lo), hi)


def _smooth3(a: np.ndarray, passes: int) -> np.ndarray:
    """``passes`` [1, 2, 1]/4 filters along axis 1, keeping only the samples filtered every time.

    Parameters
    ----------
    a : ndarray, shape (W, n)
    passes : int

    Returns
    -------
    ndarray, shape (W, n - 2 * passes)
        Samples ``passes .. n - passes - 1`` of the filtered ``a``.
    """
    for _ in range(passes):
        w, n = a.shape
        # on the flat array (long contiguous loops); the samples straddling two columns are dropped
        f = np.ascontiguousarray(a).reshape(-1)
        b = f[:-2] * 0.25
        b += f[1:-1] * 0.5
        b += f[2:] * 0.25
        a = np.lib.stride_tricks.as_strided(b, shape=(w, n - 2), strides=(n * b.itemsize, b.itemsize)).copy()
    return a


def _flat_view(img: np.ndarray) -> tuple[np.ndarray, int]:
    """A 1-D view of a 2-D image and its row stride (elements): ``img[r, c]`` is ``flat[r * stride + c]``.

    A region of interest cut from a frame is viewed in place, not copied; other layouts are copied.
    """
    h, w = img.shape
    item = img.itemsize
    s0, s1 = img.strides
    if img.flags.c_contiguous:
        return img.reshape(-1), w
    if s1 == item and s0 > 0 and s0 % item == 0 and s0 // item >= w:
        stride = s0 // item
        return np.lib.stride_tricks.as_strided(img, shape=((h - 1) * stride + w,), strides=(item,),
                                               writeable=False), stride
    return np.ascontiguousarray(img).reshape(-1), w


def _gather(img: np.ndarray, start: np.ndarray, n: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``start[c] .. start[c] + n - 1`` (clipped to the image) of every column c, averaged
    over neighbouring columns; column-major (one column's samples contiguous).

    Parameters
    ----------
    img : ndarray, shape (H, W)
    start : ndarray of int, shape (W,)
        First row per column.
    n : int
        Rows per column.
    width : int
        Columns averaged: ``c - width//2 .. c + width//2``, clipped to the image, summed in this order.

    Returns
    -------
    avg : ndarray of float32, shape (W, n)
        The column average (the sums as float32 arithmetic gives them, times ``1 / (2 (width//2) + 1)``).
    centre : ndarray, shape (W, n)
        ``img[rows, c]`` itself (the image's dtype).
    """
    h, w = img.shape
    cols = np.arange(w)
    half = max(0, int(width) // 2)
    flat, stride = _flat_view(img)
    item = flat.itemsize
    neigh = [cols if d == 0 else _iclip(cols + d, 0, w - 1) for d in range(-half, half + 1)]
    scale = np.float32(1.0 / (2 * half + 1))
    if img.dtype in (np.uint8, np.float32) and n <= h and half <= 128:
        # each column's rows are one strided run of the image: view all runs as the rows of a
        # 2-D array and pick them with a 1-D index (no (n, W) index arithmetic)
        runs = np.lib.stride_tricks.as_strided(flat, shape=(flat.size - (n - 1) * stride, n),
                                               strides=(item, stride * item), writeable=False)
        s0 = _iclip(start, 0, h - n)
        base = s0 * stride
        centre = runs[base + cols]
        # uint8 sums are exact in uint16: one conversion then gives the float32 sums themselves
        first = centre if neigh[0] is cols else runs[base + neigh[0]]
        acc = first.astype(np.uint16 if img.dtype == np.uint8 else np.float32)
        for nb in neigh[1:]:
            acc += centre if nb is cols else runs[base + nb]
        # runs leaving the image: the clipped rows are rows of the run moved inside, repeated
        shift = start - s0
        edge = np.flatnonzero(shift)
        if edge.size:
            for dv in np.unique(shift[edge]):
                e = edge[shift[edge] == dv]
                pick = np.clip(np.arange(n) + dv, 0, n - 1)
                centre[e] = centre[e][:, pick]
                acc[e] = acc[e][:, pick]
        avg: np.ndarray = acc.astype(np.float32, copy=False)
        return (avg if half == 0 else avg * scale), centre
    # any dtype: flat indices of every sample, float32 accumulation
    idx = _iclip(start[:, None] + np.arange(n)[None, :], 0, h - 1) * stride + cols[:, None]
    centre = np.take(flat, idx)
    if half == 0:
        return centre.astype(np.float32), centre
    total: np.ndarray = np.zeros(idx.shape, dtype=np.float32)
    for nb in neigh:
        total += centre if nb is cols else np.take(flat, idx + (nb - cols)[:, None])
    return total * scale, centre


def _median1d(a: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array (the same value), without its overhead."""
    s = np.sort(a)
    n = s.size
    if np.isnan(s[-1]):  # NaN sorts last; np.median propagates it
        return float(np.median(a))
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def _median_rows(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=0)`` (the same values), by sorting networks for 2 to 4 rows.

    Parameters
    ----------
    a : ndarray, shape (n, W)

    Returns
    -------
    ndarray, shape (W,)
    """
    n = a.shape[0]
    if n == 2:
        return (a[0] + a[1]) / 2
    if n == 3:
        return np.maximum(np.minimum(a[0], a[1]), np.minimum(np.maximum(a[0], a[1]), a[2]))
    if n == 4:
        # the middle two of four: the larger pair minimum and the smaller pair maximum
        lo = np.maximum(np.minimum(a[0], a[1]), np.minimum(a[2], a[3]))
        hi = np.minimum(np.maximum(a[0], a[1]), np.maximum(a[2], a[3]))
        return (lo + hi) / 2
    return np.median(a, axis=0)


def _first_true_rows(a: np.ndarray) -> np.ndarray:
    """``np.argmax(a, axis=0)`` of a boolean array (first True row per column, 0 where none).

    Parameters
    ----------
    a : ndarray of bool, shape (n, W)

    Returns
    -------
    ndarray of int, shape (W,)
    """
    if a.shape[0] >= 16 and a.shape[1] >= 2:
        # argmax along the contiguous axis of a transposed copy is about twice as fast
        at = cv2.transpose(np.ascontiguousarray(a).view(np.uint8))
        if at.shape == a.shape[::-1]:
            return np.argmax(at.view(bool), axis=1)
    return np.argmax(a, axis=0)


def _first_crossing(band: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """First sample at or above a level, per column, searching from the top.

    Parameters
    ----------
    band : ndarray, shape (W, n)
        Column-major samples (``band[c, i]``: sample i of column c, from the top).
    t : ndarray, shape (W,)
        Level per column.

    Returns
    -------
    i1 : ndarray of int, shape (W,)
        Index of the first sample ``>= t``, at least 1 (1 where there is none).
    found : ndarray of bool, shape (W,)
        Whether there is a crossing: a first sample above ``t`` at index >= 1.
    """
    i1 = np.argmax(band >= t[:, None], axis=1)
    # argmax is 0 both when the first sample is above and when none is: either way no crossing
    found = i1 > 0
    return _iclip(i1, 1, band.shape[1] - 1), found


def _band(
    img: np.ndarray, y0: np.ndarray, has: np.ndarray, *, method: str, half_window: int,
    smooth_columns: int, smooth_passes: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The smoothed band around a first guess, column-major, and the raw rows it came from.

    Parameters
    ----------
    img : ndarray, shape (H, W)
        Heap-bright grey image.
    y0 : ndarray, shape (W,)
        First guess of the surface row per column (px).
    has : ndarray of bool, shape (W,)
        Columns to measure.
    method, half_window, smooth_columns, smooth_passes
        As in :func:`refine_surface`.

    Returns
    -------
    top : ndarray of int, shape (W,)
        Image row of the band's first row per column (px).
    inside : ndarray of bool, shape (W,)
        Columns in ``has`` whose band lies in the image.
    bt : ndarray of float32, shape (W, n_b)
        The smoothed band: ``bt[c, i]`` is row ``top[c] + i`` of column c.
    centre : ndarray, shape (W, n_b + 2 * smooth_passes)
        The raw rows of each column, from ``top - smooth_passes``.
    """
    h = img.shape[0]
    hw = int(half_window)
    top = np.rint(np.where(np.isfinite(y0), y0, 0.0)).astype(np.int64) - hw
    # ``mass`` lets the band run past the image's bottom (a plate only a few rows tall, as in a
    # field; else its wide band loses the thin foot): rows there repeat the bottom row and are never
    # read. The other methods keep whole bands: their foot columns next to the plate are biased
    reach = hw if method == "mass" else 2 * hw
    inside = has & (top >= 0) & (top + reach < h)
    top = _iclip(top, 0, h - reach - 1)
    # smooth a band `smooth_passes` rows taller on each side, so every kept row is filtered
    # alike wherever the band starts (shift equivariance)
    sp = int(max(0, smooth_passes))
    avg, centre = _gather(img, top - sp, 2 * hw + 1 + 2 * sp, smooth_columns)
    # column-major (float32): a column's samples are contiguous, so per-column windows are cheap views
    return top, inside, _smooth3(avg, sp), centre


def _local_levels(
    btf: np.ndarray, windows: np.ndarray | None, i_s: np.ndarray, cb_s: np.ndarray, last_s: np.ndarray,
    *, k: int, n_b: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Local levels around a crossing and the crossing of their mid level, for some columns.

    Parameters
    ----------
    btf : ndarray of float32, shape (W * n_b,)
        The band, flat (column c's row i at ``c * n_b + i``).
    windows : ndarray, shape (W * n_b - 2 k - 1, 2 k + 2), or None
        Strided view of every run of ``2 k + 2`` samples of ``btf``; None if a band is shorter.
    i_s : ndarray of int, shape (n,)
        Current crossing (band row) of the columns.
    cb_s : ndarray of int, shape (n,)
        Flat index of the columns' first band rows.
    last_s : ndarray of int, shape (n,)
        Last band row lying wholly above the plate, per column.
    k : int
        Distance (px) from the crossing at which the levels are read.
    n_b : int
        Rows of the band.

    Returns
    -------
    a, b, t : ndarray, shape (n,)
        Local heap and background levels and their mean (grey levels).
    found : ndarray of bool, shape (n,)
        Whether the window around the crossing has a crossing of ``t``.
    i1 : ndarray of int, shape (n,)
        The new crossing (band row).
    """
    nw = 2 * k + 2
    d = i_s - (1 + k)
    ib = cb_s + _iclip(d, 1, n_b - 1)
    ia = _iclip(np.minimum(i_s + k, last_s - 1), 0, n_b - 2)  # near the plate: as low as possible
    b_s = 0.5 * (btf[ib] + btf[ib - 1])
    a_s = 0.5 * (btf[cb_s + ia] + btf[cb_s + _iclip(np.minimum(ia + 1, last_s), 0, n_b - 1)])
    t_s = 0.5 * (a_s + b_s)
    lo = _iclip(d, 0, n_b - nw)
    if windows is not None:
        pw = windows[cb_s + lo]
    else:  # a band shorter than the window: rows wrap around, as negative indices always did
        pw = btf[cb_s[:, None] + (lo[:, None] + np.arange(nw)[None, :]) % n_b]
    j1, f2_s = _first_crossing(pw, t_s)
    return a_s, b_s, t_s, f2_s, lo + j1


def _crossing(
    bt: np.ndarray, last: np.ndarray, *, k: int, m: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Crossing of the local mid level per column, iterated to a fixed point.

    Parameters
    ----------
    bt : ndarray of float32, shape (W, n_b)
        The band, column-major.
    last : ndarray of int, shape (W,)
        Last band row lying wholly above the plate (and, for ``mass``, inside the image).
    k : int
        Distance (px) from the crossing at which the local levels are read.
    m : int
        Rows of the band's top (background) and bottom (heap) ends giving the first levels.

    Returns
    -------
    i1 : ndarray of int, shape (W,)
        First band row at or above the local mid level.
    found : ndarray of bool, shape (W,)
        Whether the crossing and its levels are measurable.
    a, b, t : ndarray, shape (W,)
        Local heap and background levels and their mean (grey levels).
    """
    w, n_b = bt.shape
    btf = bt.reshape(-1)
    cb = np.arange(w) * n_b  # flat index of each column's first band row
    b0 = _median_rows(bt[:, :m].T)
    # first heap level: the band's lowest rows above the plate
    low_rows = _iclip(last[None, :] - np.arange(m)[:, None], 0, n_b - 1)
    a0 = _median_rows(btf[cb[None, :] + low_rows])
    i1, found = _first_crossing(bt, 0.5 * (a0 + b0))
    # local levels around the crossing, then the crossing again, iterated to a fixed point so
    # the result does not depend on where the band starts. A column's update depends on its
    # own crossing only, so once it repeats it stays: later passes visit the moving columns only
    nw = 2 * k + 2
    windows = (np.lib.stride_tricks.as_strided(btf, shape=(btf.size - nw + 1, nw),
                                               strides=(btf.itemsize, btf.itemsize), writeable=False)
               if n_b >= nw else None)
    a, b, t, f2, new = _local_levels(btf, windows, i1, cb, last, k=k, n_b=n_b)
    sel = np.flatnonzero(new != i1)
    i1 = new
    for _ in range(3):  # four evaluations at most, as ever
        if sel.size == 0:
            break
        a[sel], b[sel], t[sel], f2[sel], new = _local_levels(btf, windows, i1[sel], cb[sel], last[sel],
                                                             k=k, n_b=n_b)
        moved = new != i1[sel]
        i1[sel] = new
        sel = sel[moved]
    # flag, don't guess: the heap level must be measurable k px below the edge, above the plate
    found &= f2 & (i1 - 1 - k >= 1) & (i1 + k + 1 < n_b) & (last >= i1 + 2)
    return i1, found, a, b, t


def _edge_window(i1: np.ndarray, n_b: int, *, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``2 k + 2`` band rows around each column's crossing, kept inside the band.

    Parameters
    ----------
    i1 : ndarray of int, shape (W,)
        Crossing (band row).
    n_b : int
        Rows of the band.
    k : int
        Level distance (rows).

    Returns
    -------
    lo : ndarray of int, shape (W,)
        First row of the window.
    win : ndarray of int, shape (2 k + 2, W)
        Band rows of the window.
    """
    lo = np.clip(i1 - 1 - k, 0, n_b - 2 * k - 2)
    return lo, lo[None, :] + np.arange(2 * k + 2)[:, None]


def _edge_area(
    band: np.ndarray, i1: np.ndarray, top: np.ndarray, b: np.ndarray, contrast: np.ndarray, last: np.ndarray,
    *, k: int,
) -> np.ndarray:
    """``area`` edge: the area-equivalent step edge of the window around the crossing.

    Exact for any symmetric or asymmetric blur and for sloped edges (the definition of the surface).

    Parameters
    ----------
    band : ndarray, shape (n_b, W)
        The band, row-major.
    i1 : ndarray of int, shape (W,)
        Crossing (band row).
    top : ndarray of int, shape (W,)
        Image row of the band's first row (px).
    b, contrast : ndarray, shape (W,)
        Local background level and heap minus background level (grey levels).
    last : ndarray of int, shape (W,)
        Last band row above the plate; rows below count as heap.
    k : int
        Half height of the window is ``k + 1`` rows.

    Returns
    -------
    ndarray, shape (W,)
        Surface row (px).
    """
    n_b, w = band.shape
    lo, win = _edge_window(i1, n_b, k=k)
    cov = np.clip((band[win, np.arange(w)] - b) / np.where(contrast > 0, contrast, 1.0), 0.0, 1.0)
    cov[win > last[None, :]] = 1.0
    y: np.ndarray = top + lo - 0.5 + np.sum(1.0 - cov, axis=0)
    return y


def _edge_parabola(band: np.ndarray, i1: np.ndarray, top: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``parabola`` edge: vertex of a parabola through the largest gradient near the crossing and its neighbours.

    Parameters
    ----------
    band : ndarray, shape (n_b, W)
        The band, row-major.
    i1 : ndarray of int, shape (W,)
        Crossing (band row).
    top : ndarray of int, shape (W,)
        Image row of the band's first row (px).

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : ndarray of bool, shape (W,)
        Whether the peak is inside the window and the vertex within 1 px of it.
    """
    cols = np.arange(band.shape[1])
    g = np.diff(band, axis=0)  # g[i] lies between rows i and i + 1
    lo = np.clip(i1 - 3, 0, g.shape[0] - 5)
    win = lo[None, :] + np.arange(5)[:, None]
    gw = g[win, cols]
    j = np.argmax(gw, axis=0)
    jc = np.clip(j, 1, 3)
    gm, g0, gp = gw[jc - 1, cols], gw[jc, cols], gw[jc + 1, cols]
    den = gm - 2 * g0 + gp
    d = np.where(den < 0, 0.5 * (gm - gp) / np.where(den < 0, den, -1.0), 0.0)
    ok = (j >= 1) & (j <= 3) & (np.abs(d) <= 1.0)
    return top + lo + jc + 0.5 + d, ok


def _edge_mass(
    bt: np.ndarray, i1: np.ndarray, top: np.ndarray, floor: np.ndarray | None, ok: np.ndarray,
    last_img: np.ndarray, *, k: int, level_columns: int,
) -> tuple[np.ndarray, np.ndarray]:
    """``mass`` edge (:func:`_mass_edge`), its window and level distance widened to the measured spread.

    Parameters
    ----------
    bt : ndarray of float32, shape (W, n_b)
        The band, column-major.
    i1 : ndarray of int, shape (W,)
        Crossing (band row).
    top : ndarray of int, shape (W,)
        Image row of the band's first row (px).
    floor : ndarray, shape (W,), optional
        Row of the plate surface (px).
    ok : ndarray of bool, shape (W,)
        Columns valid so far.
    last_img : ndarray of int, shape (W,)
        Last band row whose smoothing saw image rows only.
    k : int
        Least half window and level distance (rows).
    level_columns : int
        Half width (columns) of the along-surface level averages.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : ndarray of bool, shape (W,)
        Columns the edge was measured in.
    """
    n_b = bt.shape[1]
    yb_band = (np.asarray(floor, dtype=np.float64) - top) if floor is not None else np.full(bt.shape[0], np.inf)
    # symmetric truncation of a blurred step cancels: a window of +-2 spreads of the edge
    # (measured) holds it, the levels are read 3 spreads away
    kw_m, kl_m = k, k
    for _ in range(4):
        y_m, m_ok, spread = _mass_edge(bt, i1, yb_band, kw_m, kl_m, ok, level_columns=level_columns,
                                       last_row=last_img)
        if not math.isfinite(spread):
            break
        i_med = int(np.median(i1[ok])) if ok.any() else n_b // 2
        cap = min(_MASS_K_MAX, (i_med - 2) // 2, (n_b - 2 - _MASS_LEVEL_ROWS - i_med) // 2)
        kw_new = min(max(k, math.ceil(2.0 * spread)), cap)
        kl_new = min(max(k, math.ceil(3.0 * spread)), cap)
        if kw_new <= kw_m and kl_new <= kl_m:
            break
        kw_m, kl_m = max(kw_m, kw_new), max(kl_m, kl_new)
        log.debug("mass: spread %.3f rows: window +-%d, levels at %d rows", spread, kw_m, kl_m)
    return top + y_m, m_ok


def refine_surface(
    image: np.ndarray,
    y0: np.ndarray,
    has: np.ndarray,
    *,
    method: str = DEFAULT_METHOD,
    half_window: int = 12,
    smooth_columns: int = 3,
    smooth_passes: int = 1,
    level_offset: int = 3,
    min_contrast: float = 6.0,
    erf_iterations: int = 8,
    floor: np.ndarray | None = None,
    level_columns: int = 16,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Sub-pixel surface in a band around a first guess, all columns at once.

    The band is first searched for the crossing of the level midway between
    its top (background) and bottom (heap) ends. Then the background and heap
    levels are re-measured *locally*, ``level_offset`` px above and below that
    crossing (grain texture and a plate below the heap change the heap level
    a few px away), and the method runs on a window of ``+-level_offset`` px.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Heap-bright grey image.
    y0 : ndarray, shape (W,)
        First guess of the surface row per column (px), good to about ``half_window / 2``.
    has : ndarray of bool, shape (W,)
        Columns to measure.
    method : str
        One of :data:`SUBPIXEL_METHODS`.
    half_window : int
        Half height (px) of the band searched around ``y0``.
    smooth_columns : int
        Columns averaged (in the same rows) around each column: noise down by
        its square root; unbiased where the surface is locally straight.
    smooth_passes : int
        Passes of a [1, 2, 1]/4 vertical filter before the crossing search
        (symmetric, so unbiased).
    level_offset : int
        Distance (px) from the crossing at which the local levels are measured;
        about 2 blur sigmas plus 1 (``mass`` widens its window and level distance
        to 2 and 3 measured spreads of the edge, up to 8 px, and never narrows them).
    min_contrast : float
        Minimum heap-minus-background level, in units of the background noise std.
    erf_iterations : int
        Gauss-Newton iterations of the ``erf`` fit.
    floor : ndarray, shape (W,), optional
        Row of the plate surface per column (px). Heap levels are measured
        only above it, and pixels below it count as heap (``mass``: as plate,
        at the plate's level), so a plate of another brightness does not bias
        the thin foot of the heap; columns with less than about 2.5 px of heap
        above it are not valid (flagged).
    level_columns : int
        ``mass`` only: half width (columns) of the averages of the heap and plate
        levels along the surface (several grains; :func:`extract_surface` uses 6 grains, >= 16).

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px), NaN where not valid.
    valid : ndarray of bool, shape (W,)
    contrast : ndarray, shape (W,)
        Local heap minus background level (grey levels); NaN where not measured.
    noise : float
        Median background noise std of the raw image (grey levels).
    """
    if method not in SUBPIXEL_METHODS:
        raise InputError(f"unknown sub-pixel method {method!r}; choose one of {', '.join(SUBPIXEL_METHODS)}")
    img = np.asarray(image)
    h, w = img.shape
    y0 = np.asarray(y0, dtype=np.float64)
    has = np.asarray(has, dtype=bool)
    hw = int(half_window)
    k = int(max(1, level_offset))
    if h < 2 * hw + 3:
        raise InputError(f"image of {h} rows is too short for a refinement band of +-{hw} px")
    sp = int(max(0, smooth_passes))
    top, inside, bt, centre = _band(img, y0, has, method=method, half_window=hw,
                                    smooth_columns=smooth_columns, smooth_passes=sp)
    n_b = bt.shape[1]
    # noise of the raw image, from the band's unsmoothed top rows (background); row-major, so
    # that the std sums in the same order as ever
    raw_top = np.ascontiguousarray(centre[:, sp : sp + max(4, hw // 2)].T, dtype=np.float32)
    noise_c = raw_top.std(axis=0, ddof=1)
    noise = float(_median1d(noise_c[inside])) if inside.any() else float("nan")
    if floor is not None:
        # last band row lying wholly above the plate
        fl = np.floor(np.asarray(floor, dtype=np.float64) - top - 0.5)
        last = np.clip(np.where(np.isfinite(fl), fl, n_b - 1), -1, n_b - 1).astype(np.int64)
    else:
        last = np.full(w, n_b - 1, dtype=np.int64)
    # last band row whose smoothing saw image rows only (``mass``'s band may run past the image)
    last_img = (h - 1 - sp) - top
    if method == "mass":
        last = np.minimum(last, last_img)
    i1, found, a, b, t = _crossing(bt, last, k=k, m=max(2, hw // 4))
    contrast = a - b
    sd_ref = max(noise, 0.5) if math.isfinite(noise) else 0.5
    ok = inside & found & (contrast > min_contrast * sd_ref / math.sqrt(max(1, smooth_columns)))
    btf = bt.reshape(-1)
    cb = np.arange(w) * n_b
    p1 = btf[cb + i1]
    p0 = btf[cb + (i1 - 1)]
    denom = p1 - p0
    frac = np.where(denom > 0, (t - p0) / np.where(denom > 0, denom, 1.0), 0.5)
    y_lin = top + (i1 - 1) + frac
    band = bt.T  # (n_b, W) view for the other methods
    if method == "threshold":
        y = top + i1 - 0.5
    elif method == "linear":
        y = y_lin
    elif method == "area":
        y = _edge_area(band, i1, top, b, contrast, last, k=k)
    elif method == "parabola":
        y, p_ok = _edge_parabola(band, i1, top)
        ok &= p_ok
    elif method == "mass":
        y, m_ok = _edge_mass(bt, i1, top, floor, ok, last_img, k=k, level_columns=level_columns)
        ok &= m_ok
    else:  # erf
        lo, win = _edge_window(i1, n_b, k=k)
        data = np.where(win > last[None, :], a[None, :], band[win, np.arange(w)])
        y, fit_ok = _erf_fit(data, (top + lo).astype(np.float64), y_lin, a, b,
                             iterations=erf_iterations)
        ok &= fit_ok
    ok &= np.isfinite(y)
    y = np.where(ok, y, np.nan)
    return y, ok, np.where(inside, contrast, np.nan), noise


def _running_mean(v: np.ndarray, use: np.ndarray, half: int) -> np.ndarray:
    """Mean of ``v[use]`` within ``+-half`` columns of each column; where none, the nearest such means
    interpolated (constant beyond the ends); NaN everywhere if ``use`` is empty.

    Parameters
    ----------
    v : ndarray, shape (W,)
    use : ndarray of bool, shape (W,)
    half : int
    """
    w = v.size
    m = use & np.isfinite(v)
    if not m.any():
        return np.full(w, np.nan)
    cs = np.concatenate(([0.0], np.cumsum(np.where(m, v, 0.0))))
    cn = np.concatenate(([0], np.cumsum(m)))
    lo = np.clip(np.arange(w) - half, 0, w)
    hi = np.clip(np.arange(w) + half + 1, 0, w)
    n = cn[hi] - cn[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (cs[hi] - cs[lo]) / n
    have = n > 0
    cols = np.arange(w)
    return np.where(have, mean, np.interp(cols, cols[have], mean[have]))


#: Rows averaged for the heap level of the ``mass`` method (a deep strip: the texture of a thin
#: strip at a fixed depth below the surface need not have the texture's mean).
_MASS_LEVEL_ROWS = 12
#: Largest half window (rows) of the ``mass`` method.
_MASS_K_MAX = 8


def _mass_edge(
    bt: np.ndarray, i1: np.ndarray, yb: np.ndarray, kw: int, kl: int, use: np.ndarray, *, level_columns: int,
    last_row: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """Area-equivalent edge from the summed intensity of a column window (any blur), with the plate.

    The window holds background (level b), heap (level a) and, where the base lies within the
    blur of the edge, plate (level p) below the base row ``yb``; blurring moves intensity but
    keeps its sum, so ``S = b (ys - y1) + a (ye - ys) + p (y2 - ye)`` gives the edge ``ys``.
    The heap and plate levels are means along the surface over ``+-level_columns`` columns
    (means, not medians: a grain texture's mean is what a window sums), measured in rows
    clear of the edge and of the plate, so a thin foot borrows the level of its thicker
    neighbours; the window is placed at the crossing of the mid level of *these* levels (a
    local heap level would pull the window's end onto bright grains: a bias).

    Parameters
    ----------
    bt : ndarray, shape (W, n)
        Band, column-major (row i of column c at ``bt[c, i]``).
    i1 : ndarray of int, shape (W,)
        First band row at or above the local mid level (first guess of the crossing).
    yb : ndarray, shape (W,)
        Plate boundary (band rows; inf without plate).
    kw : int
        Half window (rows): the window is rows ``i - 1 - kw .. i + kw`` around the crossing ``i``.
    kl : int
        Distance (rows) of the level measurements from the crossing, ``>= kw``.
    use : ndarray of bool, shape (W,)
        Columns trusted so far.
    level_columns : int
        Half width (columns) of the level averages.
    last_row : ndarray of int, shape (W,), optional
        Last band row inside the image (default: the band's last); rows below it are never read, and
        the plate level is measured in as many of its ``max(2, kw)`` rows as lie above it.

    Returns
    -------
    y : ndarray, shape (W,)
        Edge (band rows).
    ok : ndarray of bool, shape (W,)
    spread : float
        Median spread (std, rows) of the edge in columns clear of the plate; NaN if too few.
    """
    w, n_b = bt.shape
    cols = np.arange(w)
    r = max(2, kw)  # rows of the background and plate levels
    ra = _MASS_LEVEL_ROWS
    cs = np.concatenate((np.zeros((w, 1)), np.cumsum(bt, axis=1, dtype=np.float64)), axis=1)

    end = np.full(w, n_b, dtype=np.int64) if last_row is None else np.minimum(np.asarray(last_row) + 1, n_b)

    def rows_mean(a0: np.ndarray, n: int | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        inside = (a0 >= 0) & (a0 + n <= end) & (n >= 1)
        nn = np.maximum(n, 1)
        a0c = np.clip(a0, 0, n_b - nn)
        return (cs[cols, a0c + nn] - cs[cols, a0c]) / nn, inside

    def heap_level(i_c: np.ndarray) -> np.ndarray:
        a_rows = i_c + kl + 1
        a_col, ok_a = rows_mean(a_rows, ra)
        return _running_mean(a_col, use & ok_a & (a_rows + ra - 0.5 + kl <= yb), level_columns)

    b0, _ = rows_mean(i1 - 1 - kl - r, r)
    a0 = heap_level(i1)
    i2, f2 = _first_crossing(bt, np.where(np.isfinite(a0), 0.5 * (a0 + b0), np.inf))
    i1 = np.where(f2, i2, i1)
    a = heap_level(i1)
    lo = i1 - 1 - kw
    b, ok_b = rows_mean(i1 - 1 - kl - r, r)
    # the plate lies within the blur of the window's bottom: the window reaches kl rows below it
    near = yb - (i1 + kw + 0.5) < kl
    first_plate = np.where(np.isfinite(yb), np.ceil(np.where(np.isfinite(yb), yb, 0.0) + 0.5), n_b).astype(np.int64)
    # a plate only a few rows tall (a field): the window may stop kw rows (2 spreads) into it, and
    # the plate level is read as deep as the image allows, at least kw rows into the plate
    hi = np.where(near, np.minimum(first_plate + kl - 1, end - 2), i1 + kw)
    p0 = np.maximum(np.minimum(first_plate + kl, end - r), first_plate + kw)
    p_col, ok_p = rows_mean(p0, np.minimum(r, end - p0))
    p = _running_mean(p_col, use & near & ok_p, level_columns)
    hi_c = np.clip(hi, 0, n_b - 1)
    lo_c = np.clip(lo, 0, n_b - 1)
    s = cs[cols, hi_c + 1] - cs[cols, lo_c]
    y1 = lo - 0.5
    y2 = hi + 0.5
    ye = np.minimum(yb, y2)
    pt = np.where(near, p * (y2 - ye), 0.0)
    den = a - b
    with np.errstate(invalid="ignore", divide="ignore"):
        y = (a * ye - b * y1 + pt - s) / den
    ok = ok_b & (lo >= 0) & (hi + 1 <= end) & (den > 0) & np.isfinite(y)
    ok &= ~near | (ok_p & np.isfinite(p) & (hi >= first_plate + kw - 1))
    ok &= (y > y1) & (y < ye)
    # spread of the edge: the second moment of the intensity step about the edge, from its
    # background half only (grain texture below the edge would widen it)
    thick = ok & ~near
    spread = float("nan")
    if np.count_nonzero(thick) >= 10:
        nwin = kl + 2
        lo_s = i1[thick] - 1 - kl
        win = np.clip(lo_s[:, None] + np.arange(nwin)[None, :], 0, n_b - 1)
        g = np.diff(bt[cols[thick, None], win], axis=1)  # g[:, j] lies at row lo_s + j + 0.5
        d = (lo_s[:, None] + np.arange(nwin - 1)[None, :] + 0.5) - y[thick, None]
        g = np.where(d < 0, g, 0.0)
        gs = g.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            m2 = (g * d * d).sum(axis=1) / gs
        good = (gs > 0) & np.isfinite(m2) & (m2 > 0)
        if np.count_nonzero(good) >= 10:
            spread = float(np.sqrt(np.median(m2[good])))
    return y, ok, spread


def _erf_fit(
    data: np.ndarray, row0: np.ndarray, y_init: np.ndarray, a: np.ndarray, b: np.ndarray, *, iterations: int
) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised Gauss-Newton fit of ``b + (a - b) * Phi((y - y0) / s)`` per column.

    ``data`` (n, W) holds rows ``row0 + 0 .. n-1`` of each column.
    """
    n, w = data.shape
    d64 = data.astype(np.float64)
    yy = row0[None, :] + np.arange(n, dtype=np.float64)[:, None]
    y_safe = np.where(np.isfinite(y_init), y_init, row0 + 0.5 * n)
    p = np.stack([y_safe, np.full(w, 1.0), b.astype(np.float64), (a - b).astype(np.float64)], axis=1)
    eye = np.eye(4)[None] * 1e-9
    step = np.zeros_like(p)
    inv_sqrt2pi = 1.0 / math.sqrt(2.0 * math.pi)
    for _ in range(iterations):
        s = np.clip(p[:, 1], 0.2, None)
        u = (yy - p[:, 0]) / s
        phi = np.exp(-0.5 * u * u) * inv_sqrt2pi
        cdf = 0.5 * (1.0 + special.erf(u / math.sqrt(2.0)))
        r = d64 - (p[:, 2] + p[:, 3] * cdf)
        j0 = -p[:, 3] * phi / s
        j1 = j0 * u
        jac = (j0, j1, np.ones_like(u), cdf)
        jtj = np.empty((w, 4, 4))
        jtr = np.empty((w, 4))
        for i in range(4):
            jtr[:, i] = np.sum(jac[i] * r, axis=0)
            for j in range(i, 4):
                v = np.sum(jac[i] * jac[j], axis=0)
                jtj[:, i, j] = v
                jtj[:, j, i] = v
        jtj *= 1.0 + 1e-3 * np.eye(4)[None]  # Levenberg damping
        jtj += eye
        try:
            step = np.linalg.solve(jtj, jtr[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return np.full(w, np.nan), np.zeros(w, dtype=bool)
        step[:, 0] = np.clip(step[:, 0], -1.0, 1.0)
        step[:, 1] = np.clip(step[:, 1], -0.5 * p[:, 1], 0.5 * p[:, 1])
        p = p + step
    ok = (
        np.all(np.isfinite(p), axis=1)
        & (np.abs(step[:, 0]) < 0.02)
        & (p[:, 1] > 0.2)
        & (p[:, 1] < n / 2.0)
        & (p[:, 3] > 0)
        & (np.abs(p[:, 0] - y_safe) < 1.5)
    )
    return p[:, 0], ok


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
    min_contrast: float = 6.0,
    smooth_columns: int = 3,
    smooth_passes: int = 1,
    level_offset: int = 3,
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
    min_contrast : float
        Minimum heap/background contrast of a valid column, in noise std.
    smooth_columns : int
        Columns averaged around each column before the search (noise; see :func:`refine_surface`).
    smooth_passes : int
        Vertical [1, 2, 1] smoothing passes before the sub-pixel search.
    level_offset : int
        Distance (px) from the edge of the local level measurements; about 2 blur sigmas + 1
        (the least, for ``mass``: see :func:`refine_surface`).

    Returns
    -------
    Surface
        ``y`` and ``valid`` for every ROI column, in frame coordinates.

    Raises
    ------
    InputError
        Bad image, ROI outside the frame, unknown method, or no heap found.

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
        raise InputError("no heap in frame (no bright/dark two-level columns reach the base)")
    if half_window is not None:
        hw = int(half_window)
    elif method == "mass":
        # room for the widest window and the deep heap-level strip below it
        hw = max(3 * f + 6, _MASS_LEVEL_ROWS + _MASS_K_MAX + 4)
    else:
        hw = 3 * f + 6
    hw = max(3, min(hw, sub.shape[0] // 2 - 2))
    # the levels' along-surface averages span several grains (their texture is noise), >= 33 columns
    level_columns = max(16, int(round(6.0 * grain_px))) if grain_px else 16
    yc, has = coarse_surface(mask, f, sub.shape[1])
    # the opening erodes narrow tops (the apex) by up to ~f px: centre the band a little higher
    y, valid, contrast, noise = refine_surface(
        sub, yc - 0.5 * f, has, method=method, half_window=hw, min_contrast=min_contrast, smooth_columns=smooth_columns,
        smooth_passes=smooth_passes, level_offset=level_offset,
        floor=floor, level_columns=level_columns,
    )
    if floor is not None:
        # the plate itself is not surface; a crossing below the base row is a misfit
        valid &= ~(y > floor + 0.5)
        if valid.any():
            valid &= contrast >= _MIN_RELATIVE_CONTRAST * float(np.median(contrast[valid]))
    valid &= _consistent(y, valid, tol=max(8.0, 2.0 * f))
    y = np.where(valid, y, np.nan)
    if not valid.any():
        raise InputError("no heap in frame (no column with a measurable background-to-heap edge)")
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
