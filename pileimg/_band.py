"""The refinement band and the crossing of its local mid level: what every sub-pixel method starts from.

A narrow band of full-resolution rows around the coarse edge is gathered column-major (each
column's rows contiguous; only the band is read at full resolution), averaged over neighbouring
columns and smoothed along the rows; the crossing of the level midway between the local background
and heap levels is then found in every column at once (:func:`crossing`).
"""

from __future__ import annotations

import numpy as np

from pileimg._numeric import first_crossing, iclip, median_rows

__all__ = ["smooth3", "gather", "gather_band", "crossing", "edge_window"]


def smooth3(a: np.ndarray, passes: int) -> np.ndarray:
    """``passes`` [1, 2, 1]/4 filters along axis 1, keeping only the samples filtered every time.

    Parameters
    ----------
    a : ndarray, shape (W, n)
        Samples, filtered along each row.
    passes : int
        Number of filter passes.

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


def gather(img: np.ndarray, start: np.ndarray, n: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows ``start[c] .. start[c] + n - 1`` (clipped to the image) of every column c, averaged
    over neighbouring columns; column-major (one column's samples contiguous).

    Parameters
    ----------
    img : ndarray, shape (H, W)
        Grey image (any dtype; uint8 and float32 take a fast path).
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
    neigh = [cols if d == 0 else iclip(cols + d, 0, w - 1) for d in range(-half, half + 1)]
    scale = np.float32(1.0 / (2 * half + 1))
    if img.dtype in (np.uint8, np.float32) and n <= h and half <= 128:
        # each column's rows are one strided run of the image: view all runs as the rows of a
        # 2-D array and pick them with a 1-D index (no (n, W) index arithmetic)
        runs = np.lib.stride_tricks.as_strided(flat, shape=(flat.size - (n - 1) * stride, n),
                                               strides=(item, stride * item), writeable=False)
        s0 = iclip(start, 0, h - n)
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
    idx = iclip(start[:, None] + np.arange(n)[None, :], 0, h - 1) * stride + cols[:, None]
    centre = np.take(flat, idx)
    if half == 0:
        return centre.astype(np.float32), centre
    total: np.ndarray = np.zeros(idx.shape, dtype=np.float32)
    for nb in neigh:
        total += centre if nb is cols else np.take(flat, idx + (nb - cols)[:, None])
    return total * scale, centre


def gather_band(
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
    method : str
        Sub-pixel method: ``mass`` lets the band run past the image's bottom.
    half_window : int
        Half height of the band (px).
    smooth_columns : int
        Columns averaged around each column.
    smooth_passes : int
        Vertical [1, 2, 1]/4 passes.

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
    top = iclip(top, 0, h - reach - 1)
    # smooth a band `smooth_passes` rows taller on each side, so every kept row is filtered
    # alike wherever the band starts (shift equivariance)
    sp = int(max(0, smooth_passes))
    avg, centre = gather(img, top - sp, 2 * hw + 1 + 2 * sp, smooth_columns)
    # column-major (float32): a column's samples are contiguous, so per-column windows are cheap views
    return top, inside, smooth3(avg, sp), centre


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
        Strided view of every run of ``2 k + 2`` samples of ``btf``; None if a band is shorter
        (then every column is flagged: not found, its crossing kept).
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
    ib = cb_s + iclip(d, 1, n_b - 1)
    ia = iclip(np.minimum(i_s + k, last_s - 1), 0, n_b - 2)  # near the plate: as low as possible
    b_s = 0.5 * (btf[ib] + btf[ib - 1])
    a_s = 0.5 * (btf[cb_s + ia] + btf[cb_s + iclip(np.minimum(ia + 1, last_s), 0, n_b - 1)])
    t_s = 0.5 * (a_s + b_s)
    if windows is None:
        # a band shorter than the window holds no crossing with both levels k rows away: flagged
        return a_s, b_s, t_s, np.zeros(i_s.shape, dtype=bool), i_s
    lo = iclip(d, 0, n_b - nw)
    j1, f2_s = first_crossing(windows[cb_s + lo], t_s)
    return a_s, b_s, t_s, f2_s, lo + j1


def crossing(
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
    b0 = median_rows(bt[:, :m].T)
    # first heap level: the band's lowest rows above the plate
    low_rows = iclip(last[None, :] - np.arange(m)[:, None], 0, n_b - 1)
    a0 = median_rows(btf[cb[None, :] + low_rows])
    i1, found = first_crossing(bt, 0.5 * (a0 + b0))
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


def edge_window(i1: np.ndarray, n_b: int, *, k: int) -> tuple[np.ndarray, np.ndarray]:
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
