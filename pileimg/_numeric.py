"""Private numeric helpers of the image modules: fast equivalents of NumPy calls (the same values,
without their per-call overhead), running means and a robust scale.

Each fast equivalent is tested against the NumPy call it replaces (``tests/pileimg/test_numeric.py``).
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy import special

__all__ = ["iclip", "median1d", "median_rows", "first_true_rows", "first_crossing", "running_mean", "robust_std",
           "step_edge"]


def iclip(a: np.ndarray, lo: int | np.ndarray, hi: int | np.ndarray) -> np.ndarray:
    """``np.clip`` of an integer array (the same values), without its per-call overhead.

    Parameters
    ----------
    a : ndarray of int
        Values.
    lo, hi : int or ndarray of int
        Bounds (broadcast against ``a``).

    Returns
    -------
    ndarray of int
        ``np.clip(a, lo, hi)``.
    """
    return np.minimum(np.maximum(a, lo), hi)


def median1d(a: np.ndarray) -> float:
    """``np.median`` of a non-empty 1-D array (the same value), without its overhead.

    Parameters
    ----------
    a : ndarray, shape (n,)
        Values, ``n >= 1``.

    Returns
    -------
    float
        The median (NaN if ``a`` has a NaN, as ``np.median``).
    """
    s = np.sort(a)
    n = s.size
    if np.isnan(s[-1]):  # NaN sorts last; np.median propagates it
        return float(np.median(a))
    return s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2


def median_rows(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=0)`` (the same values), by sorting networks for 2 to 4 rows.

    Parameters
    ----------
    a : ndarray, shape (n, W)
        Values, ``n`` rows.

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


def first_true_rows(a: np.ndarray) -> np.ndarray:
    """``np.argmax(a, axis=0)`` of a boolean array (first True row per column, 0 where none).

    Parameters
    ----------
    a : ndarray of bool, shape (n, W)
        Flags per row and column.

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


def first_crossing(band: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
    return iclip(i1, 1, band.shape[1] - 1), found


def running_mean(v: np.ndarray, use: np.ndarray, half: int) -> np.ndarray:
    """Mean of ``v[use]`` within ``+-half`` columns of each column; where none, the nearest such means
    interpolated (constant beyond the ends); NaN everywhere if ``use`` is empty.

    Parameters
    ----------
    v : ndarray, shape (W,)
        Values per column.
    use : ndarray of bool, shape (W,)
        Columns whose values count.
    half : int
        Half width of the window (columns).

    Returns
    -------
    ndarray, shape (W,)
        The running means.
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


#: ``Phi^-1(3/4)``: the MAD of a normal distribution in standard deviations (scipy's ``scale="normal"``).
_NORMAL_MAD = float(special.ndtri(0.75))


def robust_std(x: np.ndarray, *, about: float | None = None) -> float:
    """Normal-consistent median absolute deviation: :func:`scipy.stats.median_abs_deviation` with ``scale="normal"``.

    The same value as that call (the same median, divided by the same ``Phi^-1(3/4)``), without
    its argument handling, which costs about 0.7 ms a call: a fifth of a frame's extraction,
    where this runs twice a frame.

    Parameters
    ----------
    x : ndarray
        Values (any shape; all of them count).
    about : float, optional
        The centre the deviations are taken from; default the median of ``x``.

    Returns
    -------
    float
        ``median(|x - centre|) / Phi^-1(3/4)``: the standard deviation for normal data.
    """
    a = np.asarray(x, dtype=float).ravel()
    centre = float(np.median(a)) if about is None else float(about)
    return float(np.median(np.abs(a - centre)) / _NORMAL_MAD)


def step_edge(total: np.ndarray, start: np.ndarray, stop: np.ndarray, before: np.ndarray, after: np.ndarray, *,
              known: np.ndarray | float = 0.0) -> np.ndarray:
    """Area-equivalent step edge: where a sharp step holds the same grey as a window.

    A window from ``start`` to ``stop`` (px, pixel boundaries) holds level ``before`` above
    the edge ``e`` and ``after`` below it, plus ``known`` grey of its own (a plate's part):
    ``before (e - start) + after (stop - e) + known = total``. Blurring moves intensity but
    keeps its sum, so ``e`` is exact for any blur the window holds. The one estimator of the
    ``area`` and ``mass`` sub-pixel methods and of the plate's edge.

    Parameters
    ----------
    total : ndarray, shape (W,)
        Grey summed over the window (grey levels x px).
    start, stop : ndarray, shape (W,)
        The window's top and bottom boundaries (px).
    before, after : ndarray, shape (W,)
        Levels above and below the edge (grey levels).
    known : ndarray of shape (W,) or float
        Grey in the window that is neither level's (grey levels x px).

    Returns
    -------
    ndarray, shape (W,)
        The edge (px); inf or NaN where ``before == after``.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        edge: np.ndarray = (after * stop - before * start + known - total) / (after - before)
    return edge
