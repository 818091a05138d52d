"""Sub-pixel surface rows in a band around a first guess: one function per method.

The second, fine half of :func:`pileimg.surface.extract_surface`. :func:`refine_surface` gathers
a band of full-resolution rows around the coarse edge and finds, in every column at once, the
crossing of the level midway between the local background and heap levels
(``pileimg._band``); each sub-pixel method of :data:`~pileimg.choices.SUBPIXEL_METHODS` is then
one function of that :class:`Crossing`, chosen from :data:`EDGE_METHODS`. The accuracy and cost of
each are in the docs (``docs/subpixel.md``).

Columns where the answer is not trustworthy (too little contrast, the band leaving the image, a
failed fit) get ``valid = False`` and ``y = NaN``: they are flagged, never filled in.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy import special

from pileimg._band import crossing, edge_window, gather_band
from pileimg._numeric import first_crossing, median1d, running_mean, step_edge
from pileimg.choices import DEFAULT_METHOD, SUBPIXEL_METHODS
from pileimg.errors import InputError

__all__ = ["Crossing", "EDGE_METHODS", "refine_surface", "default_half_window", "edge_threshold", "edge_linear",
           "edge_area", "edge_parabola", "edge_erf", "edge_mass"]

log = logging.getLogger(__name__)

#: Gauss-Newton iterations of the ``erf`` fit.
_ERF_ITERATIONS = 8
#: Rows averaged for the heap level of the ``mass`` method (a deep strip: the texture of a thin
#: strip at a fixed depth below the surface need not have the texture's mean).
_MASS_LEVEL_ROWS = 12
#: Largest half window (rows) of the ``mass`` method.
_MASS_K_MAX = 8


@dataclass(frozen=True, eq=False)
class Crossing:
    """The band around the coarse edge and the crossing of its local mid level: every method's input.

    Attributes
    ----------
    bt : ndarray of float32, shape (W, n_b)
        The smoothed band, column-major: ``bt[c, i]`` is image row ``top[c] + i`` of column c.
    top : ndarray of int, shape (W,)
        Image row of the band's first row (px).
    i1 : ndarray of int, shape (W,)
        First band row at or above the local mid level.
    a, b, t : ndarray, shape (W,)
        Local heap and background levels and their mean (grey levels).
    last : ndarray of int, shape (W,)
        Last band row lying wholly above the plate (for ``mass``, also inside the image).
    last_img : ndarray of int, shape (W,)
        Last band row whose smoothing saw image rows only.
    ok : ndarray of bool, shape (W,)
        Columns trusted so far (inside the image, a crossing, enough contrast).
    floor : ndarray of shape (W,), or None
        Row of the plate surface per column (px).
    k : int
        Distance (rows) from the crossing at which the local levels are read.
    level_columns : int
        ``mass`` only: half width (columns) of the along-surface level averages.
    """

    bt: np.ndarray
    top: np.ndarray
    i1: np.ndarray
    a: np.ndarray
    b: np.ndarray
    t: np.ndarray
    last: np.ndarray
    last_img: np.ndarray
    ok: np.ndarray
    floor: np.ndarray | None
    k: int
    level_columns: int


#: What a method returns: the surface row per column (px) and the columns it could measure (None: all).
EdgeResult = tuple[np.ndarray, "np.ndarray | None"]


def edge_threshold(e: Crossing) -> EdgeResult:
    """``threshold``: the integer crossing of the mid level, reported at the pixel boundary.

    Parameters
    ----------
    e : Crossing
        The band and its crossing.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : None
        Every column the crossing found.
    """
    return e.top + e.i1 - 0.5, None


def edge_linear(e: Crossing) -> EdgeResult:
    """``linear``: linear interpolation of the mid-level crossing between the two rows around it.

    Parameters
    ----------
    e : Crossing
        The band and its crossing.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : None
        Every column the crossing found.
    """
    w, n_b = e.bt.shape
    btf = e.bt.reshape(-1)
    cb = np.arange(w) * n_b
    p1 = btf[cb + e.i1]
    p0 = btf[cb + (e.i1 - 1)]
    denom = p1 - p0
    frac = np.where(denom > 0, (e.t - p0) / np.where(denom > 0, denom, 1.0), 0.5)
    return e.top + (e.i1 - 1) + frac, None


def edge_area(e: Crossing) -> EdgeResult:
    """``area``: the area-equivalent step edge of the ``2 k + 2`` rows around the crossing.

    Exact for any symmetric or asymmetric blur and for sloped edges (the definition of the
    surface; ``pileimg._numeric.step_edge``, samples clipped to the local levels); rows below
    the plate count as heap.

    Parameters
    ----------
    e : Crossing
        The band and its crossing.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : None
        Every column the crossing found.
    """
    band, a, b = e.bt.T, e.a, e.b
    n_b, w = band.shape
    lo, win = edge_window(e.i1, n_b, k=e.k)
    # noise beyond the levels is not edge: samples clipped to [b, a]; rows below the plate count as heap
    v = np.where(win > e.last[None, :], a[None, :], np.clip(band[win, np.arange(w)], b, np.maximum(a, b)))
    start = e.top + lo - 0.5
    return step_edge(v.sum(axis=0, dtype=np.float64), start, start + win.shape[0], b, a), None


def edge_parabola(e: Crossing) -> EdgeResult:
    """``parabola``: vertex of a parabola through the largest gradient near the crossing and its neighbours.

    Parameters
    ----------
    e : Crossing
        The band and its crossing.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : ndarray of bool, shape (W,)
        Whether the peak is inside the window and the vertex within 1 px of it.
    """
    band, i1, top = e.bt.T, e.i1, e.top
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


def edge_erf(e: Crossing) -> EdgeResult:
    """``erf``: least-squares fit of a Gaussian-blurred step to the ``2 k + 2`` rows around the crossing.

    Rows below the plate are taken at the heap level; the fit starts from the ``linear`` edge.

    Parameters
    ----------
    e : Crossing
        The band and its crossing.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : ndarray of bool, shape (W,)
        Whether the fit converged to a plausible step (positive height, width under half the window).
    """
    n_b = e.bt.shape[1]
    band = e.bt.T
    lo, win = edge_window(e.i1, n_b, k=e.k)
    data = np.where(win > e.last[None, :], e.a[None, :], band[win, np.arange(band.shape[1])])
    y_lin, _ = edge_linear(e)
    return _erf_fit(data, (e.top + lo).astype(np.float64), y_lin, e.a, e.b, iterations=_ERF_ITERATIONS)


def edge_mass(e: Crossing) -> EdgeResult:
    """``mass``: the area-equivalent edge of a column window's summed intensity, with the plate.

    The edge of a fixed window (``_mass_fixed_window``), its window and level distance widened to
    2 and 3 measured spreads of the edge (up to 8 rows; never narrowed below ``k``).

    Parameters
    ----------
    e : Crossing
        The band and its crossing.

    Returns
    -------
    y : ndarray, shape (W,)
        Surface row (px).
    ok : ndarray of bool, shape (W,)
        Columns the edge was measured in.
    """
    bt, i1, ok, k = e.bt, e.i1, e.ok, e.k
    n_b = bt.shape[1]
    yb_band = (np.asarray(e.floor, dtype=np.float64) - e.top) if e.floor is not None else np.full(bt.shape[0], np.inf)
    # symmetric truncation of a blurred step cancels: a window of +-2 spreads of the edge
    # (measured) holds it, the levels are read 3 spreads away
    kw_m, kl_m = k, k
    for _ in range(4):
        y_m, m_ok, spread = _mass_fixed_window(bt, i1, yb_band, kw_m, kl_m, ok, level_columns=e.level_columns,
                                               last_row=e.last_img)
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
    return e.top + y_m, m_ok


#: The sub-pixel methods by name (the keys are :data:`~pileimg.choices.SUBPIXEL_METHODS`).
EDGE_METHODS: Mapping[str, Callable[[Crossing], EdgeResult]] = {
    "threshold": edge_threshold,
    "linear": edge_linear,
    "area": edge_area,
    "parabola": edge_parabola,
    "erf": edge_erf,
    "mass": edge_mass,
}


def default_half_window(method: str, scale: int) -> int:
    """Half height (px) of the refinement band for a method on a coarse grid of ``scale``.

    Parameters
    ----------
    method : str
        One of :data:`~pileimg.choices.SUBPIXEL_METHODS`.
    scale : int
        Coarse grid factor of the segmentation (px per coarse px).

    Returns
    -------
    int
        ``3 * scale + 6`` (the coarse edge's uncertainty and the level rows), for ``mass`` at
        least room for its widest window and the deep heap-level strip below it.
    """
    hw = 3 * scale + 6
    return max(hw, _MASS_LEVEL_ROWS + _MASS_K_MAX + 4) if method == "mass" else hw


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
        One of :data:`~pileimg.choices.SUBPIXEL_METHODS`.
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
    floor : ndarray, shape (W,), optional
        Row of the plate surface per column (px). Heap levels are measured
        only above it, and pixels below it count as heap (``mass``: as plate,
        at the plate's level), so a plate of another brightness does not bias
        the thin foot of the heap; columns with less than about 2.5 px of heap
        above it are not valid (flagged).
    level_columns : int
        ``mass`` only: half width (columns) of the averages of the heap and plate
        levels along the surface (several grains; :func:`pileimg.surface.extract_surface` uses 6 grains, >= 16).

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
    top, inside, bt, centre = gather_band(img, y0, has, method=method, half_window=hw,
                                          smooth_columns=smooth_columns, smooth_passes=sp)
    n_b = bt.shape[1]
    # noise of the raw image, from the band's unsmoothed top rows (background); row-major, so
    # that the std sums in the same order as ever
    raw_top = np.ascontiguousarray(centre[:, sp : sp + max(4, hw // 2)].T, dtype=np.float32)
    noise_c = raw_top.std(axis=0, ddof=1)
    noise = float(median1d(noise_c[inside])) if inside.any() else float("nan")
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
    i1, found, a, b, t = crossing(bt, last, k=k, m=max(2, hw // 4))
    contrast = a - b
    sd_ref = max(noise, 0.5) if math.isfinite(noise) else 0.5
    ok = inside & found & (contrast > min_contrast * sd_ref / math.sqrt(max(1, smooth_columns)))
    edge = Crossing(bt=bt, top=top, i1=i1, a=a, b=b, t=t, last=last, last_img=last_img, ok=ok, floor=floor, k=k,
                    level_columns=level_columns)
    y, method_ok = EDGE_METHODS[method](edge)
    if method_ok is not None:
        ok &= method_ok
    ok &= np.isfinite(y)
    y = np.where(ok, y, np.nan)
    return y, ok, np.where(inside, contrast, np.nan), noise


def _mass_fixed_window(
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
        return running_mean(a_col, use & ok_a & (a_rows + ra - 0.5 + kl <= yb), level_columns)

    b0, _ = rows_mean(i1 - 1 - kl - r, r)
    a0 = heap_level(i1)
    i2, f2 = first_crossing(bt, np.where(np.isfinite(a0), 0.5 * (a0 + b0), np.inf))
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
    p = running_mean(p_col, use & near & ok_p, level_columns)
    hi_c = np.clip(hi, 0, n_b - 1)
    lo_c = np.clip(lo, 0, n_b - 1)
    s = cs[cols, hi_c + 1] - cs[cols, lo_c]
    y1 = lo - 0.5
    y2 = hi + 0.5
    ye = np.minimum(yb, y2)
    y = step_edge(s, y1, ye, b, a, known=np.where(near, p * (y2 - ye), 0.0))
    ok = ok_b & (lo >= 0) & (hi + 1 <= end) & (a - b > 0) & np.isfinite(y)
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
