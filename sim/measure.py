"""Measurements on simulated heaps: surface profiles x(h), kink densities, horizontal-shift check.

Geometry (``docs/model.md``): triangular lattice with unit nearest-neighbour distance, stored as
offset rows in arrays indexed ``[j, i]`` (row ``j = 0`` is the bottom row, next to the plate;
odd rows are shifted by +1/2). Site ``(j, i)`` has

* horizontal position ``X = i + 0.5 * (j % 2)``,
* height ``h = j * sqrt(3)/2 + h_offset`` above the plate.

**h origin.** The plate is the virtual row ``j = -1`` (a particle in row 0 moving down would
enter it), so the default ``h_offset`` is one row height, ``sqrt(3)/2``: row 0 sits at
``h = sqrt(3)/2`` and ``h`` is never zero, which ``ln(h_m / h)`` in eq. (3) needs. Pass
``h_offset=0`` for ``h = j * sqrt(3)/2``.

**x origin.** ``x`` is measured from the source column (the injection site's ``X``), positive
outwards on both sides: ``x_right = X_max - X_source`` and ``x_left = X_source - X_min``, where
``X_max`` / ``X_min`` are the outermost heap sites of the row (site centres, no grain radius).

**Kinks.** On a perfect 60° surface each row is 1/2 narrower than the row below. A step
``d = x(j) - x(j + 1)`` larger than 1/2 holds ``d - 1/2`` kinks (each kink adds ``l = 1`` to
``x``, eq. (1)); a step smaller than 1/2 (an overhang that a blocked particle holds up) has a
negative excess. The kink density per unit height is the mean positive excess per row step
divided by the row height, so that ``rho - rho_0 = -dx/dh - 1/gamma`` as in eqs. (1) and (4).
``rho_0`` counts blocked particles among the outermost heap particles of each row, per unit
height.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from sim.errors import InputError
from sim.lattice import source_x

__all__ = [
    "ROW_HEIGHT",
    "DEFAULT_H_OFFSET",
    "LatticeSurface",
    "site_x",
    "surface",
    "surface_table",
    "kink_density",
    "shift_collapse",
]

log = logging.getLogger(__name__)

ROW_HEIGHT: float = float(np.sqrt(3.0) / 2.0)
"""Vertical distance between lattice rows (lattice units)."""

DEFAULT_H_OFFSET: float = ROW_HEIGHT
"""Height of row 0 above the plate (the plate is the virtual row -1)."""


@dataclass(frozen=True)
class LatticeSurface:
    """The outermost heap particle of every occupied row of one lattice.

    Attributes
    ----------
    j : ndarray of int64, shape (n,)
        Rows holding at least one heap particle, increasing.
    h : ndarray of float64, shape (n,)
        Their heights above the plate (lattice units).
    x_right, x_left : ndarray of float64, shape (n,)
        Distance of the outermost heap site from the source column, right and left side
        (lattice units, positive outwards; may be negative for a row lying wholly on one side).
    blocked_right, blocked_left : ndarray of bool, shape (n,)
        Whether that outermost particle is blocked (wet model); all False without a mask.
    """

    j: np.ndarray
    h: np.ndarray
    x_right: np.ndarray
    x_left: np.ndarray
    blocked_right: np.ndarray
    blocked_left: np.ndarray

    def side(self, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(h, x, blocked)`` of ``"right"`` or ``"left"``.

        Parameters
        ----------
        side : {"right", "left"}

        Returns
        -------
        h, x : ndarray of float64, shape (n,)
            Heights and distances from the source column (lattice units).
        blocked : ndarray of bool, shape (n,)
        """
        if side == "right":
            return self.h, self.x_right, self.blocked_right
        if side == "left":
            return self.h, self.x_left, self.blocked_left
        raise InputError(f"side must be 'left' or 'right', got {side!r}")

    def __len__(self) -> int:
        return int(self.j.shape[0])


def site_x(j: np.ndarray | int, i: np.ndarray | int) -> np.ndarray:
    """Horizontal position ``i + (j % 2) / 2`` of sites ``(j, i)`` (lattice units).

    Parameters
    ----------
    j, i : int or ndarray of int
        Rows and columns (broadcast together).

    Returns
    -------
    ndarray of float64
    """
    j = np.asarray(j)
    return np.asarray(i, dtype=float) + 0.5 * (j % 2)


def surface(
    heap: np.ndarray,
    blocked: np.ndarray | None = None,
    *,
    x_source: float | None = None,
    h_offset: float = DEFAULT_H_OFFSET,
) -> LatticeSurface:
    """Outermost heap particles per row.

    Parameters
    ----------
    heap : array_like of bool, shape (L, L)
        Heap-particle mask indexed ``[row j, column i]``, row 0 at the plate.
    blocked : array_like of bool, shape (L, L), optional
        Blocked-particle mask (wet model); only its values on heap sites are used.
    x_source : float, optional
        ``X`` of the source column; default :func:`source_x` of the lattice width.
    h_offset : float
        Height of row 0 above the plate (lattice units); default one row height.

    Returns
    -------
    LatticeSurface
    """
    heap = np.asarray(heap)
    if heap.ndim != 2 or heap.shape[0] < 1 or heap.shape[1] < 1:
        raise InputError(f"heap mask must be a 2-D array (rows, columns), got shape {heap.shape}")
    heap = heap.astype(bool, copy=False)
    if blocked is None:
        blocked_arr = np.zeros(heap.shape, dtype=bool)
    else:
        blocked_arr = np.asarray(blocked).astype(bool, copy=False)
        if blocked_arr.shape != heap.shape:
            raise InputError(f"blocked mask shape {blocked_arr.shape} differs from heap mask shape {heap.shape}")
    n_rows, n_cols = heap.shape
    xs = source_x(n_cols) if x_source is None else float(x_source)
    rows = np.flatnonzero(heap.any(axis=1))
    sub = heap[rows]
    i_right = n_cols - 1 - np.argmax(sub[:, ::-1], axis=1)
    i_left = np.argmax(sub, axis=1)
    return LatticeSurface(
        j=rows.astype(np.int64),
        h=rows * ROW_HEIGHT + float(h_offset),
        x_right=site_x(rows, i_right) - xs,
        x_left=xs - site_x(rows, i_left),
        blocked_right=blocked_arr[rows, i_right].copy(),
        blocked_left=blocked_arr[rows, i_left].copy(),
    )


def surface_table(
    surfaces: Mapping[str, LatticeSurface] | Iterable[tuple[str, float, LatticeSurface]],
    *,
    time: float = 0.0,
    sides: Sequence[str] = ("right", "left"),
    meta: Mapping[str, object] | None = None,
) -> pd.DataFrame:
    """Profile table (lattice units, time in steps) of several surfaces, as a plain DataFrame.

    Parameters
    ----------
    surfaces : mapping sample -> LatticeSurface, or iterable of (sample, time, LatticeSurface)
        The surfaces; with a mapping every surface gets ``time``.
    time : float
        Time (lattice steps) used with a mapping.
    sides : sequence of str
        Sides to include.
    meta : mapping, optional
        Extra metadata; the h/x origins and the units are always recorded.

    Returns
    -------
    pandas.DataFrame
        Columns ``sample`` (str), ``time`` (float, steps), ``side`` (str), ``h`` and ``x``
        (float, lattice units), one row per surface row and side; the metadata (with
        ``units``) in ``attrs``. ``pileimg.runs.simulation.profile_table`` wraps it in a
        ``pileimg`` profile table.
    """
    items = [(k, time, s) for k, s in surfaces.items()] if isinstance(surfaces, Mapping) else list(surfaces)
    hs, xs, side_col, sample_col, time_col = [], [], [], [], []
    for sample, t, surf in items:
        for side in sides:
            h, x, _ = surf.side(side)
            hs.append(h)
            xs.append(x)
            side_col.append(np.full(h.shape, side, dtype=object))
            sample_col.append(np.full(h.shape, str(sample), dtype=object))
            time_col.append(np.full(h.shape, float(t)))
    full_meta = {
        "source": "sim",
        "h_origin": "plate; row j at h = j*sqrt(3)/2 + h_offset (default h_offset = sqrt(3)/2: plate = row -1)",
        "x_origin": "source column, outermost heap site centre, positive outwards",
        **dict(meta or {}),
    }
    units = {"h": "lattice", "x": "lattice", "time": "steps"}
    units.update(dict(full_meta.get("units") or {}))  # type: ignore[call-overload]
    full_meta["units"] = units

    def column(parts: list[np.ndarray], dtype: type) -> np.ndarray:
        return (np.concatenate(parts) if parts else np.zeros(0)).astype(dtype)

    df = pd.DataFrame(
        {
            "sample": column(sample_col, str),
            "time": column(time_col, float),
            "side": column(side_col, str),
            "h": column(hs, float),
            "x": column(xs, float),
        }
    )
    df.attrs.update(full_meta)
    return df


def _row_steps(surf: LatticeSurface, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heights (mid-points), excess ``x(j) - x(j+1) - 1/2`` of adjacent occupied rows, and blocked flags."""
    h, x, blocked = surf.side(side)
    adjacent = np.diff(surf.j) == 1
    h_mid = 0.5 * (h[1:] + h[:-1])
    excess = x[:-1] - x[1:] - 0.5
    return h_mid[adjacent], excess[adjacent], blocked


def kink_density(
    surfaces: Iterable[LatticeSurface],
    *,
    bin_width: float = 4.0,
    sides: Sequence[str] = ("right", "left"),
    h_max: float | None = None,
) -> pd.DataFrame:
    """Kink density rho(h) and blocked-surface density rho_0(h), averaged over surfaces and sides.

    Parameters
    ----------
    surfaces : iterable of LatticeSurface
        One per sample (and time).
    bin_width : float
        Height bin (lattice units), from ``h = 0``.
    sides : sequence of str
        Sides averaged over.
    h_max : float, optional
        Ignore rows above this height (e.g. the apex region).

    Returns
    -------
    pandas.DataFrame
        Columns ``h`` (bin centre), ``rho`` (kinks per unit height), ``rho_se`` (its standard
        error over row steps), ``rho_net`` (mean signed excess per unit height, i.e.
        ``rho - rho_0`` in eq. (4)), ``rho0`` (blocked outermost particles per unit height),
        ``n_steps`` and ``n_rows`` (counts behind ``rho`` and ``rho0``; a bin with rows but no
        row step has NaN ``rho``), and the spread **between surfaces** (samples):
        ``rho_ci95`` and ``rho0_ci95``, half-widths of the 95 % Student interval of the mean
        of the per-surface values of the bin (both sides of a surface together; NaN where fewer
        than two surfaces have data), ``n_surfaces`` (surfaces with rows in the bin). Bins
        without data are left out.
    """
    if not bin_width > 0:
        raise InputError(f"bin_width must be > 0, got {bin_width}")
    step_h, step_e, row_h, row_b, step_s, row_s = [], [], [], [], [], []
    for k, surf in enumerate(surfaces):
        for side in sides:
            hm, ex, _ = _row_steps(surf, side)
            h, _, b = surf.side(side)
            step_h.append(hm)
            step_e.append(ex)
            row_h.append(h)
            row_b.append(b)
            step_s.append(np.full(hm.shape, k, dtype=np.int64))
            row_s.append(np.full(h.shape, k, dtype=np.int64))
    if not step_h:
        raise InputError("kink_density needs at least one surface")
    ss, rs = np.concatenate(step_s), np.concatenate(row_s)
    sh, se = np.concatenate(step_h), np.concatenate(step_e)
    rh, rb = np.concatenate(row_h), np.concatenate(row_b).astype(float)
    if h_max is not None:
        keep, keep_r = sh <= h_max, rh <= h_max
        sh, se, ss = sh[keep], se[keep], ss[keep]
        rh, rb, rs = rh[keep_r], rb[keep_r], rs[keep_r]  # rows and steps are different arrays
    if sh.size == 0:
        raise InputError("kink_density: no pair of adjacent surface rows to measure")
    n_bins = int(np.floor(max(sh.max(), rh.max()) / bin_width)) + 1
    sb = np.floor(sh / bin_width).astype(np.int64)
    rbin = np.floor(rh / bin_width).astype(np.int64)
    kinks = np.clip(se, 0.0, None)
    n_steps = np.bincount(sb, minlength=n_bins)
    sum_k = np.bincount(sb, weights=kinks, minlength=n_bins)
    sum_k2 = np.bincount(sb, weights=kinks**2, minlength=n_bins)
    sum_net = np.bincount(sb, weights=se, minlength=n_bins)
    n_rows = np.bincount(rbin, minlength=n_bins)
    sum_b = np.bincount(rbin, weights=rb, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_k = sum_k / n_steps
        var_k = np.where(n_steps > 1, (sum_k2 - n_steps * mean_k**2) / np.maximum(n_steps - 1, 1), np.nan)
        se_k = np.sqrt(np.clip(var_k, 0.0, None) / n_steps)
        out = pd.DataFrame(
            {
                "h": (np.arange(n_bins) + 0.5) * bin_width,
                "rho": mean_k / ROW_HEIGHT,
                "rho_se": se_k / ROW_HEIGHT,
                "rho_net": sum_net / n_steps / ROW_HEIGHT,
                "rho0": sum_b / n_rows / ROW_HEIGHT,
                "n_steps": n_steps,
                "n_rows": n_rows,
            }
        )
    n_surf = int(max(ss.max(initial=-1), rs.max(initial=-1))) + 1
    out["rho_ci95"] = _between_surfaces(sb, ss, kinks, n_bins, n_surf)[0] / ROW_HEIGHT
    out["rho0_ci95"], out["n_surfaces"] = _between_surfaces(rbin, rs, rb, n_bins, n_surf)
    out["rho0_ci95"] /= ROW_HEIGHT
    return out.loc[(out["n_steps"] > 0) | (out["n_rows"] > 0)].reset_index(drop=True)


def _between_surfaces(bins: np.ndarray, owner: np.ndarray, values: np.ndarray, n_bins: int,
                      n_surf: int) -> tuple[np.ndarray, np.ndarray]:
    """Half-width of the 95 % Student interval of the per-surface bin means, and the surfaces per bin."""
    from scipy import stats

    flat = owner * n_bins + bins
    count = np.bincount(flat, minlength=n_surf * n_bins).reshape(n_surf, n_bins)
    total = np.bincount(flat, weights=values, minlength=n_surf * n_bins).reshape(n_surf, n_bins)
    has = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(has, total / np.maximum(count, 1), np.nan)
    m = has.sum(axis=0)
    half = np.full(n_bins, np.nan)
    ok = m >= 2
    if ok.any():
        sd = np.nanstd(means[:, ok], axis=0, ddof=1)
        half[ok] = stats.t.ppf(0.975, m[ok] - 1) * sd / np.sqrt(m[ok])
    return half, m


def shift_collapse(
    table: pd.DataFrame,
    *,
    reference_time: float | None = None,
    h_min: float | None = None,
    h_max: float | None = None,
    top_margin: float = 0.0,
) -> pd.DataFrame:
    """How well profiles at different times superpose by a horizontal shift.

    For each time ``t`` the profile ``x_t(h)`` (averaged over samples and sides at equal ``h``)
    is compared with the reference ``x_ref(h)`` on the heights both share: the best shift is
    ``mean(x_t - x_ref)`` and the residual is the RMS of ``x_t - x_ref - shift``.

    Parameters
    ----------
    table : pandas.DataFrame
        Profiles with several times, columns ``time``, ``h``, ``x`` (lattice units; ``h`` on
        the row grid), e.g. from :func:`surface_table`; an object whose ``data`` is such a
        frame (a ``pileimg`` profile table) is accepted too.
    reference_time : float, optional
        Time used as reference; default the latest.
    h_min, h_max : float, optional
        Height range compared; by default all shared heights.
    top_margin : float
        Heights within this margin of the lower of the two apex heights are left out
        (the apex region is not part of the tail).

    Returns
    -------
    pandas.DataFrame
        Columns ``time``, ``shift``, ``rms_residual``, ``max_residual``, ``n_points``; one
        row per time other than the reference.
    """
    df = table if isinstance(table, pd.DataFrame) else table.data
    times = np.sort(df["time"].unique())
    if times.size < 2:
        raise InputError("shift_collapse needs profiles at two or more times")
    t_ref = float(times[-1]) if reference_time is None else float(reference_time)
    if t_ref not in set(times.tolist()):
        raise InputError(f"reference time {t_ref} is not in the table (times: {times.tolist()})")
    # average over samples and sides on the row grid (h values are exact multiples + offset)
    key = df["h"].round(9)
    mean = df.assign(hk=key).groupby(["time", "hk"], sort=True)["x"].mean()
    ref = mean.loc[t_ref]
    rows = []
    for t in times:
        if t == t_ref:
            continue
        cur = mean.loc[t]
        common = cur.index.intersection(ref.index)
        top = min(cur.index.max(), ref.index.max()) - top_margin
        sel = common[(common <= top)]
        if h_min is not None:
            sel = sel[sel >= h_min]
        if h_max is not None:
            sel = sel[sel <= h_max]
        if sel.size < 2:
            rows.append({"time": float(t), "shift": np.nan, "rms_residual": np.nan, "max_residual": np.nan, "n_points": int(sel.size)})
            continue
        d = cur.loc[sel].to_numpy() - ref.loc[sel].to_numpy()
        shift = float(d.mean())
        res = d - shift
        rows.append(
            {
                "time": float(t),
                "shift": shift,
                "rms_residual": float(np.sqrt(np.mean(res**2))),
                "max_residual": float(np.max(np.abs(res))),
                "n_points": int(sel.size),
            }
        )
    return pd.DataFrame(rows, columns=["time", "shift", "rms_residual", "max_residual", "n_points"])
