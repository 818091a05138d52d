"""Base line, tilt, apex, and the split of a surface into the two sides x(h).

Finding the plate's line (in the image or on a surface) is :mod:`pileimg.plate`'s; the line,
its fit and its error are here.

Image coordinates are px with y downwards (see :mod:`pileimg.surface`);
everything after :func:`to_base_frame` is in cm, with ``u`` along the base
(to the right) and ``h`` the height above it.  Tilt is corrected by rotating
the surface *points* (in cm, so non-square pixels are handled), never the
image, so no interpolation touches the sub-pixel surface.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from pileimg._numeric import robust_std
from pileimg.errors import InputError

__all__ = [
    "TILT_THRESHOLD_DEG",
    "BaseLine",
    "fit_base_line",
    "line_stderr",
    "combine_base_lines",
    "to_base_frame",
    "find_apex",
    "split_sides",
]

log = logging.getLogger(__name__)

#: Tilt correction runs only when the base slope's 95% confidence interval
#: excludes zero *and* the tilt exceeds this (degrees): below it the rotation
#: moves points by less than 1e-3 of their distance from the pivot, well under
#: the surface error.
TILT_THRESHOLD_DEG = 0.05


@dataclass(frozen=True)
class BaseLine:
    """The plate's surface line in the image, ``y = intercept_px + slope * column`` (px).

    Attributes
    ----------
    intercept_px, slope : float
        Line in px (rows per column).
    slope_ci : (float, float)
        95% confidence interval of the slope (equal to ``(slope, slope)`` for a given base).
    n_points : int
        Points the fit used (0 for a base given in the scene).
    source : str
        ``"scene"`` or ``"detected"``.
    residual_rms_px : float
        RMS residual of the inliers (px); NaN for a given base.
    stderr_px : float
        1-sigma uncertainty (px) of the base row at ``stderr_column_px`` (the heap's apex column
        where known), from the scatter of the fit's inliers with their correlation along the
        columns taken into account; NaN when unknown (a base given in the scene).
    stderr_column_px : float
        Column (px) at which ``stderr_px`` holds; NaN when unknown.
    systematic_px : float
        The part of ``stderr_px`` that is a systematic allowance rather than scatter (px; 0 when
        none), added in quadrature (the surface's sub-pixel edge on a bare plate,
        :data:`pileimg.calibration.SURFACE_BASE_SYSTEMATIC_PX`).
    """

    intercept_px: float
    slope: float = 0.0
    slope_ci: tuple[float, float] = (0.0, 0.0)
    n_points: int = 0
    source: str = "scene"
    residual_rms_px: float = float("nan")
    stderr_px: float = float("nan")
    stderr_column_px: float = float("nan")
    systematic_px: float = 0.0

    def y_at(self, column: np.ndarray | float) -> np.ndarray | float:
        """Row of the base at ``column``.

        Parameters
        ----------
        column : float or ndarray
            Image column(s) (px).

        Returns
        -------
        float or ndarray
            Row(s) of the base line (px), shape of ``column``.
        """
        return self.intercept_px + self.slope * np.asarray(column, dtype=float)

    def tilt_deg(self, px_per_cm_x: float = 1.0, px_per_cm_y: float = 1.0) -> float:
        """Tilt of the base in degrees (physical units; positive when it descends to the right in the image).

        Parameters
        ----------
        px_per_cm_x, px_per_cm_y : float
            Image scale along columns and rows (px/cm); equal for square pixels.

        Returns
        -------
        float
            ``atan(slope * px_per_cm_x / px_per_cm_y)`` in degrees.
        """
        return math.degrees(math.atan(self.slope * px_per_cm_x / px_per_cm_y))

    def measurably_tilted(
        self, px_per_cm_x: float = 1.0, px_per_cm_y: float = 1.0, *, threshold_deg: float = TILT_THRESHOLD_DEG
    ) -> bool:
        """Whether the slope's 95% CI excludes zero and ``|tilt| > threshold_deg``.

        Parameters
        ----------
        px_per_cm_x, px_per_cm_y : float
            Image scale along columns and rows (px/cm).
        threshold_deg : float
            Smallest tilt worth correcting (degrees).

        Returns
        -------
        bool
            True when tilt correction should run.
        """
        lo, hi = self.slope_ci
        return (lo > 0 or hi < 0) and abs(self.tilt_deg(px_per_cm_x, px_per_cm_y)) > threshold_deg

    @classmethod
    def horizontal(cls, y_px: float) -> BaseLine:
        """A horizontal base at row ``y_px``, as given by a scene's ``base_y_px``.

        Parameters
        ----------
        y_px : float
            Row of the plate's surface (px).

        Returns
        -------
        BaseLine
            Slope 0, ``source="scene"``.
        """
        return cls(intercept_px=float(y_px))


def fit_base_line(columns: np.ndarray, y: np.ndarray, *, source: str = "detected", decorrelate: int = 1,
                  at_column: float | None = None) -> BaseLine:
    """Theil-Sen line through plate points (robust to a minority of outliers).

    Parameters
    ----------
    columns, y : ndarray, shape (n,)
        Points on the plate's surface (px).
    source : str
        Recorded in the result.
    decorrelate : int
        The slope's confidence interval is computed from every ``decorrelate``-th point (by
        column): neighbouring surface columns share smoothing, so their errors are correlated
        and the full set would give too narrow an interval.
    at_column : float, optional
        Column (px) at which ``stderr_px`` of the result holds (the apex column); default the
        middle of the points.

    Returns
    -------
    BaseLine
        The line (px), its slope interval and the row error ``stderr_px`` at ``at_column``.

    Raises
    ------
    InputError
        Fewer than 3 finite points.
    """
    # imported here: scipy.stats costs the frame workers, which never fit a base, half a second each
    from scipy import stats

    c = np.asarray(columns, dtype=float)
    yy = np.asarray(y, dtype=float)
    ok = np.isfinite(c) & np.isfinite(yy)
    c, yy = c[ok], yy[ok]
    if c.size < 3 or np.ptp(c) == 0:
        raise InputError(f"base line needs at least 3 points in different columns, got {c.size}")
    res = stats.theilslopes(yy, c, alpha=0.95)
    # intercept as the median of y - slope x: scipy's median(y) - slope median(x) is off for points
    # in two clusters (a plate bare only at both ends of a tilted line)
    slope = float(res.slope)
    icpt = float(np.median(yy - slope * c))
    # Theil-Sen's intercept (median of y minus slope times median of x) moves with one-sided
    # outliers: drop points beyond 3 robust sigmas and fit the inliers again
    r = yy - (icpt + slope * c)
    mad = robust_std(r)
    keep = np.abs(r - np.median(r)) <= 3.0 * max(mad, 1e-9)
    if 3 <= keep.sum() < c.size and np.ptp(c[keep]) > 0:
        c, yy = c[keep], yy[keep]
        res = stats.theilslopes(yy, c, alpha=0.95)
        slope = float(res.slope)
        icpt = float(np.median(yy - slope * c))
        r = yy - (icpt + slope * c)
    lo, hi = float(res.low_slope), float(res.high_slope)
    if decorrelate > 1:
        order = np.argsort(c, kind="stable")[:: int(decorrelate)]
        if order.size >= 3 and np.ptp(c[order]) > 0:
            sub = stats.theilslopes(yy[order], c[order], alpha=0.95)
            lo, hi = float(sub.low_slope), float(sub.high_slope)
    c0 = float(np.median(c)) if at_column is None else float(at_column)
    return BaseLine(icpt, slope, (lo, hi), int(c.size), source, float(np.sqrt(np.mean(r * r))),
                    line_stderr(c, r, c0), c0)


def line_stderr(columns: np.ndarray, residuals: np.ndarray, at_column: float) -> float:
    """1-sigma error (px) of a fitted line's row at ``at_column``.

    The least-squares formula ``s^2 (pi / (2 n) + (c0 - mean c)^2 / Sxx)`` (``pi / 2``: the intercept is
    a median, see :func:`fit_base_line`) with ``n`` and ``Sxx`` reduced
    by the residuals' correlation along the columns (``n_eff = n / (1 + 2 sum_k rho_k)``, lags up
    to 10 columns) and ``s`` the larger of the residuals' std and MAD-based scatter: neighbouring
    columns share smoothing and codec blocks, so they are not independent.

    Parameters
    ----------
    columns, residuals : ndarray, shape (n,)
        Columns of the points (px) and their residuals from the line (px).
    at_column : float
        Column (px).

    Returns
    -------
    float
        The standard error of the line's row there (px); NaN for fewer than 3 points.
    """
    c = np.asarray(columns, dtype=float)
    r = np.asarray(residuals, dtype=float)
    n = c.size
    if n < 3:
        return float("nan")
    order = np.argsort(c, kind="stable")
    rr = r[order] - np.mean(r)
    # the residuals' std (they are the fit's inliers already): the MAD understates heavy tails
    s = max(robust_std(r, about=float(np.mean(r))), float(np.std(rr, ddof=2)))
    var0 = float(np.dot(rr, rr))
    corr = 0.0
    if var0 > 0:
        for k in range(1, min(10, n - 2) + 1):
            rho = float(np.dot(rr[:-k], rr[k:])) / var0
            if rho <= 0:
                break  # sum only the positive head of the autocorrelation
            corr += rho
    inflate = 1.0 + 2.0 * corr
    sxx = float(np.sum((c - c.mean()) ** 2))
    # the intercept is a median of y - slope x (variance pi/2 times the mean's); Theil-Sen's slope
    # is ~90 % efficient, taken as least squares'
    var = s * s * inflate * (0.5 * math.pi / n + ((at_column - c.mean()) ** 2 / sxx if sxx > 0 else 0.0))
    return float(math.sqrt(var))


def combine_base_lines(lines: list[BaseLine], *, at_column: float) -> BaseLine:
    """One base from several detections of the same (fixed) plate, e.g. on successive frames.

    Rows at ``at_column`` and slopes are averaged with weights ``1 / stderr_px**2`` (equal weights
    where unknown); the result's ``stderr_px`` is the larger of the weighted-mean error and the
    scatter of the rows over ``sqrt(n)`` (errors shared by all frames, e.g. from the plate's own
    texture, do not average out, and the scatter shows when the stderrs are too small). The slope
    interval is the narrowest single one, re-centred: kept conservative.

    Parameters
    ----------
    lines : list of BaseLine
        At least one.
    at_column : float
        Column (px) of the combined ``stderr_px`` (the apex).

    Returns
    -------
    BaseLine
        The combined line (px).
    """
    if not lines:
        raise InputError("combine_base_lines needs at least one base line")
    if len(lines) == 1:
        return lines[0]
    y0 = np.array([float(b.y_at(at_column)) for b in lines])
    sl = np.array([b.slope for b in lines])
    se = np.array([b.stderr_px for b in lines])
    w = 1.0 / se**2 if np.all(np.isfinite(se) & (se > 0)) else np.ones(len(lines))
    y = float(np.sum(w * y0) / np.sum(w))
    slope = float(np.sum(w * sl) / np.sum(w))
    err = max(math.sqrt(1.0 / float(np.sum(w))) if np.all(np.isfinite(se) & (se > 0)) else 0.0,
              float(np.std(y0, ddof=1)) / math.sqrt(len(lines)))
    k = int(np.argmin([hi - lo for lo, hi in (b.slope_ci for b in lines)]))
    lo, hi = lines[k].slope_ci
    shift = slope - lines[k].slope
    return BaseLine(y - slope * at_column, slope, (lo + shift, hi + shift), int(sum(b.n_points for b in lines)),
                    "detected", float(np.median([b.residual_rms_px for b in lines])), err, float(at_column))


def to_base_frame(
    columns: np.ndarray,
    y: np.ndarray,
    *,
    base: BaseLine,
    px_per_cm_x: float,
    px_per_cm_y: float,
    correct_tilt: bool,
    pivot_column: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Surface points in the frame of the base: ``u`` along it and ``h`` above it (cm).

    Parameters
    ----------
    columns, y : ndarray, shape (n,)
        Surface points (px, image coordinates).
    base : BaseLine
        The plate line.
    px_per_cm_x, px_per_cm_y : float
        Scales of the image (px/cm); ``px_per_cm_y`` of the full frame.
    correct_tilt : bool
        Rotate the points by the base's tilt about the pivot. Without it the
        base is taken as horizontal at its row under the pivot.
    pivot_column : float, optional
        Column of the rotation pivot on the base (px); default the mean column.

    Returns
    -------
    u, h : ndarray, shape (n,)
        cm; ``u`` is measured from the pivot (positive to the right of the image), ``h`` upwards.
    """
    c = np.asarray(columns, dtype=float)
    yy = np.asarray(y, dtype=float)
    pc = float(np.nanmean(c)) if pivot_column is None else float(pivot_column)
    px, py = pc / px_per_cm_x, float(base.y_at(pc)) / px_per_cm_y
    X, Y = c / px_per_cm_x - px, yy / px_per_cm_y - py
    if not correct_tilt:
        return X, -Y
    th = math.atan(base.slope * px_per_cm_x / px_per_cm_y)
    ct, st = math.cos(th), math.sin(th)
    return X * ct + Y * st, X * st - Y * ct


def find_apex(
    u: np.ndarray, h: np.ndarray, *, method: str = "lines", band: tuple[float, float] = (0.5, 0.9)
) -> tuple[float, float]:
    """Apex of a heap: position of its axis and its height.

    Parameters
    ----------
    u, h : ndarray, shape (n,)
        Surface points in the base frame (any length unit).
    method : str
        ``"lines"``: intersection of straight lines fitted to both flanks over
        heights ``band`` (fractions of the highest point), robust for a sharp
        apex; falls back to ``"max"`` when a flank is missing. ``"max"``: the
        highest point of the surface smoothed over 5 points.
    band : (float, float)
        Height band of the flank fits, fractions of the top height.

    Returns
    -------
    (u_apex, h_apex) : (float, float)

    Raises
    ------
    InputError
        Fewer than 5 finite points.
    """
    uu = np.asarray(u, dtype=float)
    hh = np.asarray(h, dtype=float)
    ok = np.isfinite(uu) & np.isfinite(hh)
    uu, hh = uu[ok], hh[ok]
    if uu.size < 5:
        raise InputError(f"apex needs at least 5 surface points, got {uu.size}")
    order = np.argsort(uu)
    uu, hh = uu[order], hh[order]
    k = min(5, uu.size)
    smooth = np.convolve(hh, np.ones(k) / k, mode="same")
    i = int(np.argmax(smooth[k // 2 : uu.size - k // 2]) + k // 2) if uu.size > k else int(np.argmax(hh))
    u_max, h_top = float(uu[i]), float(smooth[i])
    if method == "max":
        return u_max, h_top
    if method != "lines":
        raise InputError(f"unknown apex method {method!r}; choose 'lines' or 'max'")
    lo, hi = band[0] * h_top, band[1] * h_top
    sel = (hh >= lo) & (hh <= hi)
    left, right = sel & (uu < u_max), sel & (uu > u_max)
    if left.sum() < 5 or right.sum() < 5:
        return u_max, h_top
    bl, al = _robust_line(uu[left], hh[left])
    br, ar = _robust_line(uu[right], hh[right])
    if not (bl > 0 > br):
        return u_max, h_top
    ua = (ar - al) / (bl - br)
    return float(ua), float(al + bl * ua)


def _robust_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """Least-squares line with one pass of 3-MAD outlier rejection; returns (slope, intercept)."""
    b, a = np.polyfit(x, y, 1)
    r = y - (a + b * x)
    mad = robust_std(r)
    keep = np.abs(r) <= 3 * mad if mad > 0 else np.ones_like(r, dtype=bool)
    if keep.sum() >= 3:
        b, a = np.polyfit(x[keep], y[keep], 1)
    return float(b), float(a)


def split_sides(
    u: np.ndarray,
    h: np.ndarray,
    *,
    u_apex: float,
    sides: tuple[str, ...] = ("left", "right"),
    h_min: float = 0.0,
    contiguous: bool = True,
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Split surface points into the sides' profiles x(h), x measured from the apex axis.

    Parameters
    ----------
    u, h : ndarray, shape (n,)
        Surface points in the base frame.
    u_apex : float
        Position of the apex axis.
    sides : tuple of str
        Which sides to return (``"left"``, ``"right"``).
    h_min : float
        Points at or below this height (the plate) are dropped.
    contiguous : bool
        Keep only the points between the apex and the heap's foot, i.e. closer
        to the axis than the first point at or below ``h_min`` (beyond it lies
        bare plate, and whatever lies on it is not this heap).

    Returns
    -------
    dict
        ``side -> (h, x)``, arrays sorted by increasing ``x``; ``x >= 0`` on both sides.
    """
    uu = np.asarray(u, dtype=float)
    hh = np.asarray(h, dtype=float)
    fin = np.isfinite(uu) & np.isfinite(hh)
    ok = fin & (hh > h_min)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for side in sides:
        if side not in ("left", "right"):
            raise InputError(f"side must be 'left' or 'right', got {side!r}")
        x = (uu - u_apex) if side == "right" else (u_apex - uu)
        m = ok & (x >= 0)
        if contiguous:
            foot = fin & (x >= 0) & (hh <= h_min)
            if foot.any():
                m &= x < x[foot].min()
        order = np.argsort(x[m], kind="stable")
        out[side] = (hh[m][order], x[m][order])
    return out
