"""From a profile table to the fitted tail, its error budget and the deviation profile: :func:`analyze`.

The data flow
-------------
One sample's profiles are used in one way, the same for experiment and simulation:

1. **Outliers** (points more than :data:`pileimg.fit.outliers.OUTLIER_MADS` robust sigma from the
   wet fit: stray edges) are dropped.
2. **The fit is the alignment.** The table is fitted *as measured* (x from each frame's own apex
   axis), with the shape (gamma, l_e, c) shared by all profiles and one free offset per
   profile (:func:`pileimg.fit.fit_profiles`): the fitted model is
   ``x = A_g + B s + C s**2 + D ln s`` (``s = h - h0``), whose profiles differ by their
   offsets ``A_g`` only, that is by shifts along x. The fit therefore superposes the profiles
   by shifts, fitted jointly with the shape over the whole tail (:meth:`Analysis.fit_shifts`);
   each profile's h_m is derived from its offset. Nothing is shifted before the fit.
3. **The deviation profile** δ(h) = x - (h_m - h)/gamma (:func:`pileimg.average.deviation_profile`)
   is averaged over the profiles with the fitted gamma and each profile's own h_m, the height
   at which its fitted curve meets its apex axis (x = 0): δ is measured from the straight
   line through each frame's apex.
4. **The alignment diagnostic** (:func:`pileimg.align.align_profiles`, joint least squares on the
   straight part, x measured from the median apex of all frames when the apexes are given)
   reports how well the profiles superpose by shifts alone, and writes the shifted profiles
   (``alignment``, ``aligned``). It uses the straight part only, with no model, so it checks
   the fit's superposition independently; being a diagnostic, it does not feed the fit. Its
   shifts agree with :meth:`Analysis.fit_shifts` to about 0.1 px on synthetic heaps
   (tests/pileimg/test_analysis.py).

The simulator's growth check (``sim.measure``) and ``compare`` use the same fit (one h_m per
profile) and :func:`pileimg.average.deviation_profile`.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from pileimg.align import align_profiles
from pileimg.average import deviation_from_fit
from pileimg.calibration import StageDecision, log_stage
from pileimg.errors import InputError
from pileimg.fit.outliers import OUTLIER_MADS, drop_outliers
from pileimg.fit.uncertainty import Systematics, thinning_note
from pileimg.fit.terms import HMIN_CUT_SPACINGS, edge_method_spread
from pileimg.fit.result import FitResult
from pileimg.profiles import ProfileTable
from pileimg.progress import Progress, resolve
from pileimg.scene import Scene

__all__ = ["Analysis", "analyze", "analysis_systematics", "base_line_sigma", "edge_method_spread", "SCENE_BASE_SIGMA_PX",
           "FIT_HMIN_PX", "RMS_LIMIT_PX", "EDGE_METHODS", "EDGE_FRAMES", "ALIGNMENT_COLUMNS"]

log = logging.getLogger(__name__)

#: Standard uncertainty assumed for a base row typed into the scene (``base_y_px``), px.
SCENE_BASE_SIGMA_PX = 0.3
#: Lower end of the fitted h-window above the base, px (the fit's ``hmin``, in px): the lowest few px,
#: where blur mixes heap and plate, bias the edge (l_e by up to 20 % on blurred scenes of
#: benchmarks/calibration.py). Not ``ExtractOptions.h_min_px``, which only sets the lowest point
#: written to profiles.csv.
FIT_HMIN_PX = 6.0
#: Residual RMS (px) above which a fit is flagged as unreliable (edge noise is a fraction of a px).
RMS_LIMIT_PX = 1.5
#: Sub-pixel methods compared with the run's own for the budget's edge-method spread: every one of
#: :data:`pileimg.surface.SUBPIXEL_METHODS` but ``threshold`` (integer crossings, not a sub-pixel
#: estimate). ``mass`` is in: it is the method for fits that use the foot, and the median over the
#: others keeps one method that fails on a scene from blowing the spread up.
EDGE_METHODS = ("linear", "area", "parabola", "erf", "mass")
#: Frames re-extracted with each method for the spread.
EDGE_FRAMES = 3
#: Columns of ``Analysis.alignment`` (``alignment.csv``).
ALIGNMENT_COLUMNS = ("frame", "sample", "time", "side", "shift_cm", "residual_rms_cm", "n_points")


@dataclass(frozen=True, eq=False)
class Analysis:
    """What :func:`analyze` found for one sample.

    Attributes
    ----------
    fit : FitResult
        The chosen model (``auto``: by :func:`pileimg.fit.select.select_model`), ci95 = total budget.
    fits : mapping
        ``{"dry": ..., "wet": ...}`` with ``model="auto"``, else the one model asked for.
    alignment : DataFrame
        The alignment diagnostic: frame, sample, time, side, shift_cm, residual_rms_cm, n_points
        (shifts in the table's length unit, positive away from the axis).
    aligned : ProfileTable
        The profiles shifted by the diagnostic's shifts (x from the common axis when apexes were given).
    deviation : DataFrame
        δ(h) per side: side, h, mean, std, count (length unit).
    fit_warnings : tuple of str
        Warnings the fit raised (``Category: message``).
    n_outliers : int
        Points dropped as stray edges before the fit.
    stages : tuple of StageDecision
        The stages that ran or were skipped, in order.
    """

    fit: FitResult
    fits: Mapping[str, FitResult]
    alignment: pd.DataFrame
    aligned: ProfileTable
    deviation: pd.DataFrame
    fit_warnings: tuple[str, ...] = ()
    n_outliers: int = 0
    stages: tuple[StageDecision, ...] = ()

    @property
    def selection(self) -> dict[str, Any] | None:
        """The dry/wet verdict of the chosen fit (``FitResult.selection``)."""
        return self.fit.selection

    @property
    def budget(self) -> dict[str, Any]:
        """The chosen fit's error budget (``FitResult.info["budget"]``; empty without systematics)."""
        return dict(self.fit.info.get("budget", {}))

    def __repr__(self) -> str:
        """One line: the verdict and the main parameters with their total uncertainty (the CLI's closing line)."""
        from pileimg.notebook import analysis_repr

        return analysis_repr(self)

    def _repr_html_(self) -> str:
        """Jupyter's view: the summary box and the error-budget table (as in the HTML report)."""
        from pileimg.notebook import analysis_html

        return analysis_html(self)

    def plot(self, ax: Any = None) -> Any:
        """δ(h) averaged over the profiles, with error bars, and the fitted curve (the paper's Fig. 1c).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Axes to draw on; a new figure's when None (:func:`pileimg.plots.plot_analysis`).

        Returns
        -------
        matplotlib.axes.Axes
            The axes drawn on.
        """
        from pileimg.plots import plot_analysis

        return plot_analysis(self.deviation, self.fit, ax=ax)

    def fit_shifts(self) -> pd.DataFrame:
        """The shifts the fit made: each profile's offset ``A_g`` less that of its side's first profile.

        The fitted model is ``x = A_g + B s + C s**2 + D ln s`` with one offset ``A_g`` per
        profile (:class:`pileimg.fit.result.FitResult`), so profiles differ by shifts along x only.

        Returns
        -------
        DataFrame
            label, side, offset, shift (length unit; positive away from the axis, as in ``alignment``).
        """
        a = np.atleast_1d(np.asarray(self.fit.coef["A"], dtype=float))
        df = pd.DataFrame({"label": list(self.fit.groups), "offset": a})
        df.insert(1, "side", df["label"].str.rsplit("/", n=1).str[-1])
        return df.assign(shift=df["offset"] - df.groupby("side")["offset"].transform("first"))


def base_line_sigma(base: Mapping[str, Any] | None) -> tuple[float, str]:
    """Standard uncertainty of the height origin from ``run.json``'s ``base`` block, px, and where it came from.

    Parameters
    ----------
    base : mapping or None
        The ``base`` block: a detected base gives its ``stderr_px`` (else ``residual_rms_px /
        sqrt(n_points)``); a base typed into the scene :data:`SCENE_BASE_SIGMA_PX`.

    Returns
    -------
    (float, str)
        Sigma (px; 0 without a base line) and a note for the budget.
    """
    if base is None:
        return 0.0, "no base line"
    if base.get("source") == "scene":
        return SCENE_BASE_SIGMA_PX, f"base_y_px typed in the scene, taken as known to {SCENE_BASE_SIGMA_PX} px"
    if base.get("stderr_px") is not None and math.isfinite(float(base["stderr_px"])):
        allowance = float(base.get("systematic_px") or 0.0)
        return float(base["stderr_px"]), "detected base line, its stderr_px" + (
            f" (of which a {allowance:.3g} px systematic allowance, in quadrature)" if allowance > 0 else "")
    rms, n = base.get("residual_rms_px"), int(base.get("n_points") or 0)
    if rms is not None and n > 0 and math.isfinite(float(rms)):
        return float(rms) / math.sqrt(n), f"detected base line, residual rms / sqrt({n} points)"
    return SCENE_BASE_SIGMA_PX, "detected base line without a residual: assumed"


def analysis_systematics(scene: Scene, base: Mapping[str, Any] | None) -> Systematics:
    """The systematic uncertainties of one run, for the error budget (cm).

    Parameters
    ----------
    scene : Scene
        ``[scene] px_per_cm_rel_uncertainty`` (when the scene has it) is the calibration's.
    base : mapping or None
        ``run.json``'s ``base`` block (:func:`base_line_sigma`).

    Returns
    -------
    Systematics
        Base-line sigma (cm) and its note, the scale's relative uncertainty, the h-window's lower
        end (:data:`FIT_HMIN_PX` above the base) and its alternatives for the budget (the same number of
        steps as the budget's default, :data:`pileimg.fit.terms.HMIN_CUT_SPACINGS`, with a step of one
        image row, 1 px, rather than the median spacing of the profile's points), the RMS limit (cm).
    """
    ppy = scene.px_per_cm_y
    sigma_px, note = base_line_sigma(base)
    rel = getattr(scene.scene, "px_per_cm_rel_uncertainty", None)
    return Systematics(
        base_sigma=sigma_px / ppy, base_note=f"{note}; {sigma_px:.3g} px", scale_rel=float(rel or 0.0),
        hmin=FIT_HMIN_PX / ppy, rms_limit=RMS_LIMIT_PX / ppy,
        hmin_alternatives=tuple((FIT_HMIN_PX + n) / ppy for n in HMIN_CUT_SPACINGS),
    )


def _common_axis(df: pd.DataFrame, apex: pd.DataFrame | None, unit: str) -> tuple[pd.DataFrame, list[StageDecision]]:
    """x measured from the median apex of all frames (the source, hence the axis, is fixed)."""
    aligned = df.copy()
    if apex is None:
        return aligned, []
    ap = apex[np.isfinite(apex["apex_u_cm"].to_numpy(dtype=float))]
    if not len(ap):
        return aligned, []
    u_axis = float(np.median(ap["apex_u_cm"]))
    off = aligned["time"].map(dict(zip(ap["time"], ap["apex_u_cm"] - u_axis))).fillna(0.0).to_numpy(float)
    sign = np.where(aligned["side"].to_numpy() == "right", 1.0, -1.0)
    aligned["x"] = aligned["x"].to_numpy(float) + sign * off
    return aligned, [log_stage("common-axis", True, f"x measured from the median apex of {len(ap)} frames "
                                                    f"(u = {u_axis:.4g} {unit})")]


def _align(aligned: pd.DataFrame, h_range: tuple[float, float] | None,
           unit: str) -> tuple[pd.DataFrame, pd.DataFrame, list[StageDecision]]:
    """The alignment diagnostic per side: the shifts table, the shifted profiles and the stages."""
    rows: list[dict[str, Any]] = []
    stages: list[StageDecision] = []
    key = ["sample", "time", "side"]
    codes = aligned.groupby(key, sort=True, observed=True).ngroup().to_numpy()
    shift_of_code = np.zeros(int(codes.max()) + 1 if codes.size else 0)
    for side, sub in aligned.groupby("side", sort=True, observed=True):
        sub_codes = codes[aligned["side"].to_numpy() == side]
        order = np.argsort(sub_codes, kind="stable")
        cuts = np.flatnonzero(np.diff(sub_codes[order])) + 1
        split = np.split(order, cuts)
        keyed = sorted(((sub["sample"].iat[p[0]], float(sub["time"].iat[p[0]])), i) for i, p in enumerate(split))
        keys = [k for k, _ in keyed]
        parts = [split[i] for _, i in keyed]
        h, x = sub["h"].to_numpy(), sub["x"].to_numpy()
        profiles = [(h[p], x[p]) for p in parts]
        if len(profiles) < 2:
            stages.append(log_stage(f"align:{side}", False, "a single frame: nothing to align"))
            for k in keys:
                rows.append({"frame": int(math.floor(k[1])), "sample": k[0], "time": k[1], "side": side,
                             "shift_cm": 0.0, "residual_rms_cm": float("nan"), "n_points": len(sub)})
            continue
        al = align_profiles(profiles, h_range=h_range)
        stages.append(log_stage(f"align:{side}", True, f"{len(profiles)} frames, least squares on h in "
                                                       f"[{al.h_range[0]:.3g}, {al.h_range[1]:.3g}] {unit}"))
        for k, p, sh, r, n in zip(keys, parts, al.shift, al.residual_rms, al.n_points):
            rows.append({"frame": int(math.floor(k[1])), "sample": k[0], "time": k[1], "side": side,
                         "shift_cm": float(sh), "residual_rms_cm": float(r), "n_points": int(n)})
            if np.isfinite(sh):
                shift_of_code[sub_codes[p[0]]] = sh
    shifted = aligned.copy()
    shifted["x"] = aligned["x"].to_numpy(float) - shift_of_code[codes]
    return pd.DataFrame(rows, columns=list(ALIGNMENT_COLUMNS)), shifted, stages


def _fit(table: ProfileTable, model: str, grain_size: float | None,
         systematics: Systematics | None, progress: Progress | None = None) -> tuple[FitResult, dict[str, FitResult], tuple[str, ...], int, list[StageDecision]]:
    """Outliers dropped, both models fitted and one chosen; the warnings the fit raised."""
    from pileimg.fit.select import select_model

    kw: dict[str, Any] = {}
    if systematics is not None and systematics.hmin is not None:
        kw["hmin"] = systematics.hmin
    if grain_size is not None:
        kw["grain_size"] = grain_size

    stages: list[StageDecision] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clean, n_out = drop_outliers(table, **kw)
        if n_out:
            stages.append(log_stage("outliers", True, f"{n_out} point(s) more than {OUTLIER_MADS:g} robust sigma "
                                                      "from the wet fit dropped (stray edges)"))
        else:
            stages.append(log_stage("outliers", False, f"no point more than {OUTLIER_MADS:g} robust sigma from "
                                                       "the wet fit"))
        fit, fits = select_model(clean, systematics=systematics, progress=progress, **kw)
        if model != "auto":
            fit = fits[model]
            fits = {model: fit}
    fit_warnings = tuple(sorted({f"{w.category.__name__}: {w.message}" for w in caught}))
    for msg in fit_warnings:
        log.warning("fit: %s", msg)
    return fit, dict(fits), fit_warnings, int(n_out), stages


def _budget_frames_stage(fit: FitResult) -> StageDecision:
    """Whether the error budget was measured on every k-th frame (:func:`pileimg.fit.budget.thin_frames`)."""
    from pileimg.fit.budget import BUDGET_MAX_FRAMES

    thinning = fit.info.get("budget", {}).get("thinning")
    if not thinning:
        return log_stage("budget-frames", False, f"no sample has more than {BUDGET_MAX_FRAMES} frames: the error budget "
                                                 "is measured on every frame")
    return log_stage("budget-frames", True, f"the error budget is measured on every k-th frame of a sample with more than "
                                            f"{thinning['max_frames']} ({thinning_note(thinning)}): consecutive frames of one heap repeat the "
                                            "measurement (its statistical part counts them once per height block); the "
                                            "values, per-frame h_m and residuals are the fit of every frame")


def _deviation(table: ProfileTable, fit: FitResult, bin_width: float, unit: str) -> tuple[pd.DataFrame, StageDecision]:
    """δ(h) per side with the fitted gamma and each profile's own h_m."""
    gamma = float(fit.params["gamma"].value)
    deviation = deviation_from_fit(table, fit, bin_width=bin_width, by="side")
    return deviation, log_stage(
        "average", True, f"delta(h) = x - (h_m - h)/gamma with the fitted gamma = {gamma:.4g} and per-frame h_m, "
                         f"bins of {bin_width:.3g} {unit}")


def analyze(
    table: ProfileTable,
    *,
    model: str = "auto",
    bin_width: float | None = None,
    h_range: tuple[float, float] | None = None,
    grain_size: float | None = None,
    apex: pd.DataFrame | None = None,
    systematics: Systematics | None = None,
    progress: bool | Progress | None = None,
) -> Analysis:
    """Fit with its error budget, deviation profile and alignment diagnostic of one sample's profiles.

    See the module's docstring for the data flow.

    Parameters
    ----------
    table : ProfileTable
        Profiles of one sample (columns sample, time, side, h, x; length unit cm or lattice units).
    model : {"auto", "dry", "wet"}
        ``auto`` fits both and chooses (:func:`pileimg.fit.select.select_model`); ``wet`` is the
        wet fit held at the physical bound ``c >= 0``.
    bin_width : float, optional
        Bin width of δ(h) (length unit); default ``grain_size / 2``, else 1/50 of the tallest profile.
    h_range : (float, float), optional
        Straight part used for the alignment diagnostic (default :func:`pileimg.align.straight_range`).
    grain_size : float, optional
        Grain diameter (length unit), for ``r = grain / l_e`` in the fit.
    apex : DataFrame, optional
        Per-frame apex positions (columns ``time``, ``apex_u_cm``, as in ``frames.csv``). When
        given, the alignment diagnostic measures x from one common axis, the median apex.
    systematics : Systematics, optional
        Systematic uncertainties of the measurement chain for the error budget
        (:func:`pileimg.fit.budget.fit_with_budget`); its ``hmin`` is the fit window's lower end.
    progress : bool or callable, optional
        :data:`pileimg.progress.Progress` callback for the fit (stage ``"fit"``); ``True``
        draws ``tqdm.auto`` bars (:func:`pileimg.progress.resolve`: notebooks).

    Returns
    -------
    Analysis

    Raises
    ------
    InputError
        An empty table or an unknown model.

    Examples
    --------
    >>> import numpy as np
    >>> from pileimg.models import DryTail
    >>> from pileimg.profiles import make_profile_table
    >>> h = np.linspace(0.02, 2.9, 150)  # cm
    >>> x = np.concatenate([DryTail(0.98, 0.15, 3.0).x_of_h(h) + 0.01 * t for t in range(3)])  # grown by shifts
    >>> table = make_profile_table(np.tile(h, 3), x, time=np.repeat([0.0, 1.0, 2.0], h.size))
    >>> res = analyze(table, model="dry", grain_size=0.05)
    >>> round(res.fit.params["gamma"].value, 3), round(res.fit.params["l_e"].value, 3)
    (0.98, 0.15)
    >>> [round(s, 4) for s in res.alignment["shift_cm"]]
    [0.0, 0.01, 0.02]
    """
    df = table.data
    if len(df) == 0:
        raise InputError("no profile points to analyse")
    if model not in ("auto", "dry", "wet"):
        raise InputError(f"model must be 'auto', 'dry' or 'wet', got {model!r}")
    unit = table.length_unit
    shifted, stages = _common_axis(df, apex, unit)
    alignment, shifted, st = _align(shifted, h_range, unit)
    fit, fits, fit_warnings, n_out, fit_st = _fit(table, model, grain_size, systematics, resolve(progress))
    sel = fit.selection or {}
    stat = fit.info.get("budget", {}).get("statistical", {}).get("method", "?")
    done = log_stage("fit", True, f"model {model}, {fit.n_points} points in {len(fit.groups)} profile(s), all of them; "
                                  f"verdict {sel.get('chosen')} ({sel.get('reasons', '')}); ci95 = total error budget, "
                                  f"statistical part: {stat}")
    thinned = _budget_frames_stage(fit)
    if bin_width is None:
        bin_width = grain_size / 2 if grain_size is not None else float(df["h"].max()) / 50.0
    deviation, avg = _deviation(table, fit, bin_width, unit)
    return Analysis(fit=fit, fits=fits, alignment=alignment, aligned=ProfileTable(shifted.reset_index(drop=True),
                    dict(table.meta)), deviation=deviation, fit_warnings=fit_warnings, n_outliers=n_out,
                    stages=(*stages, *st, *fit_st, done, thinned, avg))
