"""Stray points (a wall, a plate reflection) dropped before a tail fit."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
from scipy.stats import median_abs_deviation

from pileimg.fit._threads import single_blas_thread
from pileimg.fit._refit import refit
from pileimg.profiles import ProfileTable

__all__ = ["drop_outliers", "OUTLIER_MADS"]

log = logging.getLogger(__name__)

#: A point is an outlier when its residual from the wet fit exceeds this many robust standard deviations.
OUTLIER_MADS = 10.0


def drop_outliers(table: ProfileTable, *, n_mad: float = OUTLIER_MADS, **kw: Any) -> tuple[ProfileTable, int]:
    """Remove points far from the wet fit (stray edges: a wall, a plate reflection), for both models.

    The wet model is the more flexible one, so a dry heap or a wet one fits it without
    systematic residuals; a point whose residual exceeds ``n_mad`` robust standard deviations
    (the normal-scaled MAD) of all residuals is dropped. One pass.

    Parameters
    ----------
    table : ProfileTable
        The profiles, shape (n rows); ``h`` and ``x`` in the table's length unit (cm, px or
        lattice units).
    n_mad : float
        Threshold in robust standard deviations of the wet fit's residuals (dimensionless).
    **kw
        Passed to :func:`pileimg.fit.fit_profiles` (``hmin``, ``grain_size``...).

    Returns
    -------
    (ProfileTable, int)
        The table without the outliers, and how many were dropped.
    """
    with single_blas_thread():
        fit = refit(table, "wet", kw)
    if fit is None or fit.fitted_h is None:
        return table, 0
    e = np.asarray(fit.residuals, dtype=float)
    scale = float(median_abs_deviation(e, scale="normal"))
    if not scale > 0:
        return table, 0
    bad = np.abs(e) > n_mad * scale
    if not bad.any():
        return table, 0
    df = table.data
    hmin = kw.get("hmin")
    # fit_tail keeps the input order after the hmin cut: fitted point i is row used[i]
    used = np.flatnonzero(df["h"].to_numpy(float) >= hmin) if hmin is not None else np.arange(len(df))
    if used.size != e.size:
        return table, 0
    keep_rows = np.ones(len(df), dtype=bool)
    keep_rows[used[bad]] = False
    out = ProfileTable(df[keep_rows].reset_index(drop=True), table.meta)
    log.info("dropped %d outlier point(s) (> %g robust sigma from the wet fit)", int(bad.sum()), n_mad)
    return out, int(bad.sum())
