"""Base line, tilt, apex, and the split of a surface into the two sides x(h).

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
from scipy import stats
from skimage.measure import LineModelND, ransac

from pileimg.errors import InputError

__all__ = [
    "TILT_THRESHOLD_DEG",
    "BaseLine",
    "fit_base_line",
    "detect_base",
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
    """

    intercept_px: float
    slope: float = 0.0
    slope_ci: tuple[float, float] = (0.0, 0.0)
    n_points: int = 0
    source: str = "scene"
    residual_rms_px: float = float("nan")

    def y_at(self, column: np.ndarray | float) -> np.ndarray | float:
        """Row of the base at ``column`` (px)."""
        return self.intercept_px + self.slope * np.asarray(column, dtype=float)

    def tilt_deg(self, px_per_cm_x: float = 1.0, px_per_cm_y: float = 1.0) -> float:
        """Tilt of the base in degrees (physical units; positive when it descends to the right in the image)."""
        return math.degrees(math.atan(self.slope * px_per_cm_x / px_per_cm_y))

    def measurably_tilted(
        self, px_per_cm_x: float = 1.0, px_per_cm_y: float = 1.0, *, threshold_deg: float = TILT_THRESHOLD_DEG
    ) -> bool:
        """Whether the slope's 95% CI excludes zero and ``|tilt| > threshold_deg``."""
        lo, hi = self.slope_ci
        return (lo > 0 or hi < 0) and abs(self.tilt_deg(px_per_cm_x, px_per_cm_y)) > threshold_deg

    @classmethod
    def horizontal(cls, y_px: float) -> "BaseLine":
        """A horizontal base at row ``y_px``, as given by a scene's ``base_y_px``."""
        return cls(intercept_px=float(y_px))


def fit_base_line(columns: np.ndarray, y: np.ndarray, *, source: str = "detected", decorrelate: int = 1) -> BaseLine:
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

    Raises
    ------
    InputError
        Fewer than 3 finite points.
    """
    c = np.asarray(columns, dtype=float)
    yy = np.asarray(y, dtype=float)
    ok = np.isfinite(c) & np.isfinite(yy)
    c, yy = c[ok], yy[ok]
    if c.size < 3 or np.ptp(c) == 0:
        raise InputError(f"base line needs at least 3 points in different columns, got {c.size}")
    res = stats.theilslopes(yy, c, alpha=0.95)
    slope, icpt = float(res.slope), float(res.intercept)
    # Theil-Sen's intercept (median of y minus slope times median of x) moves with one-sided
    # outliers: drop points beyond 3 robust sigmas and fit the inliers again
    r = yy - (icpt + slope * c)
    mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    keep = np.abs(r - np.median(r)) <= 3.0 * max(mad, 1e-9)
    if 3 <= keep.sum() < c.size and np.ptp(c[keep]) > 0:
        c, yy = c[keep], yy[keep]
        res = stats.theilslopes(yy, c, alpha=0.95)
        slope, icpt = float(res.slope), float(res.intercept)
        r = yy - (icpt + slope * c)
    lo, hi = float(res.low_slope), float(res.high_slope)
    if decorrelate > 1:
        order = np.argsort(c, kind="stable")[:: int(decorrelate)]
        if order.size >= 3 and np.ptp(c[order]) > 0:
            sub = stats.theilslopes(yy[order], c[order], alpha=0.95)
            lo, hi = float(sub.low_slope), float(sub.high_slope)
    return BaseLine(icpt, slope, (lo, hi), int(c.size), source, float(np.sqrt(np.mean(r * r))))


def detect_base(
    columns: np.ndarray,
    y: np.ndarray,
    valid: np.ndarray,
    *,
    max_tilt_deg: float = 5.0,
    residual_px: float = 1.0,
    min_fraction: float = 0.05,
    margin_px: int = 20,
    decorrelate: int = 4,
    require_heap: bool = True,
    rng: np.random.Generator | int | None = 0,
) -> BaseLine:
    """The plate's line from the bare-plate parts of a surface.

    Where no grains lie on it, the plate's top edge is the surface (it
    contrasts with the background like the heap does). RANSAC
    (:func:`skimage.measure.ransac`) finds the longest nearly horizontal
    straight run among the lower half of the surface points; Theil-Sen on its
    inliers gives the line and its slope's confidence interval.

    Parameters
    ----------
    columns, y, valid : ndarray, shape (W,)
        A surface (see :class:`pileimg.surface.Surface`).
    max_tilt_deg : float
        Steepest base accepted (degrees, in px units).
    residual_px : float
        RANSAC inlier distance (px).
    min_fraction : float
        Smallest fraction of the columns the plate must show in.
    margin_px : int
        Columns left out on each side of the heap (its tail lies within a pixel of the plate
        for a few ``l_e``).
    decorrelate : int
        See :func:`fit_base_line` (the surface's column smoothing correlates about 3 neighbours).
    require_heap : bool
        Demand a heap standing above the line (False for an image of the empty cell).
    rng : Generator or int or None
        Random source of RANSAC (fixed by default, so the result is reproducible).

    Raises
    ------
    InputError
        No bare plate visible: give ``base_y_px`` in the scene.
    """
    c = np.asarray(columns, dtype=float)
    yy = np.asarray(y, dtype=float)
    v = np.asarray(valid, dtype=bool) & np.isfinite(yy)
    need = max(20, int(min_fraction * c.size))
    if v.sum() < need:
        raise InputError("cannot detect the base: too few valid surface points (give base_y_px in the scene)")
    cv, yv = c[v], yy[v]
    low = yv >= np.median(yv)
    pts = np.column_stack([cv[low], yv[low]])
    if pts.shape[0] < need:
        raise InputError("cannot detect the base: no bare plate visible (give base_y_px in the scene)")
    max_slope = math.tan(math.radians(max_tilt_deg))

    def flat(model: LineModelND, *_: object) -> bool:
        d = model.direction
        return abs(d[0]) > 0 and abs(d[1] / d[0]) <= max_slope

    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    model, inl = ransac(
        pts, LineModelND, min_samples=2, residual_threshold=residual_px, max_trials=200, is_model_valid=flat, rng=gen
    )
    if model is None or inl is None or inl.sum() < need:
        raise InputError("cannot detect the base: no straight, nearly horizontal plate edge found (give base_y_px)")
    # the heap's tail approaches the plate within a pixel: leave out points near heap columns
    # (more than a pixel above the line), with a margin, so only bare plate remains
    first = fit_base_line(pts[inl, 0], pts[inl, 1])
    above = (first.y_at(cv) - yv) > residual_px
    heap_cols = np.zeros(c.size, dtype=bool)
    order = np.argsort(c)
    idx = np.searchsorted(c[order], cv)
    heap_cols[order[idx[above]]] = True
    near = np.convolve(heap_cols.astype(float), np.ones(2 * margin_px + 1), mode="same") > 0
    col_near = near[order[np.searchsorted(c[order], pts[:, 0])]]
    sel = inl & ~col_near
    if sel.sum() < max(10, need // 2):
        sel = inl
    base = fit_base_line(pts[sel, 0], pts[sel, 1], decorrelate=decorrelate)
    # a plate is the lowest line of the surface, with a heap standing clearly above it; a flat
    # stretch of an irregular surface (a photo of a sand layer) is neither
    off = base.y_at(cv) - yv  # > 0 above the line
    tol = 3.0 * max(residual_px, base.residual_rms_px)
    if np.mean(off < -tol) > 0.02:
        raise InputError("cannot detect the base: surface points lie below every flat stretch, no plate "
                         "visible (give base_y_px in the scene)")
    if require_heap and np.mean(off > tol) < 0.1:
        raise InputError("cannot detect the base: no heap stands above the flat part (give base_y_px in the scene)")
    log.debug("base detected from %d plate points: y = %.2f + %.5f x", base.n_points, base.intercept_px, base.slope)
    return base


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
    mad = np.median(np.abs(r - np.median(r))) * 1.4826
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
