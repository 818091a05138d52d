"""Deviation of a profile from the straight line of the angle of repose (the paper's Fig. 1c).

δ(h) = x(h) − (h_m − h)/γ, binned in h: mean, std and count per bin.  Both
the image pipeline (cm) and the simulator (lattice units) use it;
:func:`deviation_from_fit` is the one way to take γ and each profile's h_m
from a joint fit (``analyze``, ``simulate`` and ``compare`` all call it).
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from pileimg.errors import InputError
from pileimg.profiles import COLUMNS, ProfileTable, profile_groups

if TYPE_CHECKING:
    from pileimg.fit.result import FitResult

__all__ = ["deviation", "deviation_profile", "deviation_from_fit", "bin_edges"]

log = logging.getLogger(__name__)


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
    """Edges ``origin + k * bin_width`` covering all finite ``h``.

    Parameters
    ----------
    h : array_like, shape (n,)
        Heights (any length unit).
    bin_width : float
        Bin width (> 0, unit of ``h``).
    origin : float
        One of the edges.

    Returns
    -------
    ndarray, shape (m + 1,)
        Increasing edges, the first at or below ``min(h)``, the last above ``max(h)``.
    """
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

    Examples
    --------
    Exact points of eq. (3) with the polenta constants (``gamma = 0.98``, ``l_e = 1.5 mm``; cm):
    δ(h) is the tail's own ``l_e ln(h_m / h)``, largest at the foot and zero at the apex.

    >>> import numpy as np
    >>> from pileimg.models import DryTail
    >>> h = np.arange(0.25, 5.0, 0.5)                         # cm: two points in each 1 cm bin
    >>> x = DryTail(gamma=0.98, l_e=0.15, h_m=5.0).x_of_h(h)   # cm
    >>> dp = deviation_profile(h, x, gamma=0.98, h_m=5.0, bin_width=1.0)
    >>> print(dp.round(4).to_string(index=False))
      h   mean    std  count
    0.5 0.3670 0.1165      2
    1.5 0.1827 0.0357      2
    2.5 0.1047 0.0213      2
    3.5 0.0539 0.0152      2
    4.5 0.0160 0.0118      2
    >>> bool(np.allclose(dp["mean"], [np.mean(0.15 * np.log(5.0 / h[k:k + 2])) for k in range(0, 10, 2)]))
    True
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


def deviation_from_fit(
    table: ProfileTable,
    fit: FitResult,
    *,
    bin_width: float | None = None,
    edges: ArrayLike | None = None,
    by: str | None = None,
    scale: float = 1.0,
    keep_empty: bool = False,
) -> pd.DataFrame:
    """δ(h) of every profile of *table* with the fitted γ and that profile's own fitted h_m.

    Each row's profile label (:func:`pileimg.profiles.profile_labels`, the names
    :func:`pileimg.fit.fit_profiles` gives its per-profile ``h_m``) picks its h_m, then
    :func:`deviation_profile` bins the points.  Profiles the fit has no finite h_m for
    (not in the fit, or h_m undefined) are left out, with a log warning saying how many.

    Parameters
    ----------
    table : ProfileTable
        The profiles, shape (n rows); normally the table *fit* was made on (length unit of the table).
    fit : FitResult
        A joint fit with one h_m per profile (:func:`pileimg.fit.fit_profiles`).
    bin_width : float, optional
        Bin width in h, in units of *scale*. Give this or ``edges``.
    edges : array_like, shape (m + 1,), optional
        Increasing bin edges in units of *scale*.
    by : {None, "sample", "time", "side"}
        Bin each value of this column separately; the value then leads each row in a
        column of that name (``analyze`` bins the sides apart).
    scale : float
        Lengths (h, x, h_m) are divided by it before binning: the grain size l gives δ/l
        against h/l. Default 1 (the table's unit).
    keep_empty : bool
        Keep bins without points (see :func:`deviation_profile`).

    Returns
    -------
    pandas.DataFrame
        Columns ``[by,] h, mean, std, count``, one row per bin (per value of *by*), lengths
        in the table's unit divided by *scale*.

    Raises
    ------
    InputError
        No profile of *table* has a finite h_m in *fit*, a bad *by* or *scale*, or bad bins.

    Examples
    --------
    Two exact dry tails (eq. 3) of different apex heights, one of them at time 123456.5:
    each profile's h_m is found by its label, so every point of both is averaged, and
    δ(h) follows l_e ln(h_m / h) (the paper's Fig. 1c).

    >>> import numpy as np
    >>> from pileimg import DryTail, fit_profiles, make_profile_table
    >>> h = np.geomspace(0.05, 7.0, 60)
    >>> x = np.concatenate([DryTail(0.98, 0.15, 8.0).x_of_h(h), DryTail(0.98, 0.15, 9.0).x_of_h(h)])
    >>> table = make_profile_table(np.tile(h, 2), x, time=np.repeat([0.0, 123456.5], 60), units="cm")
    >>> fit = fit_profiles(table, model="dry")
    >>> sorted(round(v, 6) for v in fit.h_m.values())
    [8.0, 9.0]
    >>> d = deviation_from_fit(table, fit, bin_width=1.0)
    >>> int(d["count"].sum())
    120
    >>> top = d.iloc[-1]  # the bin [7, 8) holds h = 7 of both profiles
    >>> float(top["h"]), int(top["count"])
    (7.5, 2)
    >>> bool(np.isclose(top["mean"], 0.15 * (np.log(8 / 7) + np.log(9 / 7)) / 2))
    True
    """
    if not (math.isfinite(scale) and scale > 0):
        raise InputError(f"scale must be a positive number, got {scale!r}")
    if by is not None and (by not in COLUMNS[:3]):
        raise InputError(f"by must be sample, time or side; got {by!r}")
    df = table.data
    h_m = _row_h_m(df, fit)
    ok = np.isfinite(h_m)
    gamma = float(fit.params["gamma"].value)
    h, x, hm = df["h"].to_numpy(float) / scale, df["x"].to_numpy(float) / scale, h_m / scale
    def binned(rows: np.ndarray) -> pd.DataFrame:
        return deviation_profile(h[rows], x[rows], gamma=gamma, h_m=hm[rows], bin_width=bin_width, edges=edges,
                                 keep_empty=keep_empty)

    if by is None:
        return binned(ok)
    parts = []
    for value, rows in df.groupby(by, sort=True, observed=True).indices.items():
        m = np.zeros(len(df), dtype=bool)
        m[rows] = True
        m &= ok
        if m.any():
            parts.append(binned(m))
            parts[-1].insert(0, by, value)
    return pd.concat(parts, ignore_index=True)


def _row_h_m(df: pd.DataFrame, fit: FitResult) -> np.ndarray:
    """Each row's fitted h_m, shape (len(df),), found by its profile label; NaN where the fit has none (logged)."""
    groups = profile_groups(df)
    h_m_of = fit.h_m
    # one lookup per profile, not per row
    per_profile = np.array([h_m_of.get(label, math.nan) for label in groups.categories], dtype=float)
    h_m = per_profile[groups.codes]
    ok = np.isfinite(h_m)
    if not ok.any():
        raise InputError(f"none of the {len(groups.categories)} profile(s) has a finite h_m in the fit "
                         f"(fitted profiles: {', '.join(fit.groups[:3])}{' ...' if len(fit.groups) > 3 else ''})")
    missing = int(np.count_nonzero(~np.isfinite(per_profile)))
    if missing:
        log.warning("deviation: %d of %d profile(s) (%d point(s)) left out: the fit gives them no finite h_m",
                    missing, len(groups.categories), int(np.count_nonzero(~ok)))
    return h_m
