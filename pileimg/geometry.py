"""Base line, tilt, apex, and the split of a surface into the two sides x(h).

Image coordinates are px with y downwards (see :mod:`pileimg.surface`);
everything after :func:`to_base_frame` is in cm, with ``u`` along the base
(to the right) and ``h`` the height above it.  Tilt is corrected by rotating
the surface *points* (in cm, so non-square pixels are handled), never the
image, so no interpolation touches the sub-pixel surface.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, stats
from skimage.measure import LineModelND, ransac

from pileimg.errors import InputError

__all__ = [
    "TILT_THRESHOLD_DEG",
    "BaseLine",
    "fit_base_line",
    "detect_base",
    "detect_plate",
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
    """

    intercept_px: float
    slope: float = 0.0
    slope_ci: tuple[float, float] = (0.0, 0.0)
    n_points: int = 0
    source: str = "scene"
    residual_rms_px: float = float("nan")
    stderr_px: float = float("nan")
    stderr_column_px: float = float("nan")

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
    def horizontal(cls, y_px: float) -> "BaseLine":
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
    mad = 1.4826 * float(np.median(np.abs(r - np.median(r))))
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
    s = max(1.4826 * float(np.median(np.abs(rr))), float(np.std(rr, ddof=2)))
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
    at_column: float | None = None,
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
    at_column : float, optional
        Column where the result's ``stderr_px`` holds (the apex); default the points' median.

    Returns
    -------
    BaseLine
        The detected line (``source="detected"``), in px.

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
    with warnings.catch_warnings():  # "model is not valid" when no flat line exists: handled below
        warnings.simplefilter("ignore", UserWarning)
        model, inl = ransac(
            pts, LineModelND, min_samples=2, residual_threshold=residual_px, max_trials=200, is_model_valid=flat,
            rng=gen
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
    base = fit_base_line(pts[sel, 0], pts[sel, 1], decorrelate=decorrelate, at_column=at_column)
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


def _plate_candidates(img: np.ndarray, *, block_px: int) -> np.ndarray:
    """Candidate plate-edge points: the strongest row steps of each block of columns.

    Vertical differences ``|I[r+1] - I[r]|`` summed over blocks of ``block_px`` columns, less their
    running median over rows (so grain texture, spread over many rows, drops out); up to four peaks
    per block, those above a quarter of its highest.

    Parameters
    ----------
    img : ndarray of float32, shape (H, W)
        Grey image region.
    block_px : int
        Columns per block.

    Returns
    -------
    ndarray, shape (n, 3)
        Per candidate: block centre column (px), edge row (px, between two pixel rows), prominence
        (grey levels summed over the block).

    Raises
    ------
    InputError
        Fewer than three candidates.
    """
    H, W = img.shape
    d = np.abs(np.diff(img, axis=0))  # (H-1, W): edge between rows r and r+1 at r + 0.5
    nb = W // block_px
    blocks = d[:, : nb * block_px].reshape(H - 1, nb, block_px).sum(axis=2)
    prom = blocks - ndimage.median_filter(blocks, size=(15, 1), mode="nearest")
    pts = []
    for b in range(nb):
        col = prom[:, b]
        peaks = np.argsort(col)[::-1][:4]
        top = col[peaks[0]]
        for p in peaks:
            if col[p] > 0.25 * top and col[p] > 0:
                pts.append(((b + 0.5) * block_px - 0.5, p + 0.5, col[p]))
    if len(pts) < 3:
        raise InputError("cannot detect the base: no horizontal edge in the image (give base_y_px in the scene)")
    return np.array(pts, dtype=float)


def _plate_line(
    P: np.ndarray, *, width: int, block_px: int, max_slope: float, rng: np.random.Generator,
) -> tuple[float, float]:
    """The plate's top edge through the candidates: the upper of the two best-supported flat lines.

    RANSAC (:func:`skimage.measure.ransac`) finds the nearly horizontal line through the candidates
    of the most blocks, then a second one through the rest; of two lines of similar support (60 %)
    the upper one is the plate's top (the lower may be its bottom edge).

    Parameters
    ----------
    P : ndarray, shape (n, 3)
        Candidates from :func:`_plate_candidates`.
    width : int
        Columns of the region (px); lines are compared at its centre.
    block_px : int
        Columns per block.
    max_slope : float
        Steepest line accepted (rows per column).
    rng : numpy.random.Generator
        Random source of RANSAC.

    Returns
    -------
    intercept : float
        Row of the line at column 0 (px).
    slope : float
        Rows per column.

    Raises
    ------
    InputError
        No flat line through candidates of three blocks.
    """
    def flat(model: LineModelND, *_: object) -> bool:
        dd = model.direction
        return abs(dd[0]) > 0 and abs(dd[1] / dd[0]) <= max_slope

    thr = 1.5 + 0.5 * block_px * max_slope  # the edge moves within a block by up to block * slope
    lines: list[tuple[float, float, int]] = []  # (row at x = 0, slope, blocks supporting)
    remaining = np.ones(len(P), dtype=bool)
    for _ in range(2):
        sub = P[remaining]
        if sub.shape[0] < 3:
            break
        with warnings.catch_warnings():  # "model is not valid" when no flat line exists: handled below
            warnings.simplefilter("ignore", UserWarning)
            model, inl = ransac(sub[:, :2], LineModelND, min_samples=2, residual_threshold=thr, max_trials=300,
                                is_model_valid=flat, rng=rng)
        if model is None or inl is None:
            break
        support = len(np.unique(sub[inl, 0]))
        if support < 3:
            break
        fit = np.polyfit(sub[inl, 0], sub[inl, 1], 1, w=sub[inl, 2])
        lines.append((float(fit[1]), float(fit[0]), support))
        idx = np.nonzero(remaining)[0]
        remaining[idx[inl]] = False
    if not lines:
        raise InputError("cannot detect the base: no straight, nearly horizontal edge (give base_y_px in the scene)")
    best = max(lines, key=lambda t: t[2])
    chosen = min((ln for ln in lines if ln[2] >= 0.6 * best[2]), key=lambda t: t[0] + t[1] * width / 2)
    return chosen[0], chosen[1]


def _near_heap(heap_columns: np.ndarray | None, width: int, *, need: int, margin_px: int) -> np.ndarray:
    """Columns under or near the heap, widened as far as enough bare plate remains.

    Parameters
    ----------
    heap_columns : ndarray of bool, shape (W,), optional
        Columns where the heap stands on the plate (in the region's columns).
    width : int
        Columns of the region (W).
    need : int
        Bare columns wanted: the margin ``3 * margin_px`` is used if it leaves ``2 * need``.
    margin_px : int
        Columns kept clear around the heap.

    Returns
    -------
    ndarray of bool, shape (W,)
        Near the heap (all False without ``heap_columns``).
    """
    near = np.zeros(width, dtype=bool)
    if heap_columns is not None:
        hc = np.asarray(heap_columns, dtype=bool)
        if hc.any():
            # the tail thins out over a few l_e beyond the last column it visibly covers: keep wider
            # clear of it where enough bare plate remains
            for m in (max(margin_px, 3 * margin_px), margin_px):
                near = ndimage.binary_dilation(hc, iterations=max(1, m))
                if (~near).sum() >= 2 * need:
                    break
    return near


def _edge_width(img: np.ndarray, r_edge: np.ndarray, wcols: np.ndarray) -> float:
    """Blur of the plate's edge (px, a Gaussian's sigma) from the 10-90 % rise of its median step profile.

    Parameters
    ----------
    img : ndarray of float32, shape (H, W)
        Grey image region.
    r_edge : ndarray of int, shape (W,)
        Row per column whose top boundary is nearest the edge line.
    wcols : ndarray of int, shape (n,)
        Columns to take the median over (bare plate: no grain texture above the edge).

    Returns
    -------
    float
        Edge width (px); 1 where the profile shows no step.
    """
    H = img.shape[0]
    ks = np.arange(-12, 12)
    steps = np.diff(img, axis=0)[np.clip(r_edge[wcols][None, :] - 1 + ks[:, None], 0, H - 2), wcols[None, :]]
    prof = np.abs(np.median(steps, axis=1))
    prof = np.maximum(prof - np.median(prof), 0.0)
    if prof.sum() > 0:
        # 10-90 % rise of the step (2.563 sigma for a Gaussian blur): robust to noise in the tails
        cum = np.cumsum(prof) / prof.sum()
        return float(np.interp(0.9, cum, ks) - np.interp(0.1, cum, ks)) / 2.563
    return 1.0


def _plate_edge_rows(
    img: np.ndarray, yl: np.ndarray, wcols: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel row of the plate's edge in every column, by the area method, near a line.

    The row where a step between the levels above and below holds the same amount of grey as
    the transition rows (exact for any blur the window holds: it spans 2.5 edge widths, at least
    4 rows above and 5 below).

    Parameters
    ----------
    img : ndarray of float32, shape (H, W)
        Grey image region.
    yl : ndarray, shape (W,)
        The edge line's row per column (px).
    wcols : ndarray of int, shape (n,)
        Columns that measure the edge's width.

    Returns
    -------
    y_col : ndarray, shape (W,)
        Edge row per column (px).
    delta : ndarray, shape (W,)
        Level above minus level below the edge (grey levels).
    """
    H, W = img.shape
    cols = np.arange(W)
    r_edge = np.floor(yl + 0.5).astype(int)  # the edge's boundary r_edge - 0.5 .. + 0.5
    # the transition window must hold the whole blurred edge, or its area is cut: its width from
    # the median step profile across the columns (1 px blur: 4 rows above, 5 below)
    width = _edge_width(img, r_edge, wcols)
    up = int(min(12, max(4, math.ceil(2.5 * width))))
    log.debug("plate edge width %.2f px: window %d rows above, below", width, up)
    below = max(1, min(up + 1, int(H - 1 - np.max(yl))))  # rows of plate below the transition (thin plates)
    r_top = np.clip(r_edge - up, 0, H - 1)
    r_bot = np.clip(r_edge + below, 0, H - 1)
    # levels as means, not medians: grain shading is skewed (bright caps, dark gaps), and the area
    # method needs the level the transition rows would have without the edge
    L_above = np.mean(np.stack([img[np.clip(r_top - k, 0, H - 1), cols] for k in (1, 2, 3)]), axis=0)
    L_below = img[r_bot, cols] if below == 1 else np.mean(
        np.stack([img[np.clip(r_bot - k, 0, H - 1), cols] for k in range(0, 2)]), axis=0)
    delta = L_above - L_below
    n_trans = r_bot - r_top  # rows summed (those above r_bot; r_bot itself is the below level)
    frac = np.zeros(W)
    for k in range(int(np.max(n_trans))):
        rr = np.clip(r_top + k, 0, H - 1)
        inside = k < n_trans
        frac += np.where(inside, (img[rr, cols] - L_below) / np.where(delta == 0, 1.0, delta), 0.0)
    return r_top - 0.5 + frac, delta  # area-equivalent step from the top of row r_top


def _plate_columns(
    y_col: np.ndarray, yl: np.ndarray, delta: np.ndarray, near: np.ndarray, *, noise: float, need: int,
    heap_given: bool,
) -> np.ndarray:
    """Columns whose edge row goes into the plate's line: a clear edge of the plate's sign, bare if enough.

    Parameters
    ----------
    y_col, yl, delta : ndarray, shape (W,)
        Measured edge row (px), the RANSAC line's row (px), step across the edge (grey levels).
    near : ndarray of bool, shape (W,)
        Columns near the heap.
    noise : float
        Robust noise of the image (grey levels, std).
    need : int
        Fewest columns accepted.
    heap_given : bool
        Whether heap columns were given (a warning when the edge must be taken under the heap).

    Returns
    -------
    ndarray of bool, shape (W,)
        Columns to fit.

    Raises
    ------
    InputError
        The edge shows clearly in fewer than ``need`` columns.
    """
    strong = (np.abs(delta) > 4 * noise) & (np.abs(y_col - yl) < 2.5)
    # the plate's contrast has one sign against the background and may have the other under the
    # heap: take the sign of the bare plate where it is known
    bare = strong & ~near
    pool = bare if bare.sum() >= need else strong
    sgn = float(np.sign(np.median(delta[pool]))) if pool.any() else 0.0
    clear = strong & (np.sign(delta) == sgn)
    if sgn == 0 or clear.sum() < need:
        raise InputError(f"cannot detect the base: the edge shows in only {int(clear.sum())} columns "
                         f"(need {need}; give base_y_px in the scene)")
    sel = clear & ~near if (clear & ~near).sum() >= need else clear
    if heap_given and (sel & near).any():
        log.warning("the plate shows bare in only %d columns: its edge is also taken under the heap, where the "
                    "grains' shading can shift it by a few tenths of a pixel (give base_y_px for accuracy)",
                    int((clear & ~near).sum()))
    return sel


def detect_plate(
    image: np.ndarray,
    *,
    roi: tuple[int, int, int, int] | None = None,
    heap_columns: np.ndarray | None = None,
    at_column: float | None = None,
    max_tilt_deg: float = 5.0,
    min_fraction: float = 0.05,
    margin_px: int = 20,
    block_px: int = 32,
    rng: np.random.Generator | int | None = 0,
) -> BaseLine:
    """The plate's top edge found in the image itself: the longest straight, nearly horizontal edge.

    Unlike :func:`detect_base` it needs no heap surface on the plate, so it works on half-height
    fields, thin plates (a few rows down to the frame's bottom), plates darker or brighter than
    the pile or the background, and a plate partly hidden by the heap.

    1. Vertical differences ``|I[r+1] - I[r]|`` summed over blocks of ``block_px`` columns, less
       their running median over rows (so grain texture, spread over many rows, drops out):
       peaks per block are candidate edge rows.
    2. RANSAC (:func:`skimage.measure.ransac`) finds the nearly horizontal line through the
       candidates of the most blocks; of two such lines of similar support the upper one is the
       plate's top (the lower may be its bottom edge).
    3. Per column, the edge row to sub-pixel precision by the area method: the row where a step
       between the levels above and below holds the same amount of grey (exact for any blur the
       window holds: it spans 2.5 edge widths, from the 10-90 % rise of the median step profile
       over bare columns, at least 4 rows above and 5 below).
    4. Theil-Sen (:func:`fit_base_line`) over the columns of bare plate (not ``heap_columns``,
       with ``margin_px`` around them, where the heap's tail lies on the plate); when too few
       are bare, over every column with a clear edge.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        Grey frame or field (any brightness polarity).
    roi : (x0, y0, x1, y1), optional
        Region searched (px, half-open, in *image* rows).
    heap_columns : ndarray of bool, shape (W,), optional
        Columns where the heap stands on the plate (from a surface); they and ``margin_px``
        columns around them are left out of the final fit when enough others remain.
    at_column : float, optional
        Column where the result's ``stderr_px`` holds (the apex).
    max_tilt_deg : float
        Steepest plate accepted (degrees, in px units).
    min_fraction : float
        Smallest fraction of the columns the edge must show in.
    margin_px, block_px : int
        See above; ``3 * margin_px`` is left clear of the heap where enough bare columns remain.
    rng : Generator or int or None
        Random source of RANSAC (fixed by default: reproducible).

    Returns
    -------
    BaseLine
        In *image* rows and columns, ``source = "detected"``.

    Raises
    ------
    InputError
        No straight, nearly horizontal edge in enough columns (the message names ``base_y_px``).
    """
    a = np.asarray(image)
    if a.ndim != 2:
        raise InputError(f"detect_plate expects a grey (H, W) image, got shape {a.shape}")
    H0, W0 = a.shape
    x0, y0, x1, y1 = (0, 0, W0, H0) if roi is None else (int(v) for v in roi)
    x1, y1 = min(x1, W0), min(y1, H0)
    img = a[y0:y1, x0:x1].astype(np.float32)
    H, W = img.shape
    if H < 6 or W < 3 * block_px:
        raise InputError(f"cannot detect the base: image region {W}x{H} px too small (give base_y_px in the scene)")
    need = max(20, int(min_fraction * W))
    P = _plate_candidates(img, block_px=block_px)
    max_slope = math.tan(math.radians(max_tilt_deg))
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    icpt, slope = _plate_line(P, width=W, block_px=block_px, max_slope=max_slope, rng=gen)
    near = _near_heap(None if heap_columns is None else np.asarray(heap_columns, dtype=bool)[x0:x1], W,
                      need=need, margin_px=margin_px)
    # --- sub-pixel edge per column (area method) -------------------------------------------
    cols = np.arange(W)
    yl = icpt + slope * cols  # rows (centres): the edge lies between floor(yl) and ceil(yl)
    wcols = cols[~near] if (~near).sum() >= need else cols  # bare plate: no grain texture above the edge
    y_col, delta = _plate_edge_rows(img, yl, wcols)
    noise = 1.4826 * float(np.median(np.abs(np.diff(img[: max(8, H // 4)], axis=1)))) / math.sqrt(2) + 1e-3
    sel = _plate_columns(y_col, yl, delta, near, noise=noise, need=need, heap_given=heap_columns is not None)
    ac = None if at_column is None else float(at_column) - x0
    base = fit_base_line(cols[sel].astype(float), y_col[sel], decorrelate=4, at_column=ac)
    if abs(base.slope) > max_slope:
        raise InputError("cannot detect the base: the straightest edge is too steep for a plate (give base_y_px)")
    # back to image coordinates
    return dataclasses.replace(base, intercept_px=base.intercept_px + y0 - base.slope * x0,
                               stderr_column_px=base.stderr_column_px + x0)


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
