"""The plate's line, found in the image or on a surface's bare-plate stretch.

:func:`detect_plate` finds it in the image itself, :func:`detect_base` on the flat bare-plate
stretch of a heap's surface. Both look for the longest straight, nearly horizontal edge with RANSAC and fit the
:class:`~pileimg.geometry.BaseLine` through it by Theil-Sen (:func:`pileimg.geometry.fit_base_line`).
Where no plate shows, they raise :class:`~pileimg.errors.NoPlateError` (the scene must then give
``base_y_px``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import warnings

import numpy as np
from scipy import ndimage

from pileimg._numeric import robust_std, step_edge
from pileimg.errors import InputError, NoHeapError, NoPlateError
from pileimg.geometry import BaseLine, fit_base_line

__all__ = ["detect_base", "detect_plate"]

log = logging.getLogger(__name__)


def _flat_line_inliers(points: np.ndarray, *, max_slope: float, residual: float, max_trials: int,
                       rng: np.random.Generator) -> np.ndarray | None:
    """Inliers of the nearly horizontal line through the most points (RANSAC, :func:`skimage.measure.ransac`).

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        Points ``(column, row)`` (px).
    max_slope : float
        Steepest line accepted (rows per column).
    residual : float
        Inlier distance (px).
    max_trials : int
        RANSAC trials.
    rng : numpy.random.Generator
        Random source of RANSAC.

    Returns
    -------
    ndarray of bool, shape (n,), or None
        The line's inliers; None when no line is flat enough.
    """
    # imported here: skimage.measure (and the SciPy it loads) costs the frame workers, which
    # unpickle a Calibration but never look for the plate, a quarter of a second each
    from skimage.measure import LineModelND, ransac

    def flat(model: LineModelND, *_: object) -> bool:
        d = model.direction
        return abs(d[0]) > 0 and abs(d[1] / d[0]) <= max_slope

    with warnings.catch_warnings():  # "model is not valid" when no flat line exists: None
        warnings.simplefilter("ignore", UserWarning)
        model, inl = ransac(points, LineModelND, min_samples=2, residual_threshold=residual, max_trials=max_trials,
                            is_model_valid=flat, rng=rng)
    return None if model is None or inl is None else inl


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
    NoPlateError
        No bare plate visible: give ``base_y_px`` in the scene.
    NoHeapError
        A flat line but no heap standing above it (the surface is bare plate).
    """
    c = np.asarray(columns, dtype=float)
    yy = np.asarray(y, dtype=float)
    v = np.asarray(valid, dtype=bool) & np.isfinite(yy)
    need = max(20, int(min_fraction * c.size))
    if v.sum() < need:
        raise NoPlateError("cannot detect the base: too few valid surface points (give base_y_px in the scene)")
    cv, yv = c[v], yy[v]
    low = yv >= np.median(yv)
    pts = np.column_stack([cv[low], yv[low]])
    if pts.shape[0] < need:
        raise NoPlateError("cannot detect the base: no bare plate visible (give base_y_px in the scene)")
    max_slope = math.tan(math.radians(max_tilt_deg))
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    inl = _flat_line_inliers(pts, max_slope=max_slope, residual=residual_px, max_trials=200, rng=gen)
    if inl is None or inl.sum() < need:
        raise NoPlateError("cannot detect the base: no straight, nearly horizontal plate edge found (give base_y_px)")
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
        raise NoPlateError("cannot detect the base: surface points lie below every flat stretch, no plate "
                         "visible (give base_y_px in the scene)")
    if np.mean(off > tol) < 0.1:
        raise NoHeapError("cannot detect the base: no heap stands above the flat part (give base_y_px in the scene)")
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
    NoPlateError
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
        raise NoPlateError("cannot detect the base: no horizontal edge in the image (give base_y_px in the scene)")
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
    NoPlateError
        No flat line through candidates of three blocks.
    """
    thr = 1.5 + 0.5 * block_px * max_slope  # the edge moves within a block by up to block * slope
    lines: list[tuple[float, float, int]] = []  # (row at x = 0, slope, blocks supporting)
    remaining = np.ones(len(P), dtype=bool)
    for _ in range(2):
        sub = P[remaining]
        if sub.shape[0] < 3:
            break
        inl = _flat_line_inliers(sub[:, :2], max_slope=max_slope, residual=thr, max_trials=300, rng=rng)
        if inl is None:
            break
        support = len(np.unique(sub[inl, 0]))
        if support < 3:
            break
        fit = np.polyfit(sub[inl, 0], sub[inl, 1], 1, w=sub[inl, 2])
        lines.append((float(fit[1]), float(fit[0]), support))
        idx = np.nonzero(remaining)[0]
        remaining[idx[inl]] = False
    if not lines:
        raise NoPlateError("cannot detect the base: no straight, nearly horizontal edge (give base_y_px in the scene)")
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
        np.stack([img[np.clip(r_bot - k, 0, H - 1), cols] for k in range(2)]), axis=0)
    n_trans = r_bot - r_top  # rows summed (those above r_bot; r_bot itself is the below level)
    total = np.zeros(W)
    for k in range(int(np.max(n_trans))):
        total += np.where(k < n_trans, img[np.clip(r_top + k, 0, H - 1), cols], 0.0)
    return step_edge(total, r_top - 0.5, r_bot - 0.5, L_above, L_below), L_above - L_below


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
    NoPlateError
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
        raise NoPlateError(f"cannot detect the base: the edge shows in only {int(clear.sum())} columns "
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
    NoPlateError
        No straight, nearly horizontal edge in enough columns (the message names ``base_y_px``).
    InputError
        Not a grey image.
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
        raise NoPlateError(f"cannot detect the base: image region {W}x{H} px too small (give base_y_px in the scene)")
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
    # robust noise std from neighbouring pixels' differences (their std is sqrt(2) times the noise)
    noise = robust_std(np.diff(img[: max(8, H // 4)], axis=1), about=0.0) / math.sqrt(2) + 1e-3
    sel = _plate_columns(y_col, yl, delta, near, noise=noise, need=need, heap_given=heap_columns is not None)
    ac = None if at_column is None else float(at_column) - x0
    base = fit_base_line(cols[sel].astype(float), y_col[sel], decorrelate=4, at_column=ac)
    if abs(base.slope) > max_slope:
        raise NoPlateError("cannot detect the base: the straightest edge is too steep for a plate (give base_y_px)")
    # back to image coordinates
    return dataclasses.replace(base, intercept_px=base.intercept_px + y0 - base.slope * x0,
                               stderr_column_px=base.stderr_column_px + x0)
