"""All plotting of pileimg, on matplotlib's Agg canvas.

Every function takes ``ax=None`` (a new figure is made when absent) and
returns the axes. Nothing here calls ``plt.show()`` or touches pyplot's global
state: figures are :class:`matplotlib.figure.Figure` objects attached to an
Agg canvas, so this module works on headless machines and in threads.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = [
    "new_axes",
    "plot_frame_surface",
    "plot_profiles",
    "plot_deviation",
    "plot_residuals",
    "plot_kink_density",
    "plot_work_precision",
    "plot_overlay_deviation",
    "plot_deviation_models",
    "plot_blocked_density",
    "plot_scan_series",
    "plot_density_between_samples",
    "plot_scene_preview",
    "plot_analysis",
    "figure_png",
]


def new_axes(*, figsize: tuple[float, float] = (6.0, 4.0)) -> Axes:
    """A fresh axes on its own Agg figure (no pyplot state, nothing shown).

    Parameters
    ----------
    figsize : (float, float)
        Figure width and height (inches).

    Returns
    -------
    matplotlib.axes.Axes
        The axes.
    """
    fig = Figure(figsize=figsize, dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig.add_subplot()


def figure_png(ax: Axes, *, dpi: int = 100) -> bytes:
    """The figure holding *ax* encoded as PNG bytes.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        Any axes of the figure.
    dpi : int
        Resolution (dots per inch).

    Returns
    -------
    bytes
        The PNG file's content.
    """
    import io

    buf = io.BytesIO()
    fig = ax.get_figure(root=True)
    assert fig is not None
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def plot_frame_surface(
    image: np.ndarray,
    column: np.ndarray,
    y_px: np.ndarray,
    *,
    valid: np.ndarray | None = None,
    ax: Axes | None = None,
) -> Axes:
    """A video frame with the detected surface drawn over it.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        The frame (pixel rows down).
    column, y_px : ndarray, shape (n,)
        Surface row (px, sub-pixel) per image column (px).
    valid : ndarray of bool, shape (n,), optional
        Columns flagged unreliable are drawn as crosses.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes(figsize=(7.0, 7.0 * image.shape[0] / max(image.shape[1], 1)))
    ax.imshow(image, cmap="gray" if image.ndim == 2 else None, interpolation="nearest")
    column = np.asarray(column, dtype=float)
    y_px = np.asarray(y_px, dtype=float)
    ok = np.ones(column.shape, bool) if valid is None else np.asarray(valid, bool)
    y_ok = np.where(ok, y_px, np.nan)
    ax.plot(column, y_ok, color="tab:red", lw=1.0, label="surface")
    if (~ok).any():
        ax.plot(column[~ok], y_px[~ok], "x", color="tab:orange", ms=3, label="flagged")
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    ax.legend(loc="upper right", fontsize="small")
    return ax


def plot_scene_preview(
    image: np.ndarray,
    *,
    base: Any | None = None,
    roi: Sequence[int] | None = None,
    walls: tuple[float | None, float | None] = (None, None),
    surface: Any | None = None,
    title: str = "",
    ax: Axes | None = None,
) -> Axes:
    """What ``pileimg init`` found, drawn on the frame: plate, region of interest, cell walls, surface.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The frame (pixel rows down).
    base : BaseLine, optional
        The plate's line (px; :class:`pileimg.geometry.BaseLine`).
    roi : (int, int, int, int), optional
        ``x0, y0, x1, y1`` (px, half-open).
    walls : (float or None, float or None)
        The cell walls' inner faces (px).
    surface : Surface, optional
        The detected surface (:class:`pileimg.surface.Surface`).
    title : str
        Axes title.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    h, w = image.shape[:2]
    ax = ax or new_axes(figsize=(9.0, 9.0 * h / max(w, 1) + 0.6))
    ax.imshow(np.clip(image, 0, 255).astype(np.uint8), cmap="gray", vmin=0, vmax=255, interpolation="nearest")
    if roi is not None:
        x0, y0, x1, y1 = roi
        ax.plot([x0 - 0.5, x1 - 0.5, x1 - 0.5, x0 - 0.5, x0 - 0.5], [y0 - 0.5, y0 - 0.5, y1 - 0.5, y1 - 0.5, y0 - 0.5],
                color="tab:green", lw=1.2, label="region of interest")
    for k, x in enumerate(v for v in walls if v is not None):
        ax.axvline(x, color="tab:blue", lw=1.0, ls="--", label="cell wall" if k == 0 else None)
    if base is not None:
        cols = np.array([0.0, w - 1.0])
        ax.plot(cols, base.y_at(cols), color="tab:orange", lw=1.2, label="plate (base line)")
    if surface is not None:
        y = np.where(surface.valid, surface.y, np.nan)
        ax.plot(surface.columns, y, color="tab:red", lw=1.0, label="detected surface")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xlabel("column (px)")
    ax.set_ylabel("row (px)")
    if title:
        ax.set_title(title, fontsize="medium")
    ax.legend(loc="upper right", fontsize="small")
    return ax


def plot_profiles(
    data: pd.DataFrame,
    *,
    unit: str = "cm",
    title: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Superposed profiles x(h), one line per ``(sample, time, side)``.

    Parameters
    ----------
    data : DataFrame
        A profile table (columns ``sample, time, side, h, x``), in *unit*.
    unit : str
        Length unit for the axis labels.
    title : str, optional
        Axes title.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    groups = list(data.groupby(["sample", "time", "side"], sort=True))
    cmap = _colormap(len(groups))
    for i, ((_, _, side), g) in enumerate(groups):
        g = g.sort_values("h")
        ax.plot(g["x"], g["h"], lw=0.8, color=cmap[i], ls="-" if side == "right" else "--")
    ax.set_xlabel(f"x from apex axis ({unit})")
    ax.set_ylabel(f"h ({unit})")
    ax.set_title(title or f"{len(groups)} profiles (solid: right, dashed: left)", fontsize="medium")
    return ax


def plot_deviation(
    deviation: pd.DataFrame,
    *,
    fit_h: np.ndarray | None = None,
    fit_delta: np.ndarray | None = None,
    unit: str = "cm",
    label: str = "data",
    ax: Axes | None = None,
) -> Axes:
    """The deviation δ(h) = x(h) − (h_m − h)/γ with error bars, as in the paper's Figs. 1c, 3 and 4.

    Parameters
    ----------
    deviation : DataFrame
        Columns ``h, mean, std`` (and ``count``), in *unit*.
    fit_h, fit_delta : ndarray, optional
        The fitted curve δ(h) to draw as a line.
    unit : str
        Length unit for the axis labels.
    label : str
        Legend label of the data.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    d = deviation.sort_values("h")
    ax.errorbar(d["mean"], d["h"], xerr=d["std"], fmt="o", ms=3, capsize=2, lw=0.8, label=label)
    if fit_h is not None and fit_delta is not None:
        ax.plot(fit_delta, fit_h, "-", color="tab:red", lw=1.2, label="fit")
    ax.set_xlabel(f"δ = x − (h_m − h)/γ ({unit})")
    ax.set_ylabel(f"h ({unit})")
    ax.legend(fontsize="small")
    return ax


def plot_analysis(deviation: pd.DataFrame, fit: Any, *, unit: str | None = None, ax: Axes | None = None) -> Axes:
    """δ(h) of an analysis, averaged over its profiles with error bars, and the fitted curve (Fig. 1c).

    Parameters
    ----------
    deviation : DataFrame
        ``Analysis.deviation``: side, h, mean, std, count (length unit).
    fit : FitResult
        The fit (``gamma``, ``l_e``, ``c`` and the per-profile ``h_m``); the curve is drawn with
        the median ``h_m``, as δ(h) = x_model(h) − (h_m − h)/γ.
    unit : str, optional
        Length unit; default the fit's.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    from pileimg.models import DryTail, WetTail

    ax = ax or new_axes()
    unit = unit or str(fit.units.get("l_e", "cm"))
    fit_h = fit_delta = None
    h_m_values = [p.value for k, p in fit.params.items() if (k == "h_m" or k.startswith("h_m[")) and np.isfinite(p.value)]
    if h_m_values and len(deviation):
        h_m = float(np.median(h_m_values))
        gamma, l_e = fit.params["gamma"].value, fit.params["l_e"].value
        tail = (WetTail(gamma, l_e, h_m, fit.params["c"].value) if fit.model == "wet" and "c" in fit.params
                else DryTail(gamma, l_e, h_m))
        fit_h = np.linspace(max(float(deviation["h"].min()), 1e-6 * h_m), min(float(deviation["h"].max()), h_m), 200)
        fit_delta = tail.x_of_h(fit_h) - (h_m - fit_h) / gamma
    groups = list(deviation.groupby("side", sort=True)) if "side" in deviation else [("all", deviation)]
    for k, (side, d) in enumerate(groups):
        last = k == len(groups) - 1  # the fitted curve once, over the last side's points
        plot_deviation(d, fit_h=fit_h if last else None, fit_delta=fit_delta if last else None, unit=unit,
                       label=f"{side} side", ax=ax)
    return ax


def plot_residuals(h: np.ndarray, residuals: np.ndarray, *, unit: str = "cm", ax: Axes | None = None) -> Axes:
    """Fit residuals in x against height.

    Parameters
    ----------
    h, residuals : ndarray, shape (n,)
        Heights and x residuals (data − model), both in *unit*.
    unit : str
        Length unit for the axis labels.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    ax.axvline(0.0, color="0.5", lw=0.8)
    ax.plot(residuals, h, ".", ms=2, alpha=0.6)
    ax.set_xlabel(f"x residual ({unit})")
    ax.set_ylabel(f"h ({unit})")
    return ax


def plot_kink_density(
    h: np.ndarray,
    rho: np.ndarray,
    *,
    r: float = 1.0 / 3.0,
    rho0: np.ndarray | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Kink density ρ(h) (and blocked density ρ0(h)) against the theory 1/(r h), log-log.

    Parameters
    ----------
    h, rho : ndarray, shape (n,)
        Heights (lattice units) and kinks per unit height.
    r : float
        Sticking rate of the theory line.
    rho0 : ndarray, shape (n,), optional
        Blocked outermost particles per unit height, drawn too.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    h = np.asarray(h, float)
    keep = (h > 0) & (np.asarray(rho, float) > 0)
    ax.loglog(h[keep], np.asarray(rho, float)[keep], "o", ms=3, label="ρ(h) simulated")
    hh = np.geomspace(max(h[h > 0].min(), 1e-3), h.max(), 100) if (h > 0).any() else np.array([1.0])
    ax.loglog(hh, 1.0 / (r * hh), "-", color="tab:red", label=f"1/(r h), r = {r:.3g}")
    if rho0 is not None:
        rho0 = np.asarray(rho0, float)
        k0 = (h > 0) & (rho0 > 0)
        if k0.any():
            ax.loglog(h[k0], rho0[k0], "s", ms=3, label="ρ0(h) blocked")
    ax.set_xlabel("h (lattice units)")
    ax.set_ylabel("density per unit height")
    ax.legend(fontsize="small")
    return ax


def plot_work_precision(
    table: pd.DataFrame,
    *,
    error_column: str | None = None,
    ax: Axes | None = None,
) -> Axes:
    """Error against run time, one point per method (log-log).

    Parameters
    ----------
    table : DataFrame
        Columns ``method``, ``time_s`` and an error column (when *error_column* is not
        given: the first column whose name contains ``err``, else ``ci95_width``).
    error_column : str, optional
        Name of the error column.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    col = error_column or _error_column(table)
    for method, g in table.groupby("method", sort=False):
        t = g["time_s"].to_numpy(float)
        e = g[col].to_numpy(float)
        ok = (t > 0) & (e > 0) & np.isfinite(t) & np.isfinite(e)
        if ok.any():
            ax.loglog(t[ok], e[ok], "o-", ms=4, label=str(method))
    ax.set_xlabel("run time per item (s)")
    ax.set_ylabel(col)
    ax.legend(fontsize="x-small")
    return ax


def _error_column(table: pd.DataFrame) -> str:
    """The accuracy column of a work-precision table: an ``*err*`` column, else a ``ci95_width*`` one."""
    for key in ("err", "ci95_width"):
        for c in table.columns:
            if key in str(c).lower() and pd.api.types.is_numeric_dtype(table[c]) and table[c].notna().any():
                return str(c)
    raise ValueError("work-precision table has no error column (a name with 'err' or 'ci95_width')")


def _colormap(n: int) -> Sequence[Any]:
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.9, max(n, 1))]


def plot_overlay_deviation(
    curves: Mapping[str, pd.DataFrame],
    *,
    xlabel: str = "δ / l",
    ylabel: str = "h / l",
    ax: Axes | None = None,
) -> Axes:
    """Several δ(h) curves (e.g. experiment and simulation, normalised by grain size) on one plot.

    Parameters
    ----------
    curves : mapping of label to DataFrame
        Each with columns ``h, mean, std`` already normalised.
    xlabel, ylabel : str
        Axis labels.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    for label, d in curves.items():
        d = d.sort_values("h")
        ax.errorbar(d["mean"], d["h"], xerr=d["std"], fmt="o-", ms=3, lw=0.8, capsize=2, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize="small")
    return ax


def plot_deviation_models(
    deviation: pd.DataFrame,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    unit: str = "lattice units",
    label: str = "simulated",
    ax: Axes | None = None,
) -> Axes:
    """δ(h) with error bars and several model curves (for example equation 6 at the paper's and the fitted constants).

    Parameters
    ----------
    deviation : DataFrame
        Columns ``h, mean, std``, in *unit*.
    curves : mapping of label to (h, delta)
        Each curve as two arrays of shape (n,), in *unit*.
    unit : str
        Length unit for the axis labels.
    label : str
        Legend label of the data.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = plot_deviation(deviation, unit=unit, label=label, ax=ax)
    for name, (h, delta) in curves.items():
        ax.plot(np.asarray(delta, float), np.asarray(h, float), "-", lw=1.2, label=name)
    ax.legend(fontsize="x-small")
    return ax


def plot_blocked_density(
    h: np.ndarray,
    rho0: np.ndarray,
    *,
    rho: np.ndarray | None = None,
    level: float | None = None,
    label: str = "ρ0(h)",
    ax: Axes | None = None,
) -> Axes:
    """Blocked surface density ρ0(h) (and kink density ρ(h)) on linear axes, as in the paper's Fig. 4.

    Parameters
    ----------
    h, rho0 : ndarray, shape (n,)
        Heights (lattice units) and blocked outermost particles per unit height.
    rho : ndarray, shape (n,), optional
        Kink density per unit height, drawn too.
    level : float, optional
        A reference level (the paper's saturation ρ0 ≈ 0.28), drawn as a dashed line.
    label : str
        Legend label of ``rho0``.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    h = np.asarray(h, float)
    ax.plot(h, np.asarray(rho0, float), "o-", ms=3, lw=0.8, label=label)
    if rho is not None:
        ax.plot(h, np.asarray(rho, float), ".", ms=3, color="0.5", label="ρ(h) kinks")
    if level is not None and not any(line.get_label() == f"paper: {level:g}" for line in ax.get_lines()):
        ax.axhline(level, color="tab:red", ls="--", lw=0.8, label=f"paper: {level:g}")
    ax.set_xlabel("h (lattice units)")
    ax.set_ylabel("density per unit height")
    ax.legend(fontsize="small")
    return ax


def plot_scan_series(
    x: np.ndarray,
    y: np.ndarray,
    yerr: np.ndarray | None = None,
    *,
    label: str = "",
    marker: str = "o",
    filled: bool = True,
    color: Any = None,
    ax: Axes | None = None,
) -> Axes:
    """One measured quantity against a scanned parameter, with error bars (a scan or map).

    Parameters
    ----------
    x, y : ndarray, shape (n,)
        Parameter values and the quantity; NaN points are left out.
    yerr : ndarray, shape (n,), optional
        Half-widths of the error bars (NaN: no bar).
    label : str
        Legend label.
    marker : str
        Matplotlib marker.
    filled : bool
        Filled or open markers.
    color : matplotlib colour, optional
        Colour of the series (default: the axes' next colour).
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    x, y = np.asarray(x, float), np.asarray(y, float)
    err = None if yerr is None else np.nan_to_num(np.asarray(yerr, float), nan=0.0)
    keep = np.isfinite(x) & np.isfinite(y)
    line = ax.errorbar(x[keep], y[keep], yerr=None if err is None else err[keep], fmt=f"{marker}-", ms=4, lw=0.8,
                       capsize=2, label=label, color=color)
    if not filled:
        line[0].set_markerfacecolor("none")
    return ax


def plot_density_between_samples(
    h: np.ndarray,
    density: np.ndarray,
    ci95: np.ndarray,
    *,
    curves: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    label: str = "simulated",
    ylabel: str = "density per unit height",
    ax: Axes | None = None,
) -> Axes:
    """A surface density against h (ρ0(h) or ρ(h)) with between-sample error bars, next to model curves (linear axes).

    Parameters
    ----------
    h, density : ndarray, shape (n,)
        Bin centres (lattice units) and the density per unit height.
    ci95 : ndarray, shape (n,)
        Half-widths of the 95 % interval between samples (NaN: no bar).
    curves : mapping of label to (h, density), optional
        The paper's curves, each two arrays of shape (m,), drawn as dashed lines.
    label : str
        Legend label of the data.
    ylabel : str
        Label of the vertical axis.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on; a new one (:func:`new_axes`) when None.

    Returns
    -------
    matplotlib.axes.Axes
        The axes drawn on.
    """
    ax = ax or new_axes()
    order = np.argsort(np.asarray(h, float))
    hh = np.asarray(h, float)[order]
    ax.errorbar(hh, np.asarray(density, float)[order], yerr=np.nan_to_num(np.asarray(ci95, float)[order]), fmt="o", ms=3,
                capsize=2, lw=0.8, label=f"{label} (bars: 95 % between samples)")
    for name, (ch, cy) in (curves or {}).items():
        ax.plot(np.asarray(ch, float), np.asarray(cy, float), "--", lw=1.0, label=name)
    ax.set_xlabel("h (lattice units)")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize="x-small")
    return ax
