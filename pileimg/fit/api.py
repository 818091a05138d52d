"""Public entry points: :func:`fit_tail` (arrays) and :func:`fit_profiles` (a profile table)."""

from __future__ import annotations

import logging
import math
import time
import warnings
from typing import Any, cast, overload

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from pileimg.errors import InputError
from pileimg.fit._derived import derive_params
from pileimg.fit._bootstrap import bootstrap_params
from pileimg.fit._coef import CoefOpts, fit_coef
from pileimg.fit._linear import CoefFit
from pileimg.fit.result import FitResult, FitWarning, UncertaintyWarning
from pileimg.models import turning_points_coef
from pileimg.profiles import ProfileTable, profile_groups, time_label

__all__ = ["fit_tail", "fit_profiles", "METHODS", "MODELS"]

log = logging.getLogger(__name__)

#: Fit methods of :func:`fit_tail`: linear LSQ in ``x(h)``, orthogonal distance, nonlinear LSQ in ``h(x)``.
METHODS: tuple[str, ...] = ("linear", "odr", "nls")
#: Tail models: dry (equation 3) and wet (equation 6).
MODELS: tuple[str, ...] = ("dry", "wet")


class _Data:
    """Validated fit input (after ``hmin``)."""

    def __init__(
        self,
        h: ArrayLike,
        x: ArrayLike,
        *,
        groups: ArrayLike | None,
        sigma: ArrayLike | float | None,
        sigma_h: ArrayLike | float | None,
        hmin: float | None,
        need_positive: bool,
        n_shared: int,
    ) -> None:
        h = np.ascontiguousarray(h, dtype=float)
        x = np.ascontiguousarray(x, dtype=float)
        if h.ndim != 1 or h.shape != x.shape:
            raise InputError(f"h and x must be 1-D arrays of one length, got shapes {h.shape} and {x.shape}")
        n0 = h.size
        for name, arr in (("h", h), ("x", x)):
            # One reduction first (NaN and inf propagate into the sum); count only on failure.
            if n0 and not math.isfinite(float(np.add.reduce(arr))):
                bad = int(np.count_nonzero(~np.isfinite(arr)))
                if bad:
                    raise InputError(f"{name} has {bad} NaN or infinite value(s)")
        if groups is None:
            labels = np.array(["0"])
            gidx = np.zeros(n0, dtype=np.intp)
        else:
            garr = groups if isinstance(groups, pd.Categorical) else np.asarray(groups)
            if garr.shape != h.shape:
                raise InputError(f"groups must have the shape of h, {h.shape}, got {garr.shape}")
            labels, gidx = _group_index(garr)
        sig = self._sigma(sigma, n0, "sigma")
        sig_h = self._sigma(sigma_h, n0, "sigma_h")
        self.n_dropped = 0
        if hmin is not None:
            if not math.isfinite(hmin):
                raise InputError(f"hmin must be finite, got {hmin!r}")
            keep = h >= hmin
            self.n_dropped = int(n0 - np.count_nonzero(keep))
            if self.n_dropped:
                h, x, gidx = h[keep], x[keep], gidx[keep]
                sig = sig[keep] if isinstance(sig, np.ndarray) else sig
                sig_h = sig_h[keep] if isinstance(sig_h, np.ndarray) else sig_h
        if labels.size > 1:
            # Profiles emptied by hmin are dropped; renumber the rest (counting, not sorting, n codes).
            present = np.flatnonzero(np.bincount(gidx, minlength=labels.size))
            if present.size < labels.size:
                new_id = np.zeros(labels.size, dtype=np.intp)
                new_id[present] = np.arange(present.size)
                gidx = new_id[gidx]
            labels = labels[present]
        self.labels = [str(v) for v in labels]
        self.gidx = gidx.astype(np.intp, copy=False)
        self.G = len(self.labels)
        self.h, self.x = h, x
        self._sig, self._sig_h = sig, sig_h
        h_lo, h_hi = (float(h.min()), float(h.max())) if h.size else (0.0, 0.0)
        self.h_lo, self.h_hi = h_lo, h_hi
        if need_positive and h.size and not h_lo > 0.0:
            raise InputError(
                f"h must be > 0 (ln h diverges at the base): {int(np.count_nonzero(h <= 0.0))} value(s) <= 0, "
                f"minimum {h_lo:g}; use hmin or fit_h0"
            )
        n_par = self.G + n_shared
        if h.size < n_par:
            raise InputError(
                f"{h.size} point(s){' after hmin' if hmin is not None else ''} for {n_par} parameters "
                f"({self.G} profile offset(s) + {n_shared} shared): need at least {n_par}"
            )
        if h_lo == h_hi:
            raise InputError(f"all heights are equal (h = {h_lo:g}): the tail shape cannot be fitted")
        # Equal weights (no sigma, or a scalar one) let the linear fit skip the weighting.
        self.w_const: float | None = None
        if sig is None:
            self.w_const = 1.0
        elif isinstance(sig, float):
            try:
                self.w_const = 1.0 / (sig * sig)
            except ZeroDivisionError:  # sig**2 underflows
                self.w_const = math.inf
        self._w: NDArray[np.float64] | None = None
        if self.w_const is not None:
            if not math.isfinite(self.w_const):
                raise InputError("sigma is too small (1/sigma**2 overflows)")
        elif not np.all(np.isfinite(self.w)):
            raise InputError("sigma is too small (1/sigma**2 overflows)")

    @property
    def sigma(self) -> NDArray[np.float64] | None:
        """x-uncertainty per point, or ``None`` when not given."""
        if isinstance(self._sig, float):
            self._sig = np.full(self.h.size, self._sig)
        return self._sig

    @property
    def sigma_h(self) -> NDArray[np.float64] | None:
        """h-uncertainty per point, or ``None`` when not given."""
        if isinstance(self._sig_h, float):
            self._sig_h = np.full(self.h.size, self._sig_h)
        return self._sig_h

    @property
    def w(self) -> NDArray[np.float64]:
        """Weights ``1/sigma**2`` per point (made on first use)."""
        if self._w is None:
            if self.w_const is not None:
                self._w = np.full(self.h.size, self.w_const)
            else:
                sigma = self.sigma
                assert sigma is not None  # w_const is None only when an array sigma was given
                with np.errstate(over="ignore", divide="ignore"):
                    self._w = 1.0 / sigma**2
        return self._w

    @staticmethod
    def _sigma(sigma: ArrayLike | float | None, n: int, name: str) -> NDArray[np.float64] | float | None:
        """Validated sigma: ``None``, a float (one value for all points) or an array of shape (n,)."""
        if sigma is None:
            return None
        s = np.asarray(sigma, dtype=float)
        if s.ndim == 0:
            v = float(s)
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f"{name} must be finite and > 0")
            return v
        if s.shape != (n,):
            raise InputError(f"{name} must be a scalar or have the shape of h, ({n},), got {s.shape}")
        if np.any(~np.isfinite(s)) or np.any(s <= 0.0):
            raise InputError(f"{name} must be finite and > 0")
        return s


def _units(L: str) -> dict[str, str]:
    return {
        "h": L, "x": L, "gamma": "1", "theta_deg": "deg", "l_e": L, "r": "1", "c": f"1/{L}",
        "c_prime": f"1/{L}^2", "h_m": L, "h0": L,
    }


def _loglike(fit: CoefFit, data: _Data, absolute: bool) -> tuple[float, int]:
    """Gaussian log-likelihood and number of fitted parameters (noise level included if estimated)."""
    n = data.h.size
    k = data.G + len(fit.shared_names)
    sum_log_w = n * math.log(data.w_const) if data.w_const is not None else float(np.sum(np.log(data.w)))
    if absolute:
        return -0.5 * (fit.chi2 + n * math.log(2.0 * math.pi) - sum_log_w), k
    rss = max(fit.chi2, np.finfo(float).tiny)
    # ML noise level; relative weights keep their shape.
    return -0.5 * n * (math.log(2.0 * math.pi * rss / n) + 1.0) + 0.5 * sum_log_w, k + 1


def _check_options(
    *, model: str, method: str, gamma: float | None, eta: float | None, grain_size: float, fit_h0: bool,
    bootstrap: int,
) -> float | None:
    """Validate the options of :func:`fit_tail` that do not depend on the data.

    Parameters
    ----------
    model, method, gamma, eta, grain_size, fit_h0, bootstrap
        As in :func:`fit_tail`.

    Returns
    -------
    float or None
        ``B = -1/gamma`` for a fixed ``gamma``, else ``None``.

    Raises
    ------
    InputError
        An unknown model or method, a non-positive ``gamma``, ``eta`` or ``grain_size``,
        ``eta`` with the dry model, ``fit_h0`` with a nonlinear method, a negative ``bootstrap``.
    """
    if model not in MODELS:
        raise InputError(f"model must be 'dry' or 'wet', got {model!r}")
    if method not in METHODS:
        raise InputError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    B_fixed = None
    if gamma is not None:
        if not (math.isfinite(gamma) and gamma > 0.0):
            raise InputError(f"gamma must be finite and > 0, got {gamma!r}")
        B_fixed = -1.0 / float(gamma)
    if eta is not None and not (math.isfinite(eta) and eta > 0.0):
        raise InputError(f"eta must be finite and > 0, got {eta!r}")
    if eta is not None and model != "wet":
        raise InputError("eta (for c_prime) needs the wet model")
    if not (math.isfinite(grain_size) and grain_size > 0.0):
        raise InputError(f"grain_size must be finite and > 0, got {grain_size!r}")
    if fit_h0 and method != "linear":
        raise InputError("fit_h0 is available with method='linear' only")
    if int(bootstrap) < 0:
        raise InputError(f"bootstrap must be >= 0, got {bootstrap}")
    return B_fixed


def _s_top(data: _Data, h0: float) -> NDArray[np.float64]:
    """Highest ``s = h - h0`` of each profile.

    Parameters
    ----------
    data : _Data
        The validated input.
    h0 : float
        Height origin (length unit).

    Returns
    -------
    ndarray, shape (G,)
        ``max(h - h0)`` per profile (length unit).
    """
    if data.G == 1:
        return np.array([data.h_hi - h0])
    s_top = np.full(data.G, -np.inf)
    np.maximum.at(s_top, data.gidx, data.h - h0)
    return s_top


def _overhang(fit: CoefFit, *, s_min: float, s_max: float, h0: float) -> float | None:
    """Lowest height inside the data where the fitted ``dx/dh`` changes sign, if any.

    Parameters
    ----------
    fit : CoefFit
        The fitted coefficients.
    s_min, s_max : float
        Range of ``s = h - h0`` covered by the data (length unit).
    h0 : float
        Height origin (length unit).

    Returns
    -------
    float or None
        The height ``h`` of the first turning point in ``[s_min, s_max]``, or ``None``.
    """
    turns = turning_points_coef(fit.value("B"), fit.value("C"), fit.value("D"))
    inside = turns[(turns >= s_min) & (turns <= s_max)] if turns.size else turns
    return float(inside[0] + h0) if inside.size else None


def _coef_record(fit: CoefFit) -> dict[str, Any]:
    """The coefficients and their covariance blocks as plain lists (``FitResult.coef``).

    Parameters
    ----------
    fit : CoefFit
        The fitted coefficients.

    Returns
    -------
    dict
        ``A`` (per profile), ``B``, ``C``, ``D``, ``h0``, ``shared_names``, ``cov_shared``,
        ``cov_offset_shared``, ``var_offset``.
    """
    return {
        "A": fit.A.tolist(), "B": fit.value("B"), "C": fit.value("C"), "D": fit.value("D"), "h0": fit.value("h0"),
        "shared_names": list(fit.shared_names), "cov_shared": fit.cov_shared.tolist(),
        "cov_offset_shared": fit.cov_os.tolist(), "var_offset": fit.var_o.tolist(),
    }


def fit_tail(
    h: ArrayLike,
    x: ArrayLike,
    *,
    model: str = "dry",
    groups: ArrayLike | None = None,
    sigma: ArrayLike | float | None = None,
    sigma_h: ArrayLike | float | None = None,
    gamma: float | None = None,
    fit_h0: bool = False,
    method: str = "linear",
    hmin: float | None = None,
    eta: float | None = None,
    grain_size: float = 1.0,
    units: str = "cm",
    bootstrap: int = 0,
    rng: np.random.Generator | int | None = None,
) -> FitResult:
    """Fit the dry (equation 3) or wet (equation 6) tail model to surface points ``x(h)``.

    The default is weighted linear least squares in ``x(h)`` form: exact on exact
    data and fast. Several profiles (``groups``) are fitted jointly with one offset
    each and ``gamma``, ``l_e``, ``c`` shared.

    Parameters
    ----------
    h : array_like, shape (n,)
        Heights above the base (length unit ``units``); ``> 0`` unless ``fit_h0``.
    x : array_like, shape (n,)
        Horizontal distances from the apex axis (same unit).
    model : {"dry", "wet"}
        Eq. (3) (basis ``1, h, ln h``) or eq. (6) (basis ``1, h, h**2, ln h``).
    groups : array_like, shape (n,), optional
        Profile label of each point; one free offset (``h_m``) per profile.
    sigma : float or array_like, shape (n,), optional
        Absolute uncertainty of ``x`` (length unit). Without it the covariance is scaled
        by the residual variance (like ``curve_fit(absolute_sigma=False)``) and the ci95
        uses Student t; with it the ci95 uses the normal quantile.
    sigma_h : float or array_like, optional
        Uncertainty of ``h``: used by ``method="odr"`` (where a missing one of ``sigma`` and
        ``sigma_h`` defaults to the other: geometric orthogonal distance) and ``method="nls"``
        (residuals in ``h``; without it, ``sigma |dh/dx|``). Given sigmas are absolute.
    gamma : float, optional
        Hold ``gamma`` fixed (e.g. ``sqrt(3)`` for the lattice).
    fit_h0 : bool
        Also fit an offset ``h0`` of the height origin (``h -> h - h0``; variable projection).
    method : {"linear", "odr", "nls"}
        Linear LSQ in ``x(h)``; orthogonal distance (errors in ``h`` and ``x``); or nonlinear
        least squares of ``h`` against the stable inverse ``h(x)``.
    hmin : float, optional
        Drop points with ``h < hmin`` (the foot of the heap) before fitting.
    eta : float, optional
        Blocking probability; adds ``c_prime = 2 c / (gamma l eta)`` (wet model).
    grain_size : float
        Grain size ``l`` (length unit) for ``r = l / l_e`` and ``c_prime``.
    units : str
        Length unit, recorded as the result's ``units``.
    bootstrap : int
        If > 0, the number of bootstrap resamples (over profiles when there are several,
        over points otherwise); the stderr and ci95 (percentile) then come from it.
    rng : numpy.random.Generator or int, optional
        Random source for the bootstrap.

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        Bad input: NaN/inf, ``h <= 0``, all-equal ``h``, fewer points than parameters...
    FitError
        Parameters not identifiable from these heights.

    Warns
    -----
    UncertaintyWarning
        Uncertainties cannot be estimated (no degrees of freedom, singular covariance).
    FitWarning
        The fitted curve overhangs inside the data, or ``h_m`` is undefined.

    Examples
    --------
    Exact points of eq. (3) with the paper's polenta constants (``gamma = 0.98``,
    ``l_e = 1.5 mm``), in cm, give the constants back:

    >>> import numpy as np
    >>> from pileimg.fit import fit_tail
    >>> from pileimg.models import DryTail
    >>> h = np.linspace(0.05, 4.0, 200)                       # cm above the base
    >>> x = DryTail(gamma=0.98, l_e=0.15, h_m=5.0).x_of_h(h)   # cm from the apex axis
    >>> fit = fit_tail(h, x, model="dry")
    >>> list(fit.params)
    ['gamma', 'theta_deg', 'l_e', 'r', 'h_m']
    >>> print(f"{fit.params['gamma'].value:.6f} {fit.params['l_e'].value:.6f} cm {fit.params['h_m'].value:.6f} cm")
    0.980000 0.150000 cm 5.000000 cm
    """
    t0 = time.perf_counter()
    B_fixed = _check_options(model=model, method=method, gamma=gamma, eta=eta, grain_size=grain_size,
                             fit_h0=fit_h0, bootstrap=bootstrap)
    wet = model == "wet"
    n_shared = (B_fixed is None) + wet + 1 + bool(fit_h0)
    data = _Data(h, x, groups=groups, sigma=sigma, sigma_h=sigma_h, hmin=hmin, need_positive=not fit_h0, n_shared=n_shared)
    # Known sigmas are taken as absolute (sigma_h counts for the methods that use it).
    absolute = sigma is not None or (method != "linear" and sigma_h is not None)
    opts: CoefOpts = {"wet": wet, "B_fixed": B_fixed, "absolute_sigma": absolute}

    fit = fit_coef(data, method=method, fit_h0=fit_h0, **opts)
    h0 = fit.value("h0")
    s_top = _s_top(data, h0)
    params, h_m, notes = derive_params(
        fit, wet=wet, groups=data.labels, s_top=s_top, eta=eta, grain_size=grain_size, absolute_sigma=absolute,
        gamma_fixed=gamma,
    )
    info: dict[str, Any] = {
        "gamma_fixed": gamma, "fit_h0": bool(fit_h0), "eta": eta, "grain_size": grain_size, "hmin": hmin,
        "n_dropped": data.n_dropped, "sigma_given": absolute, "sigma_h_given": sigma_h is not None,
    }
    h_over = _overhang(fit, s_min=data.h_lo - h0, s_max=float(s_top.max()), h0=h0)
    if h_over is not None:
        info["overhang"] = {"h": h_over}
        notes.append(
            f"the fitted curve overhangs: dx/dh changes sign at h = {h_over:.6g} inside the data "
            "(h(x) multivalued there)"
        )
    method_name = method
    if bootstrap:
        params = bootstrap_params(
            data, params, n_boot=int(bootstrap), rng=rng, method=method, fit_h0=fit_h0, eta=eta,
            grain_size=grain_size, **opts,
        )
        info["bootstrap"] = {"n_boot": int(bootstrap), "over": "profiles" if data.G > 1 else "points", "ci": "percentile"}
        method_name = f"{method}+bootstrap"
    unc_notes = list(fit.notes)
    for note in unc_notes:
        if not bootstrap:
            warnings.warn(note, UncertaintyWarning, stacklevel=2)
    for note in notes:
        warnings.warn(note, FitWarning, stacklevel=2)
    info["warnings"] = unc_notes + notes
    loglike, n_fitted = _loglike(fit, data, absolute)
    res = FitResult(
        model=model, method=method_name, params=params, coef=_coef_record(fit), groups=list(data.labels),
        residuals=fit.residuals, chi2=fit.chi2, dof=fit.dof, n_points=int(data.h.size),
        runtime_s=time.perf_counter() - t0, units=_units(units), absolute_sigma=absolute,
        n_fitted=n_fitted, loglike=loglike, info=info, fitted_h=data.h.copy(), fitted_group=data.gidx.copy(),
    )
    log.info("fit %s/%s: %d points, %d profile(s), chi2/dof = %.4g", model, method_name, res.n_points, data.G, res.redchi)
    return res


def _group_index(groups: np.ndarray | pd.Categorical) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(groups.astype(str), return_inverse=True)`` by hashing: no fixed-width string copy of every row."""
    uniques: Any
    if isinstance(groups, pd.Categorical):  # codes already (profile_groups): no hashing at all
        codes, uniques = np.asarray(groups.codes), groups.categories
    else:
        codes, uniques = pd.factorize(groups.ravel(), use_na_sentinel=False)
    text = np.array([str(u) for u in uniques], dtype=str)
    labels, remap = np.unique(text, return_inverse=True)
    codes = codes.astype(np.intp, copy=False)
    np.take(remap.astype(np.intp), codes, out=codes)  # in place: no second array of n codes
    return labels, codes


@overload
def fit_profiles(table: ProfileTable, *, model: str = ..., by: None = ..., **kw: Any) -> FitResult: ...


@overload
def fit_profiles(table: ProfileTable, *, model: str = ..., by: str, **kw: Any) -> dict[str, FitResult]: ...


def fit_profiles(
    table: ProfileTable, *, model: str = "dry", by: str | None = None, **kw: Any
) -> FitResult | dict[str, FitResult]:
    """Fit a :class:`~pileimg.profiles.ProfileTable`.

    All profiles (distinct ``sample, time, side``) are fitted jointly with one offset each,
    or, with ``by``, each group of that column separately.

    Parameters
    ----------
    table : ProfileTable
        The profiles (``h`` and ``x`` in the table's length unit: cm, px or lattice units).
    model : {"dry", "wet"}
        Eq. (3) or eq. (6).
    by : {None, "sample", "time", "side"}
        Fit each value of this column separately; returns ``{str(value): FitResult}``.
    **kw
        Passed to :func:`fit_tail` (``units`` defaults to the table's length unit).

    Returns
    -------
    FitResult or dict of str to FitResult
        One joint fit (profiles labelled ``"sample/time/side"``, see
        :func:`pileimg.profiles.profile_labels`), or with ``by`` one fit per value of that column.

    Raises
    ------
    InputError
        An empty table, a bad ``by``, or bad input to :func:`fit_tail`.

    Examples
    --------
    Two frames of a growing heap, the later one shifted 0.5 cm outwards: one ``gamma`` and
    ``l_e`` for both, one apex height each.

    >>> import numpy as np
    >>> from pileimg.fit import fit_profiles
    >>> from pileimg.models import DryTail
    >>> from pileimg.profiles import make_profile_table
    >>> h = np.linspace(0.05, 4.0, 100)                       # cm
    >>> x = DryTail(gamma=0.98, l_e=0.15, h_m=5.0).x_of_h(h)   # cm
    >>> table = make_profile_table(np.r_[h, h], np.r_[x, x + 0.5], time=np.repeat([0.0, 2.0], h.size))
    >>> fit = fit_profiles(table, model="dry")
    >>> fit.groups
    ['0/0/right', '0/2/right']
    >>> print(f"{fit.params['gamma'].value:.6f}", {k: round(v, 4) for k, v in fit.h_m.items()})
    0.980000 {'0/0/right': 5.0, '0/2/right': 5.4766}
    >>> sorted(fit_profiles(table, by="time"))
    ['0', '2']
    """
    if by not in (None, "sample", "time", "side"):
        raise InputError(f"by must be sample, time or side; got {by!r}")
    if len(table) == 0:
        raise InputError("the profile table is empty")
    kw.setdefault("units", table.length_unit)
    df = table.data
    if by is not None:
        out: dict[str, FitResult] = {}
        for value, sub in df.groupby(by, sort=True, observed=True):
            label = time_label(cast(float, value)) if by == "time" else str(value)
            out[label] = fit_profiles(ProfileTable(sub.reset_index(drop=True), table.meta), model=model, **kw)
        return out
    return fit_tail(df["h"].to_numpy(float), df["x"].to_numpy(float), model=model, groups=profile_groups(df), **kw)
