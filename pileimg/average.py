"""Deviation of a profile from the straight line of the angle of repose (the paper's Fig. 1c).

δ(h) = x(h) − (h_m − h)/γ, binned in h: mean, std and count per bin.  Both
the image pipeline (cm) and the simulator (lattice units) use it.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from pileimg.errors import InputError

__all__ = ["deviation", "deviation_profile", "bin_edges"]


def deviation(h: ArrayLike, x: ArrayLike, *, gamma: float, h_m: float | ArrayLike) -> np.ndarray:
    """Pointwise δ = x − (h_m − h)/γ.

    Parameters
    ----------
    h, x : array_like, shape (n,)
        Heights above the base and distances from the apex axis (one length unit).
    gamma : float
        tan of the angle of repose (> 0).
    h_m : float or array_like, shape (n,)
        Apex height, one value or one per point (e.g. per frame).

    Returns
    -------
    ndarray, shape (n,)
        δ in the length unit of ``x``.
    """
    hh = np.asarray(h, dtype=float)
    xx = np.asarray(x, dtype=float)
    if hh.shape != xx.shape or hh.ndim != 1:
        raise InputError(f"h and x must be 1-D arrays of one length, got shapes {hh.shape} and {xx.shape}")
    if not (math.isfinite(gamma) and gamma > 0):
        raise InputError(f"gamma must be a positive number, got {gamma!r}")
    hm = np.asarray(h_m, dtype=float)
    if hm.ndim not in (0, 1) or (hm.ndim == 1 and hm.shape != hh.shape):
        raise InputError(f"h_m must be a number or have the shape of h, {hh.shape}, got {hm.shape}")
    if not np.all(np.isfinite(hm)):
        raise InputError("h_m must be finite")
    return xx - (hm - hh) / gamma


def bin_edges(h: ArrayLike, bin_width: float, *, origin: float = 0.0) -> np.ndarray:
    """Edges ``origin + k * bin_width`` covering all finite ``h``."""
    if not (math.isfinite(bin_width) and bin_width > 0):
        raise InputError(f"bin_width must be a positive number, got {bin_width!r}")
    hh = np.asarray(h, dtype=float)
    hh = hh[np.isfinite(hh)]
    if hh.size == 0:
        raise InputError("no finite heights to bin")
    k0 = math.floor((hh.min() - origin) / bin_width)
    k1 = math.floor((hh.max() - origin) / bin_width) + 1
    return origin + bin_width * np.arange(k0, k1 + 1, dtype=float)


def deviation_profile(
    h: ArrayLike,
    x: ArrayLike,
    *,
    gamma: float,
    h_m: float | ArrayLike,
    bin_width: float | None = None,
    edges: ArrayLike | None = None,
    keep_empty: bool = False,
) -> pd.DataFrame:
    """Mean, std and count of δ(h) = x(h) − (h_m − h)/γ in bins of h.

    Parameters
    ----------
    h, x : array_like, shape (n,)
        Surface points of one or many profiles (one length unit: cm or lattice units).
    gamma : float
        tan of the angle of repose.
    h_m : float or array_like, shape (n,)
        Apex height; one per point to average profiles of different heights.
    bin_width : float, optional
        Bin width in h (bins at multiples of it). Give this or ``edges``.
    edges : array_like, shape (m + 1,), optional
        Increasing bin edges; bins are half-open ``[e_i, e_{i+1})``, the last one closed.
        Points outside are ignored.
    keep_empty : bool
        Keep bins without points (count 0, NaN mean and std).

    Returns
    -------
    pandas.DataFrame
        Columns ``h`` (bin centre), ``mean``, ``std`` (sample std, ddof=1; NaN
        for a single point) and ``count`` (int), one row per bin, by increasing h.
    """
    d = deviation(h, x, gamma=gamma, h_m=h_m)
    hh = np.asarray(h, dtype=float)
    if (bin_width is None) == (edges is None):
        raise InputError("give exactly one of bin_width and edges")
    if edges is None:
        assert bin_width is not None  # exactly one of the two is given (checked above)
        e = bin_edges(hh, float(bin_width))
    else:
        e = np.asarray(edges, dtype=float)
    if e.ndim != 1 or e.size < 2 or not np.all(np.isfinite(e)) or np.any(np.diff(e) <= 0):
        raise InputError("edges must be a finite, strictly increasing 1-D array of at least 2 values")
    ok = np.isfinite(hh) & np.isfinite(d) & (hh >= e[0]) & (hh <= e[-1])
    idx = np.clip(np.searchsorted(e, hh[ok], side="right") - 1, 0, e.size - 2)
    dv = d[ok]
    nb = e.size - 1
    count = np.bincount(idx, minlength=nb)
    s1 = np.bincount(idx, weights=dv, minlength=nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / count
        # two-pass for the variance: exact around each bin's mean
        resid = dv - mean[idx]
        ss = np.bincount(idx, weights=resid * resid, minlength=nb)
        std = np.sqrt(ss / (count - 1))
    std[count < 2] = np.nan
    out = pd.DataFrame({"h": 0.5 * (e[:-1] + e[1:]), "mean": mean, "std": std, "count": count.astype(np.int64)})
    if not keep_empty:
        out = out[out["count"] > 0].reset_index(drop=True)
    return out
