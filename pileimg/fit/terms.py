"""The error budget's terms: the statistical part and one function per systematic term.

Every term is measured on one :class:`BudgetContext` (the table, the full fit, its options, the
measurement chain's :class:`~pileimg.fit.uncertainty.Systematics` and the statistical part) and
returns a :class:`~pileimg.fit.uncertainty.BudgetTerm`. :data:`SYSTEMATIC_TERMS` lists them in the
budget's order; :func:`pileimg.fit.budget.fit_with_budget` runs them and adds them up.

The statistical part (:func:`statistical_part`) is one of

* ``"jackknife over heaps"``: delete-one-heap jackknife when the table holds at least
  :data:`MIN_HEAPS_FOR_RESAMPLING` samples (independent heaps or inputs), Student t with one
  degree of freedom less than the leave-one-out fits that succeeded;
* ``"effective n (h-block sandwich)"``: otherwise, a cluster-robust sandwich covariance whose
  clusters are blocks of height (every profile of one sample that falls in the same block of ``h``
  is one cluster, so frames of one heap count once at each height), bias-reduced (CR2, each
  cluster's residuals scaled by ``(I - H_cc)^(-1/2)``: the fit leans on the foot's few
  high-leverage blocks), with Bartlett weights to the neighbouring blocks within one residual
  autocorrelation length (at least two); the block width is three autocorrelation lengths, at
  most a twelfth of the height range. Degrees of freedom: clusters minus parameters.

The systematic terms:

* ``base line``: refit with every height moved by the base line's standard uncertainty;
* ``px/cm calibration``: a relative scale error moves ``l_e``, ``r``, ``c`` (not ``gamma``);
* ``h-window (hmin)``: the change when more of the lowest points (the foot, where blur and the
  plate bias the edge most) are dropped, less what dropping points changes by chance
  (:func:`excess_change`: a change within twice its chance scatter passes the check and adds
  nothing; the change's own scatter from the jackknife over heaps of the change, or its
  least-squares weights applied to the residuals shifted along the profiles, :func:`change_cov`;
  and the part of the change that the base line moved by its sigma explains, which the ``base
  line`` term already counts: the foot, through ``ln(h_m / h)``, feels a base offset most);
* ``h-window (top)``: the same with the top of each profile left out (the apex, where the sides
  meet and blur rounds the tip);
* ``left/right``: half the difference between the two sides fitted apart (a residual tilt, a light
  gradient or an off-centre apex axis move the sides in opposite directions), less what the sides'
  statistical scatter explains (passed within twice that scatter);
* ``edge method``: the spread between sub-pixel edge methods (:func:`edge_method_spread`), when the
  measurement chain measured it.

The numerics, linear in the number of points and profiles, are in ``pileimg.fit._sandwich``.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
import pandas as pd

from pileimg.errors import InputError
from pileimg.fit._derived import derive_params
from pileimg.fit._linear import CoefFit
from pileimg.fit._sandwich import Ranks, WithinDesign, corr_length, cr2_residuals, profile_ranks, shifted_change_cov, within_design
from pileimg.fit._refit import refit
from pileimg.fit.api import fit_profiles
from pileimg.fit.result import FitResult
from pileimg.fit.uncertainty import BudgetTerm, Systematics
from pileimg.profiles import ProfileTable

__all__ = ["BudgetContext", "StatisticalPart", "FitArrays", "SYSTEMATIC_TERMS", "statistical_part",
           "statistical_cov", "change_cov", "excess_change", "edge_method_spread", "base_line_term", "scale_term",
           "hmin_term", "top_term", "sides_term", "edge_method_term", "SHARED_PARAMS", "MIN_HEAPS_FOR_RESAMPLING",
           "HMIN_CUT_SPACINGS", "TOP_CUT_SPACINGS", "CHECK_PASS_Z"]

log = logging.getLogger(__name__)

#: Parameters that get a budget (per-profile ``h_m`` keep the covariance interval).
SHARED_PARAMS: tuple[str, ...] = ("gamma", "theta_deg", "l_e", "r", "c", "c_prime")
#: Independent heaps needed before the statistical part resamples heaps rather than blocks of height.
MIN_HEAPS_FOR_RESAMPLING = 5
#: Other lower ends of the h-window, in median height spacings above the fitted window's lower end:
#: the whole zone where the grains' first layers on the plate bias the edge (1.5 diameters of 2 mm
#: grains at 40 px/cm from the 6 px window start).
HMIN_CUT_SPACINGS: tuple[float, ...] = (6.0,)
#: Heights left out below each profile's top, in median height spacings: the apex that blur rounds.
TOP_CUT_SPACINGS: tuple[float, ...] = (10.0,)
#: A refit's change within this many of its own chance standard deviations passes the check and adds
#: nothing to the budget (Barlow, "Systematic errors: facts and fictions", hep-ex/0207026).
CHECK_PASS_Z = 2.0
_BLOCKS_PER_CORR = 3.0  # block width in residual autocorrelation lengths
_MIN_BLOCKS = 12  # at least this many height blocks per heap


@dataclass(frozen=True)
class StatisticalPart:
    """The statistical part of a budget.

    Attributes
    ----------
    method : str
        ``"jackknife over heaps"`` or ``"effective n (h-block sandwich)"``.
    sigma : dict of str to float
        Standard uncertainty of each shared parameter.
    dof : float
        Degrees of freedom.
    detail : dict
        What it used (heaps, block width, lags, clusters ...), recorded in ``info["budget"]``.
    replicates : dict, optional
        The heap jackknife's leave-one-out values (heap -> parameter -> value), for the scatter of
        a refit's change; None for the h-block sandwich.
    """

    method: str
    sigma: dict[str, float]
    dof: float
    detail: dict[str, Any] = field(default_factory=dict)
    replicates: dict[str, dict[str, float]] | None = None


class FitArrays:
    """A fit's points as arrays, with what several terms need of them computed once.

    Parameters
    ----------
    fit : FitResult
        A linear fit with ``fitted_h``, ``fitted_group``, ``residuals``.
    """

    def __init__(self, fit: FitResult) -> None:
        self.fit = fit
        self.names = [n for n in fit.coef["shared_names"] if n != "h0"]
        self.h = np.asarray(fit.fitted_h, dtype=float)
        self.s = self.h - float(fit.coef.get("h0", 0.0))
        self.g = np.asarray(fit.fitted_group, dtype=np.intp)
        self.e = np.asarray(fit.residuals, dtype=float)
        self.G = len(fit.groups)

    @cached_property
    def design(self) -> WithinDesign:
        """The within-profile design of the shared coefficients."""
        return within_design(self.s, self.g, self.G, self.names)

    @cached_property
    def ranks(self) -> Ranks:
        """Each point's rank along its profile (order, counts, start, rank)."""
        return profile_ranks(self.s, self.g, self.G)

    @cached_property
    def corr(self) -> tuple[float, float]:
        """Residual autocorrelation length and median height spacing (length unit)."""
        return corr_length(self.h, self.g, self.e, ranks=self.ranks)


@dataclass
class BudgetContext:
    """What every term is measured on: the table, its full fit and the measurement chain's knowledge.

    Attributes
    ----------
    table : ProfileTable
        The fitted profiles (length unit of the table).
    fit : FitResult
        The full fit (linear, one offset per profile).
    model : str
        ``"dry"`` or ``"wet"``.
    fit_options : dict
        The options of the full fit (passed to :func:`pileimg.fit.fit_profiles`: ``hmin``,
        ``grain_size`` ...), for every refit.
    systematics : Systematics
        The measurement chain's systematic uncertainties.
    stat : StatisticalPart or None
        The statistical part (measured on first use, :meth:`statistical`).
    """

    table: ProfileTable
    fit: FitResult
    model: str
    fit_options: dict[str, Any]
    systematics: Systematics
    stat: StatisticalPart | None = None

    @cached_property
    def arrays(self) -> FitArrays:
        """The full fit's points as arrays (design, ranks and correlation length computed once)."""
        return FitArrays(self.fit)

    @property
    def values(self) -> dict[str, float]:
        """The full fit's free shared parameters."""
        return shared_values(self.fit)

    @property
    def spacing(self) -> float:
        """Median height spacing along a profile (length unit)."""
        return self.arrays.corr[1]

    @property
    def window_low(self) -> float:
        """Lower end of the fitted h-window: the fit's ``hmin``, else its lowest point."""
        hmin = self.fit_options.get("hmin")
        return float(hmin) if hmin is not None else float(np.min(np.asarray(self.fit.fitted_h, dtype=float)))

    def refit(self, table: ProfileTable | None = None, **changes: Any) -> FitResult | None:
        """The same fit on another table or with changed options; None when it fails.

        Parameters
        ----------
        table : ProfileTable, optional
            Default: the context's table.
        **changes
            Fit options replacing the context's (``hmin=...``).

        Returns
        -------
        FitResult or None
        """
        return refit(self.table if table is None else table, self.model, {**self.fit_options, **changes})

    @cached_property
    def base_moved_fit(self) -> FitResult | None:
        """The full fit redone with the base line moved by its sigma (:meth:`base_moved`), made once.

        The ``base line`` term is its change; every check subtracts the part of its own change
        that the same move explains.
        """
        return self.base_moved(self.table, self.fit_options)

    def base_moved(self, table: ProfileTable, options: Mapping[str, Any]) -> FitResult | None:
        """A refit with every height, and the window's lower end, moved by the base line's sigma.

        Parameters
        ----------
        table : ProfileTable
            The profiles to refit (length unit of the table).
        options : mapping
            Their fit options.

        Returns
        -------
        FitResult or None
            None when the base line's sigma is 0 or the refit fails.
        """
        sigma = self.systematics.base_sigma
        if not sigma > 0:
            return None
        moved = table.data.copy()
        moved["h"] = moved["h"].to_numpy(float) + sigma
        hmin = options.get("hmin")
        # the window's lower end is measured from the base too: the same points stay in the fit
        changes = {"hmin": hmin + sigma} if hmin is not None else {}
        return refit(ProfileTable(moved, table.meta), self.model, {**options, **changes})

    def statistical(self) -> StatisticalPart:
        """The statistical part, measured on first use.

        Returns
        -------
        StatisticalPart
        """
        if self.stat is None:
            self.stat = statistical_part(self.table, self.fit, self.model, self.fit_options, arrays=self.arrays)
        return self.stat


def shared_values(fit: FitResult) -> dict[str, float]:
    """The free shared parameters of a fit (``gamma``, ``l_e``, ``r``, ``c`` ...) and their values.

    Parameters
    ----------
    fit : FitResult
        A tail fit.

    Returns
    -------
    dict of str to float
    """
    return {k: fit.params[k].value for k in SHARED_PARAMS if k in fit.params and not fit.params[k].fixed}


def excess_change(d: float, var_d: float) -> float:
    """Systematic part of an observed change ``d`` whose statistical variance is ``var_d``.

    A change within :data:`CHECK_PASS_Z` of its chance standard deviations (``d**2 <= CHECK_PASS_Z**2 var_d``) is
    consistent with chance: the check is passed and nothing is added (Barlow, hep-ex/0207026).
    A larger one counts with the part its chance scatter explains taken off, ``sqrt(d**2 -
    var_d)``, so that noise is not counted twice (once in the statistical part, once as a
    systematic). ``var_d < 0`` counts as 0.

    Parameters
    ----------
    d : float
        Observed change of a parameter between two fits (its unit).
    var_d : float
        Statistical variance of that change (unit squared).

    Returns
    -------
    float
        Systematic standard uncertainty (unit of ``d``): 0, or ``sqrt(d**2 - var_d)`` with
        ``sqrt(1 - 1 / CHECK_PASS_Z**2) |d| < result <= |d|``.
    """
    var = max(0.0, var_d)
    if d * d <= CHECK_PASS_Z**2 * var:
        return 0.0
    return float(math.sqrt(d * d - var))


# --- the statistical part ------------------------------------------------------------------------


def statistical_cov(fit: FitResult, sample_of_group: np.ndarray, *, block: float, lags: int = 2) -> tuple[np.ndarray, int]:
    """Cluster-robust (h-block) covariance of the free shared coefficients ``B, C, D``.

    Parameters
    ----------
    fit : FitResult
        A linear fit (``fit_h0`` not supported) with ``fitted_h``, ``fitted_group``, ``residuals``.
    sample_of_group : ndarray of int, shape (G,)
        Heap index of each profile: profiles of one heap that share a height block form one cluster.
    block : float
        Block width in ``h`` (length unit).
    lags : int
        Neighbouring blocks given Bartlett weights ``1 - j / (lags + 1)`` (at least 2, at most a
        third of the blocks).

    Returns
    -------
    cov : ndarray, shape (k, k)
        Covariance of ``fit.coef["shared_names"]``.
    n_clusters : int
        Non-empty (heap, block) clusters.
    """
    return _statistical_cov(FitArrays(fit), sample_of_group, block=block, lags=lags)


def _statistical_cov(arrays: FitArrays, sample_of_group: np.ndarray, *, block: float, lags: int) -> tuple[np.ndarray, int]:
    s, g, e, design = arrays.s, arrays.g, arrays.e, arrays.design
    b = np.floor((s - s.min()) / block).astype(np.intp)
    nb = int(b.max()) + 1
    heap = np.asarray(sample_of_group, dtype=np.intp)[g]
    e = cr2_residuals(design, e, g, heap * nb + b)
    u = design.weights * e[:, None]  # coefficient change = W' e (linear least squares)
    K = int(heap.max()) + 1
    cells = heap * nb + b
    S = np.column_stack([np.bincount(cells, weights=u[:, j], minlength=K * nb) for j in range(u.shape[1])])
    S = S.reshape(K, nb, -1)
    meat = np.einsum("hai,haj->ij", S, S)
    L = max(2, min(int(lags), nb // 3))
    for lag in range(1, L + 1):  # Bartlett weights to the neighbouring blocks
        wt = 1.0 - lag / (L + 1.0)
        if nb > lag:
            cross = np.einsum("hai,haj->ij", S[:, :-lag], S[:, lag:])
            meat += wt * (cross + cross.T)
    n_cl = int(np.count_nonzero(np.abs(S).sum(axis=2) > 0))
    return meat, n_cl


def _sandwich_sigma(fit: FitResult, cov: np.ndarray) -> dict[str, float]:
    """Delta-method standard errors of the shared parameters from a coefficient covariance."""
    names = [n for n in fit.coef["shared_names"] if n != "h0"]
    c = fit.coef
    fixed = {n: float(c[n]) for n in ("B", "C", "D") if n not in names}
    fixed["h0"] = float(c.get("h0", 0.0))
    cf = CoefFit(
        A=np.asarray(c["A"], dtype=float)[:1], shared_names=names, shared=np.array([float(c[n]) for n in names]),
        fixed=fixed, cov_shared=cov, cov_os=np.zeros((1, len(names))), var_o=np.zeros(1),
        residuals=np.asarray(fit.residuals), chi2=fit.chi2, dof=fit.dof,
    )
    info = fit.info
    params, _, _ = derive_params(
        cf, wet=fit.model == "wet", groups=["0"], s_top=np.array([float(np.max(np.asarray(fit.fitted_h, dtype=float)))]),
        eta=info.get("eta"), grain_size=float(info.get("grain_size", 1.0)), absolute_sigma=True,
        gamma_fixed=info.get("gamma_fixed"),
    )
    return {k: params[k].stderr for k in SHARED_PARAMS if k in params}


def _jackknife_sigma(values: list[float]) -> float:
    a = np.asarray(values, dtype=float)
    m = a.size
    return float(math.sqrt((m - 1) / m * np.sum((a - a.mean()) ** 2))) if m >= 2 else math.nan


def _as_text(column: pd.Series) -> np.ndarray:
    """A label column (categorical or text) as an array of str, converting each distinct value once."""
    codes, uniques = pd.factorize(column, use_na_sentinel=False)
    return np.asarray([str(u) for u in uniques], dtype=object)[codes]


def _without_sample(table: ProfileTable, sample: str) -> ProfileTable:
    df = table.data
    return ProfileTable(df[_as_text(df["sample"]) != sample].reset_index(drop=True), table.meta)


def statistical_part(table: ProfileTable, fit: FitResult, model: str, options: Mapping[str, Any], *,
                     arrays: FitArrays | None = None) -> StatisticalPart:
    """The budget's statistical part (the module's docstring says which method when).

    Parameters
    ----------
    table : ProfileTable
        The fitted profiles; the ``sample`` column names the independent heaps.
    fit : FitResult
        Their full fit.
    model : {"dry", "wet"}
        The model.
    options : mapping
        The full fit's options (for the leave-one-heap-out refits).
    arrays : FitArrays, optional
        *fit*'s arrays, when already made.

    Returns
    -------
    StatisticalPart
    """
    samples = sorted({str(v) for v in pd.unique(table.data["sample"])})
    K = len(samples)
    base = shared_values(fit)
    if K >= MIN_HEAPS_FOR_RESAMPLING:
        loo: dict[str, dict[str, float]] = {}
        for smp in samples:
            r = refit(_without_sample(table, smp), model, options)
            if r is not None:
                loo[smp] = {k: r.params[k].value for k in base}
        sig = {k: _jackknife_sigma([v[k] for v in loo.values()]) for k in base}
        detail: dict[str, Any] = {"heaps": K}
        failed = [s for s in samples if s not in loo]
        if failed:
            detail["failed_heaps"] = failed
        # the jackknife's degrees of freedom are those of the replicates it has
        return StatisticalPart("jackknife over heaps", sig, float(max(len(loo) - 1, 1)), detail, replicates=loo)
    arrays = FitArrays(fit) if arrays is None else arrays
    corr, dh = arrays.corr
    h = arrays.h
    span = float(np.ptp(h))
    block = min(max(_BLOCKS_PER_CORR * corr, 4.0 * dh), span / _MIN_BLOCKS) if span > 0 else 1.0
    sample_of_label = {lab: lab.rsplit("/", 2)[0] for lab in fit.groups}
    codes = {smp: i for i, smp in enumerate(sorted(set(sample_of_label.values())))}
    sample_of_group = np.array([codes[sample_of_label[lab]] for lab in fit.groups], dtype=np.intp)
    lags = int(math.ceil(corr / block)) + 1 if block > 0 else 2
    cov, n_cl = _statistical_cov(arrays, sample_of_group, block=block, lags=lags)
    sig = _sandwich_sigma(fit, cov)
    n_coef = len([n for n in fit.coef["shared_names"] if n != "h0"])
    return StatisticalPart("effective n (h-block sandwich)", sig, float(max(n_cl - n_coef, 1)),
                           {"block": block, "lags": lags, "clusters": n_cl, "corr_length": corr, "heaps": K})


# --- the scatter of a refit's change ------------------------------------------------------------


def _noise_scale(fit: FitResult, s: np.ndarray, e: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Relative scale of the edge noise at each fitted point, ``f^alpha`` with ``f = sqrt(1 + x'(h)^2)``.

    Noise along the surface normal turns into ``f`` times as much noise in ``x`` (most on the
    shallow foot); noise in ``x`` itself does not grow there. ``alpha`` (0..1) is the slope of
    log residual rms against log ``f``, measured on the points that every refit keeps, so that
    the residuals of the dropped foot (which hold the bias to be measured) do not set it.
    """
    c = fit.coef
    slope = float(c.get("B", 0.0)) + 2.0 * float(c.get("C", 0.0)) * s + float(c.get("D", 0.0)) / s
    f = np.sqrt(1.0 + slope * slope)
    lf = np.log(f[kept])
    alpha = 0.0
    if lf.size >= 40 and np.ptp(lf) > 0.05:
        edges = np.quantile(lf, np.linspace(0.0, 1.0, 9))
        idx = np.clip(np.searchsorted(edges, lf, side="right") - 1, 0, 7)
        ek = e[kept]
        x = np.array([lf[idx == i].mean() for i in range(8) if np.count_nonzero(idx == i) >= 5])
        y = np.array([0.5 * np.log(np.mean(ek[idx == i] ** 2)) for i in range(8) if np.count_nonzero(idx == i) >= 5])
        if x.size >= 3 and np.ptp(x) > 0 and np.all(np.isfinite(y)):
            alpha = float(np.clip(np.polyfit(x, y, 1)[0], 0.0, 1.0))
    return f**alpha


def _change_weights(s: np.ndarray, g: np.ndarray, G: int, names: list[str], full: WithinDesign,
                    subsets: list[np.ndarray], signs: list[float]) -> np.ndarray:
    """``W`` with ``sum_j signs[j] (beta_j - beta_full) = W' e``: each refit's least-squares weights less the full fit's."""
    W = -full.weights * float(sum(signs))
    for keep, sign in zip(subsets, signs):
        k = np.asarray(keep, dtype=bool)
        W[k] += sign * within_design(s[k], g[k], G, names).weights
    return W


def change_cov(fit: FitResult, subsets: list[np.ndarray], signs: list[float], *,
               noise: np.ndarray | None = None) -> np.ndarray:
    """Statistical covariance of a change of the shared coefficients between refits on subsets.

    A refit of the linear model on a subset of the fitted points changes the coefficients by
    ``W_sub' e`` exactly (``e`` the full fit's residuals, ``W_sub`` the subset's least-squares
    weights, offsets re-fitted per profile), so the combined change ``d = sum_j signs[j]
    (beta_j - beta_full) = w' e`` is a known linear function of the noise. Its weights sit mostly
    on a few points (the dropped foot), and the residuals there are the very ones a foot bias
    moves, so neither a sandwich of ``d`` (about ``d d'`` itself) nor ``var(sub) - var(full)``
    (often negative) measures its scatter. Assuming the noise is stationary along ``h`` up to a
    scale that grows on the shallow foot (measured on the points every refit keeps), the weights
    are applied instead to the scaled residuals shifted along every profile by ``m`` points (all
    profiles by the same ``m``, circularly, so that frames and sides keep their mutual correlation
    at equal height), scaled back at the target point: ``cov = mean_m (w' e_m)(w' e_m)'``, over
    every shift ``m > 0`` that keeps the dropped points on a contiguous run of residuals
    (all shifts at once, by FFT: ``pileimg.fit._sandwich.shifted_change_cov``).

    Parameters
    ----------
    fit : FitResult
        The full fit (linear, with ``fitted_h``, ``fitted_group``, ``residuals``).
    subsets : list of ndarray of bool, each shape (n_fitted,)
        Points of the full fit kept in each refit.
    signs : list of float
        Weight of each refit's change in the combination (``[1]`` for one nested cut,
        ``[0.5, -0.5]`` for half the difference of two disjoint halves).
    noise : ndarray, shape (n_fitted,), optional
        Residuals that stand for the noise (default: the full fit's; the budget passes the refit's
        own where it has them, so that what the refit absorbs is not taken for noise).

    Returns
    -------
    ndarray, shape (k, k)
        Covariance of the combined coefficient change (``fit.coef["shared_names"]`` order, ``h0`` left out).
    """
    return _change_cov(FitArrays(fit), subsets, signs, noise=noise)


def _change_cov(arrays: FitArrays, subsets: list[np.ndarray], signs: list[float], *,
                noise: np.ndarray | None = None) -> np.ndarray:
    s, g, G = arrays.s, arrays.g, arrays.G
    e = arrays.e if noise is None else np.asarray(noise, dtype=float)
    W = _change_weights(s, g, G, arrays.names, arrays.design, subsets, signs)
    kept = np.logical_and.reduce([np.asarray(k, dtype=bool) for k in subsets])
    f = _noise_scale(arrays.fit, s, e, kept)
    return shifted_change_cov(W, e / f, f, s, g, G, ~kept, ranks=arrays.ranks)


def _change_sigma(ctx: BudgetContext, parts: list[tuple[float, np.ndarray, dict[str, Any], FitResult]]) -> dict[str, float]:
    """Statistical standard deviation of ``sum_j sign_j (theta_j - theta_full)``, the refits on subsets.

    ``parts``: ``(sign, rows, options, fit)`` per refit: the table rows it uses, its fit options and
    result. With several heaps the jackknife over heaps repeats each refit without each heap (the
    statistical part's own resampling, applied to the change itself); otherwise the change is the
    linear function of the residuals that it is, and :func:`change_cov` gives its scatter from
    the residuals shifted along the profiles.
    """
    base = ctx.values
    df = ctx.table.data
    stat = ctx.statistical()
    if stat.replicates is not None:
        d_loo: dict[str, list[float]] = {k: [] for k in base}
        sample_text = _as_text(df["sample"])
        for smp, full_k in stat.replicates.items():
            keep_heap = sample_text != smp
            vals = {k: 0.0 for k in base}
            ok = True
            for sign, rows, options, _ in parts:
                sub = df[rows & keep_heap].reset_index(drop=True)
                r = refit(ProfileTable(sub, ctx.table.meta), ctx.model, options) if len(sub) else None
                if r is None:
                    ok = False
                    break
                for k in base:
                    vals[k] += sign * (r.params[k].value - full_k[k])
            if ok:
                for k in base:
                    d_loo[k].append(vals[k])
        return {k: _jackknife_sigma(v) for k, v in d_loo.items()}
    hmin = ctx.fit_options.get("hmin")
    h_all = df["h"].to_numpy(float)
    used = h_all >= hmin if hmin is not None else np.ones(len(df), dtype=bool)
    if int(used.sum()) != len(ctx.fit.residuals):
        return {k: math.nan for k in base}
    h_used = h_all[used]
    subsets = []
    noise = np.asarray(ctx.fit.residuals, dtype=float).copy()
    for _, rows, options, fit_j in parts:
        keep = np.asarray(rows, dtype=bool)[used]
        if options.get("hmin") is not None:
            keep &= h_used >= float(options["hmin"])
        if int(keep.sum()) != len(fit_j.residuals):
            return {k: math.nan for k in base}
        subsets.append(keep)
        # the refit's own residuals where it has them: what it absorbs is not noise
        noise[keep] = np.asarray(fit_j.residuals, dtype=float)
    cov = _change_cov(ctx.arrays, subsets, [p[0] for p in parts], noise=noise)
    return _sandwich_sigma(ctx.fit, cov)


def _nan0(v: float | None) -> float:
    return float(v) if v is not None and math.isfinite(float(v)) else 0.0


def _raw_note(raw: Mapping[str, float]) -> str:
    shown = {k: v for k, v in raw.items() if k in ("gamma", "l_e", "c")}
    return " (raw change " + ", ".join(f"{k} {v:.3g}" for k, v in shown.items()) + ")" if shown else ""


_PASS_NOTE = f"a change within {CHECK_PASS_Z:g} of its chance standard deviations adds nothing"


def _base_note(ctx: BudgetContext) -> str:
    sigma = ctx.systematics.base_sigma
    return (f"; the part that the base line moved by its sigma ({sigma:.3g}) explains is set aside with chance, "
            "the base-line term counts it" if sigma > 0 else "")


def _largest(cuts: list[float]) -> str:
    return "largest " if len(cuts) > 1 else ""


def _chance_how(ctx: BudgetContext) -> str:
    return ("the jackknife over heaps of the change" if ctx.statistical().replicates is not None
            else "its weights on the residuals shifted along the profiles")


def _cut_changes(ctx: BudgetContext, variants: list[tuple[np.ndarray, dict[str, Any]]], labels: tuple[float, ...]
                 ) -> tuple[dict[str, float], dict[str, float], list[float]]:
    """Largest excess change (and raw change) over refits on nested subsets ``(rows, options)``; the labels used."""
    base = ctx.values
    df = ctx.table.data
    worst = {k: 0.0 for k in base}
    raw = {k: 0.0 for k in base}
    used = []
    for (rows, options), lab in zip(variants, labels):
        sub = ctx.table if bool(np.all(rows)) else ProfileTable(df[rows].reset_index(drop=True), ctx.table.meta)
        r = refit(sub, ctx.model, options)
        if r is None:
            continue
        used.append(lab)
        sd = _change_sigma(ctx, [(1.0, rows, options, r)])
        change = {k: abs(r.params[k].value - v) for k, v in base.items()}
        chance = {k: _nan0(sd.get(k)) ** 2 for k in base}
        # a change that chance alone explains passes whatever the base adds: no refit for it
        fails = any(change[k] ** 2 > CHECK_PASS_Z**2 * chance[k] for k in base)
        by_base = _base_part_of_change(ctx, sub, options, r) if fails else {}
        for k, d in change.items():
            raw[k] = max(raw[k], d)
            worst[k] = max(worst[k], excess_change(d, chance[k] + by_base.get(k, 0.0) ** 2))
    return worst, raw, used


def _base_part_of_change(ctx: BudgetContext, sub: ProfileTable, options: Mapping[str, Any], r: FitResult
                         ) -> dict[str, float]:
    """How much a base line off by its sigma moves a check's change: ``(sub' - sub) - (full' - full)``.

    The ``base line`` term already counts that uncertainty; a check that the base's offset fails
    (the foot, in ``ln(h_m / h)``, feels a shift of every height most) would count it a second
    time, so it enters the check's expected scatter, as chance does. 0 without a base sigma.
    """
    full_moved = ctx.base_moved_fit
    sub_moved = ctx.base_moved(sub, options) if full_moved is not None else None
    if full_moved is None or sub_moved is None:
        return {}
    return {k: (sub_moved.params[k].value - r.params[k].value) - (full_moved.params[k].value - v)
            for k, v in ctx.values.items()}


# --- the systematic terms -----------------------------------------------------------------------


def base_line_term(ctx: BudgetContext) -> BudgetTerm:
    """``base line``: refit with every height moved by the base line's standard uncertainty.

    Parameters
    ----------
    ctx : BudgetContext
        The fit and what is known of the measurement chain.

    Returns
    -------
    BudgetTerm
    """
    how = "refit with every height moved by the base line's sigma"
    known = ctx.systematics
    if not known.base_sigma > 0:
        return BudgetTerm.left_out("base line", ctx.values, how, known.base_note)
    r = ctx.base_moved_fit
    if r is None:
        log.warning("budget: the refit with the base line moved by %.3g failed; the base-line term is not included",
                    known.base_sigma)
        return BudgetTerm.left_out("base line", ctx.values, how, f"the refit with the heights moved by "
                                   f"{known.base_sigma:.3g} failed; {known.base_note}", failed=True)
    return BudgetTerm("base line", {k: abs(r.params[k].value - v) for k, v in ctx.values.items()}, how,
                      f"all heights moved by the base line's sigma = {known.base_sigma:.3g} ({known.base_note})")


def scale_term(ctx: BudgetContext) -> BudgetTerm:
    """``px/cm calibration``: a relative scale error moves lengths (``l_e``, ``r``, ``c``), not ``gamma``.

    Parameters
    ----------
    ctx : BudgetContext
        The fit and what is known of the measurement chain.

    Returns
    -------
    BudgetTerm
    """
    how = "relative scale uncertainty times each length"
    eps = ctx.systematics.scale_rel
    if not eps > 0:
        return BudgetTerm.left_out("px/cm calibration", ctx.values, how, "no px_per_cm_rel_uncertainty")
    d = {k: 0.0 if k in ("gamma", "theta_deg") else abs(v) * eps for k, v in ctx.values.items()}
    return BudgetTerm("px/cm calibration", d, how,
                      f"relative scale uncertainty {eps:.3g} (scene px_per_cm_rel_uncertainty)")


def hmin_term(ctx: BudgetContext) -> BudgetTerm:
    """``h-window (hmin)``: the change with more of the foot left out, less what chance explains.

    The other lower ends are ``Systematics.hmin_alternatives``, by default
    :data:`HMIN_CUT_SPACINGS` median height spacings above the fitted window's lower end (with
    several, the largest excess counts). One cut rather than several nested ones: the largest
    of several noisy changes picks chance (docs/calibration.md). What the change is expected to
    be without a foot bias is its chance variance plus the square of the change that the base
    line moved by its sigma makes (``(refit' - refit) - (full' - full)``): a base offset moves the
    foot most, and the ``base line`` term counts it already.

    Parameters
    ----------
    ctx : BudgetContext
        The fit and what is known of the measurement chain.

    Returns
    -------
    BudgetTerm
    """
    alternatives = ctx.systematics.hmin_alternatives
    low = ctx.window_low
    cuts = tuple(alternatives) if alternatives is not None else tuple(low + n * ctx.spacing for n in HMIN_CUT_SPACINGS)
    rows = np.ones(len(ctx.table.data), dtype=bool)
    worst, raw, used = _cut_changes(ctx, [(rows, {**ctx.fit_options, "hmin": c}) for c in cuts], cuts)
    shown_low = ctx.fit_options.get("hmin")
    shown_low = shown_low if shown_low is not None else low
    return BudgetTerm("h-window (hmin)", worst, "nested refits with a higher lower end, less chance",
                      _largest(used) + "change with the lower end of the h-window at " + ", ".join(f"{c:.3g}" for c in used)
                      + f" instead of {shown_low:.3g}, less what chance explains (the change's own scatter: "
                      f"{_chance_how(ctx)}; {_PASS_NOTE})" + _base_note(ctx) + _raw_note(raw), raw=raw)


def top_term(ctx: BudgetContext) -> BudgetTerm:
    """``h-window (top)``: the change with each profile's top left out, less what chance explains.

    The heights left out are ``Systematics.top_cuts``, by default :data:`TOP_CUT_SPACINGS` median
    height spacings (with several, the largest excess counts). As in :func:`hmin_term`, the part
    of the change that the base line moved by its sigma explains is set aside with chance.

    Parameters
    ----------
    ctx : BudgetContext
        The fit and what is known of the measurement chain.

    Returns
    -------
    BudgetTerm
    """
    given = ctx.systematics.top_cuts
    tops = tuple(given) if given is not None else tuple(n * ctx.spacing for n in TOP_CUT_SPACINGS)
    df = ctx.table.data
    h = df["h"].to_numpy(float)
    h_top = df.groupby(["sample", "time", "side"], sort=False, observed=True)["h"].transform("max").to_numpy(float)
    worst, raw, used = _cut_changes(ctx, [(h < h_top - c, ctx.fit_options) for c in tops], tops)
    return BudgetTerm("h-window (top)", worst, "nested refits without each profile's top, less chance",
                      _largest(used) + "change with the top " + ", ".join(f"{c:.3g}" for c in used)
                      + " of each profile left out (the apex, where the sides meet and blur rounds the tip), less "
                      f"what chance explains ({_chance_how(ctx)}; {_PASS_NOTE})" + _base_note(ctx) + _raw_note(raw), raw=raw)


def sides_term(ctx: BudgetContext) -> BudgetTerm:
    """``left/right``: half the difference between the sides fitted apart, less their statistical scatter.

    Parameters
    ----------
    ctx : BudgetContext
        The fit and what is known of the measurement chain.

    Returns
    -------
    BudgetTerm
    """
    how = "the two sides fitted apart, less chance"
    df = ctx.table.data
    side = _as_text(df["side"])
    sides = sorted(set(side.tolist()))
    if len(sides) != 2:
        return BudgetTerm.left_out("left/right", ctx.values, how, "one side measured")
    tables = [ProfileTable(df[side == sd].reset_index(drop=True), ctx.table.meta) for sd in sides]
    fits = [ctx.refit(t) for t in tables]
    a, b = fits
    if a is None or b is None:
        return BudgetTerm.left_out("left/right", ctx.values, how, "a side alone could not be fitted")
    sa, sb = (statistical_part(t, f, ctx.model, ctx.fit_options) for t, f in zip(tables, (a, b)))
    excess, raw = {}, {}
    for k in ctx.values:
        d = abs(a.params[k].value - b.params[k].value) / 2.0
        # independent halves: var((a - b) / 2) = (var_a + var_b) / 4
        var_d = (_nan0(sa.sigma.get(k)) ** 2 + _nan0(sb.sigma.get(k)) ** 2) / 4.0
        raw[k] = d
        excess[k] = excess_change(d, var_d)
    return BudgetTerm("left/right", excess, how,
                      "half the difference between the sides fitted apart (tilt, light gradient, apex axis), less "
                      f"what the sides' statistical variances, (var_a + var_b) / 4, explain ({_PASS_NOTE})"
                      + _raw_note(raw), raw=raw)


def edge_method_term(ctx: BudgetContext) -> BudgetTerm:
    """``edge method``: the spread between sub-pixel edge methods, as the measurement chain measured it.

    Parameters
    ----------
    ctx : BudgetContext
        The fit and what is known of the measurement chain (``Systematics.edge_method``).

    Returns
    -------
    BudgetTerm
    """
    how = "median change of the fit when the sub-pixel edge method is replaced"
    known = ctx.systematics
    if known.edge_method is None or ctx.model not in known.edge_method:
        return BudgetTerm.left_out("edge method", ctx.values, how, known.edge_note)
    spread = known.edge_method[ctx.model]
    return BudgetTerm("edge method", {k: abs(float(spread.get(k, 0.0))) for k in ctx.values}, how, known.edge_note)


def edge_method_spread(tables: Mapping[str, ProfileTable], *, reference: str, hmin: float | None = None,
                       grain_size: float | None = None) -> tuple[dict[str, dict[str, float]], str]:
    """Measure the ``edge method`` term: the spread of the fit between sub-pixel edge methods.

    Each table is fitted with both models (stray points dropped as in the budget,
    :func:`pileimg.fit.outliers.drop_outliers`); the spread of a parameter is the median ``|change|``
    when the run's own method is replaced by each of the others (one method that fails on a scene
    cannot blow it up).

    Parameters
    ----------
    tables : mapping
        Method -> profile table of the same frames extracted with it (at least two methods).
    reference : str
        The run's own method.
    hmin : float, optional
        Lower end of the fitted window (length unit).
    grain_size : float, optional
        Grain diameter (length unit), for ``r = grain / l_e``.

    Returns
    -------
    (spread, methods)
        ``spread[model][param]`` (the parameter's unit) for ``dry`` and ``wet``; the other methods, named.
    """
    from pileimg.fit.outliers import drop_outliers  # outliers builds on this module's refit

    options: dict[str, Any] = {"hmin": hmin}
    if grain_size is not None:
        options["grain_size"] = grain_size
    ref = reference if reference in tables else next(iter(tables))
    spread: dict[str, dict[str, float]] = {}
    for model in ("dry", "wet"):
        vals: dict[str, dict[str, float]] = {}
        for method, t in tables.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                try:
                    f = fit_profiles(drop_outliers(t, **options)[0], model=model, **options)
                except InputError:
                    continue
            for name, p in f.params.items():
                if "[" not in name and name != "h_m":
                    vals.setdefault(name, {})[method] = p.value
        spread[model] = {k: float(np.median([abs(x - v[ref]) for m, x in v.items() if m != ref]))
                         for k, v in vals.items() if ref in v and len(v) >= 2}
    return spread, f"{ref} is replaced by {', '.join(m for m in tables if m != ref)}"


#: The systematic terms, in the budget's order (after the statistical part): each term's name and the
#: function that measures it on a :class:`BudgetContext`.
SYSTEMATIC_TERMS: tuple[tuple[str, Callable[[BudgetContext], BudgetTerm]], ...] = (
    ("base line", base_line_term),
    ("px/cm calibration", scale_term),
    ("h-window (hmin)", hmin_term),
    ("h-window (top)", top_term),
    ("left/right", sides_term),
    ("edge method", edge_method_term),
)
