"""Error budget of a tail fit: a statistical part that respects correlated residuals, plus systematics.

The covariance of :func:`pileimg.fit.fit_tail` assumes independent residuals. Along a
measured profile they are not (grain texture, blur, codec blocks), and the frames of one
heap repeat nearly the same measurement. :func:`fit_with_budget` therefore replaces it by

* a **statistical** part, from one of

  - ``"jackknife over heaps"``: delete-one-heap jackknife when the table holds at least
    :data:`MIN_HEAPS_FOR_RESAMPLING` samples (independent heaps or inputs), Student t with
    ``K - 1`` degrees of freedom;
  - ``"effective n (h-block sandwich)"``: otherwise, a cluster-robust sandwich covariance whose
    clusters are blocks of height (every profile of one sample that falls in the same block of
    ``h`` is one cluster, so frames of one heap count once at each height), bias-reduced (CR2:
    each cluster's residuals scaled by ``(I - H_cc)^(-1/2)``, as the fit leans on the foot's few
    high-leverage blocks), with Bartlett weights
    to the neighbouring blocks within one residual autocorrelation length (at least two); the block
    width is three autocorrelation lengths, at most a twelfth of the height range.
    Degrees of freedom: clusters minus parameters.

* **systematic** parts propagated from the measurement chain (:class:`Systematics`):

  - ``base line``: refit with every height moved by the base line's standard uncertainty;
  - ``px/cm calibration``: a relative scale error moves ``l_e``, ``r``, ``c`` (not ``gamma``);
  - ``h-window (hmin)``: the largest change when more of the lowest points (the foot, where blur
    and the plate bias the edge most) are dropped, less what dropping points changes by chance
    (:func:`excess_change`; the change's own scatter from the jackknife over heaps of the change,
    or :func:`change_cov`: its least-squares weights applied to the residuals shifted along the
    profiles, as the residuals of the dropped points themselves hold the bias to be measured);
  - ``h-window (top)``: the same with the top of each profile left out (the apex, where the sides
    meet and blur rounds the tip);
  - ``left/right``: half the difference between the two sides fitted apart (a residual tilt,
    a light gradient or an off-centre apex axis move the sides in opposite directions), less
    what the sides' statistical scatter explains;
  - ``edge method``: the spread between sub-pixel edge methods, when the caller measured it.

Besides, :func:`drop_outliers` removes stray points (far from the wet fit) before fitting.

The total standard uncertainty is the quadrature sum; the total ci95 uses Student t with the
Welch-Satterthwaite effective degrees of freedom (normal when the systematics dominate).
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import pandas as pd
from scipy.special import stdtrit

from pileimg.errors import FitError, InputError
from pileimg.fit.api import fit_profiles
from pileimg.fit._derived import derive_params
from pileimg.fit._linear import CoefFit, basis
from pileimg.fit.result import FitResult, Param
from pileimg.profiles import ProfileTable

__all__ = ["Systematics", "fit_with_budget", "excess_change", "drop_outliers", "OUTLIER_MADS", "statistical_cov", "change_cov", "SHARED_PARAMS", "MIN_HEAPS_FOR_RESAMPLING"]

log = logging.getLogger(__name__)

#: Parameters that get a budget (per-profile ``h_m`` keep the covariance interval).
SHARED_PARAMS: tuple[str, ...] = ("gamma", "theta_deg", "l_e", "r", "c", "c_prime")
#: Independent heaps needed before the statistical part resamples heaps rather than blocks of height.
MIN_HEAPS_FOR_RESAMPLING = 5
_BLOCKS_PER_CORR = 3.0  # block width in residual autocorrelation lengths
_MIN_BLOCKS = 12  # at least this many height blocks per heap
#: A point is an outlier when its residual from the wet fit exceeds this many robust standard deviations.
OUTLIER_MADS = 10.0


@dataclass(frozen=True)
class Systematics:
    """What the measurement chain knows about its own systematic errors (length unit of the table).

    Parameters
    ----------
    base_sigma : float
        Standard uncertainty of the height origin (the base line), length unit; 0: not included.
    base_note : str
        Where ``base_sigma`` came from (recorded in the budget).
    scale_rel : float
        Relative standard uncertainty of the px/cm calibration (e.g. 0.005 for 0.5 %).
    hmin_alternatives : tuple of float, optional
        Other lower ends of the h-window (absolute heights, length unit) for the ``hmin``
        sensitivity; default: 3 and 6 median height spacings of a profile (about 3 and 6 px)
        above the lowest fitted point.
    hmin : float, optional
        Lower end of the fitted h-window that the caller recommends (used by
        :func:`pileimg.analysis.analyze`; ``fit_with_budget`` itself takes ``hmin=``).
    rms_limit : float, optional
        Residual RMS (length unit) above which :func:`pileimg.analysis.analyze` flags the fit.
    edge_method : dict, optional
        ``{model: {parameter: standard uncertainty}}`` from the spread between sub-pixel edge
        methods, measured by the caller (:func:`pileimg.runs.analyze.run_analyze`); ``None``: not included.
    edge_note : str
        How ``edge_method`` was measured.
    top_cuts : tuple of float, optional
        Heights (length unit) left out below each profile's top for the ``h-window (top)``
        sensitivity; default: 10 and 20 median height spacings (about 10 and 20 px).
    """

    base_sigma: float = 0.0
    base_note: str = "not given"
    scale_rel: float = 0.0
    hmin_alternatives: tuple[float, ...] | None = None
    hmin: float | None = None
    rms_limit: float | None = None
    edge_method: dict[str, dict[str, float]] | None = None
    edge_note: str = "not measured"
    top_cuts: tuple[float, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (recorded in ``info["systematics"]``).

        Returns
        -------
        dict
            One entry per field, tuples as lists; a JSON serialiser takes it as it is.
        """
        return {"base_sigma": self.base_sigma, "base_note": self.base_note, "scale_rel": self.scale_rel,
                "hmin": self.hmin, "rms_limit": self.rms_limit,
                "hmin_alternatives": None if self.hmin_alternatives is None else list(self.hmin_alternatives),
                "edge_method": None if self.edge_method is None else {k: dict(v) for k, v in self.edge_method.items()},
                "edge_note": self.edge_note, "top_cuts": None if self.top_cuts is None else list(self.top_cuts)}


@dataclass
class _Stat:
    method: str
    sigma: dict[str, float]
    dof: float
    detail: dict[str, Any] = field(default_factory=dict)
    # the heap jackknife's leave-one-out values (heap -> parameter -> value), for the scatter of a refit's change
    reps: dict[str, dict[str, float]] | None = None


def _shared_values(fit: FitResult) -> dict[str, float]:
    return {k: fit.params[k].value for k in SHARED_PARAMS if k in fit.params and not fit.params[k].fixed}


def _refit(table: ProfileTable, model: str, kw: dict[str, Any]) -> FitResult | None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = fit_profiles(table, model=model, **kw)
        except (InputError, FitError) as exc:
            log.info("budget refit failed: %s", exc)
            return None
    assert isinstance(res, FitResult)
    return res


def _corr_length(fit: FitResult) -> tuple[float, float]:
    """Residual autocorrelation length along h (length unit) and the median height spacing."""
    h = np.asarray(fit.fitted_h, dtype=float)
    g = np.asarray(fit.fitted_group, dtype=np.intp)
    e = np.asarray(fit.residuals, dtype=float)
    spacings, acfs = [], []
    for j in np.unique(g):
        m = g == j
        if m.sum() < 20:
            continue
        o = np.argsort(h[m])
        hh, ee = h[m][o], e[m][o]
        spacings.append(float(np.median(np.diff(hh))))
        ee = ee - ee.mean()
        var = float(ee @ ee)
        if var <= 0:
            continue
        nl = min(200, ee.size // 4)
        acfs.append(np.array([float(ee[: ee.size - k] @ ee[k:]) / var for k in range(nl)]))
    dh = float(np.median(spacings)) if spacings else float(np.ptp(h)) / max(h.size, 1)
    if not acfs:
        return dh, dh
    nl = min(a.size for a in acfs)
    acf = np.mean([a[:nl] for a in acfs], axis=0)
    below = np.flatnonzero(acf < 0.1)
    lag = int(below[0]) if below.size else nl
    return max(lag, 1) * max(dh, 1e-300), dh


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
    names = [n for n in fit.coef["shared_names"] if n != "h0"]
    s = np.asarray(fit.fitted_h, dtype=float) - float(fit.coef.get("h0", 0.0))
    g = np.asarray(fit.fitted_group, dtype=np.intp)
    e = np.asarray(fit.residuals, dtype=float)
    G = len(fit.groups)
    Zs, scale, bread, cnt = _design(s, g, G, names)
    b = np.floor((s - s.min()) / block).astype(np.intp)
    nb = int(b.max()) + 1
    heap = np.asarray(sample_of_group, dtype=np.intp)[g]
    e = _cr2_residuals(Zs, bread, e, g, cnt, heap * nb + b)
    W = Zs @ bread / scale  # coefficient change = W' e (linear least squares)
    u = W * e[:, None]
    K = int(heap.max()) + 1
    S = np.zeros((K, nb, len(names)))
    np.add.at(S, (heap, b), u)
    meat = np.einsum("hai,haj->ij", S, S)
    L = max(2, min(int(lags), nb // 3))
    for lag in range(1, L + 1):  # Bartlett weights to the neighbouring blocks
        wt = 1.0 - lag / (L + 1.0)
        if nb > lag:
            cross = np.einsum("hai,haj->ij", S[:, :-lag], S[:, lag:])
            meat += wt * (cross + cross.T)
    n_cl = int(np.count_nonzero(np.abs(S).sum(axis=2) > 0))
    return meat, n_cl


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
    scale that grows on the shallow foot (``_noise_scale``, measured on the points every
    refit keeps), the weights are applied instead to the scaled residuals shifted along every
    profile by ``m`` points (all profiles by the same ``m``, circularly, so that frames and sides
    keep their mutual correlation at equal height), scaled back at the target point:
    ``cov = mean_m (w' e_m)(w' e_m)'``, over every shift ``m > 0`` that keeps the dropped points
    on a contiguous run of residuals.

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
        Residuals that stand for the noise (default: the full fit's; :func:`fit_with_budget`
        passes the refit's own where it has them, so that what the refit absorbs is not taken
        for noise).

    Returns
    -------
    ndarray, shape (k, k)
        Covariance of the combined coefficient change (``fit.coef["shared_names"]`` order, ``h0`` left out).
    """
    names = [n for n in fit.coef["shared_names"] if n != "h0"]
    s = np.asarray(fit.fitted_h, dtype=float) - float(fit.coef.get("h0", 0.0))
    g = np.asarray(fit.fitted_group, dtype=np.intp)
    e = np.asarray(fit.residuals if noise is None else noise, dtype=float)
    G = len(fit.groups)
    Zs, scale, bread, _ = _design(s, g, G, names)
    W = -(Zs @ bread / scale) * float(sum(signs))
    for keep, sign in zip(subsets, signs):
        k = np.asarray(keep, dtype=bool)
        Zk, sk, bk, _ = _design(s[k], g[k], G, names)
        W[k] += sign * (Zk @ bk / sk)
    # rank of each point from the bottom of its profile, and each profile's length
    order = np.lexsort((s, g))
    cnt = np.bincount(g, minlength=G)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
    rank = np.empty(g.size, dtype=np.intp)
    rank[order] = np.arange(g.size) - start[g[order]]
    f = _noise_scale(fit, s, e, np.logical_and.reduce([np.asarray(k, dtype=bool) for k in subsets]))
    eta = e / f
    dropped = ~np.logical_and.reduce([np.asarray(k, dtype=bool) for k in subsets])
    n_drop = np.bincount(g[dropped], minlength=G)
    cov = np.zeros((len(names), len(names)))
    n_used = 0
    for m in range(1, int(cnt.max())):
        wrapped = rank + m >= cnt[g]
        # the dropped block must map onto a contiguous run of residuals (its noise is correlated)
        n_wrap = np.bincount(g[dropped & wrapped], minlength=G)
        if np.any((n_wrap > 0) & (n_wrap < n_drop)):
            continue
        src = order[start[g] + (rank + m) % cnt[g]]  # residual m points higher up the same profile
        d = W.T @ (eta[src] * f)
        cov += np.outer(d, d)
        n_used += 1
    return cov / max(n_used, 1)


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


def _design(s: np.ndarray, g: np.ndarray, G: int, names: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Within-profile (offset-free) design of the shared coefficients: scaled Z, its scale, (Z'Z)^-1, counts."""
    X = basis(s, names)
    cnt = np.bincount(g, minlength=G).astype(float)
    safe = np.maximum(cnt, 1.0)
    mX = np.column_stack([np.bincount(g, weights=X[:, j], minlength=G) for j in range(X.shape[1])]) / safe[:, None]
    Z = X - mX[g]
    scale = np.sqrt((Z * Z).sum(axis=0))
    Zs = Z / scale
    return Zs, scale, np.linalg.inv(Zs.T @ Zs), safe


def _cr2_residuals(Zs: np.ndarray, bread: np.ndarray, e: np.ndarray, g: np.ndarray, cnt: np.ndarray,
                   cluster: np.ndarray) -> np.ndarray:
    """Bias-reduced (CR2, Bell & McCaffrey) residuals: ``(I - H_cc)^(-1/2) e_c`` per cluster.

    The fit pulls the curve towards a cluster with high leverage (the foot's few blocks carry most
    of ``l_e``), so raw residuals there understate the errors; ``H_cc`` is the cluster's block of
    the hat matrix (shared coefficients plus the per-profile offsets).
    """
    out = e.copy()
    Lb = np.linalg.cholesky(bread)
    order = np.argsort(cluster, kind="stable")
    cuts = np.flatnonzero(np.diff(cluster[order])) + 1
    for idx in np.split(order, cuts):
        gc = g[idx]
        ug, inv = np.unique(gc, return_inverse=True)
        # H_cc = A A' (low rank: shared coefficients plus one offset per profile in the cluster)
        D = np.zeros((idx.size, ug.size))
        D[np.arange(idx.size), inv] = 1.0 / np.sqrt(cnt[gc])
        A = np.hstack([Zs[idx] @ Lb, D])
        U, sv, _ = np.linalg.svd(A, full_matrices=False)
        lev = np.clip(sv * sv, 0.0, 1.0 - 1e-6)
        ec = e[idx]
        out[idx] = ec + U @ ((1.0 / np.sqrt(1.0 - lev) - 1.0) * (U.T @ ec))
    return out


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
        cf, wet=fit.model == "wet", groups=["0"], s_top=np.array([float(np.max(np.asarray(fit.fitted_h, dtype=float)))]), eta=info.get("eta"),
        grain_size=float(info.get("grain_size", 1.0)), absolute_sigma=True, gamma_fixed=info.get("gamma_fixed"),
    )
    return {k: params[k].stderr for k in SHARED_PARAMS if k in params}


def _statistical(table: ProfileTable, fit: FitResult, model: str, kw: dict[str, Any]) -> _Stat:
    df = table.data
    samples = sorted(df["sample"].astype(str).unique())
    K = len(samples)
    base = _shared_values(fit)
    if K >= MIN_HEAPS_FOR_RESAMPLING:
        loo = _leave_one_heap_out(table, model, kw, base)
        sig = {k: _jackknife_sigma([v[k] for v in loo.values()]) for k in base}
        return _Stat("jackknife over heaps", sig, float(K - 1), {"heaps": K}, reps=loo)
    corr, dh = _corr_length(fit)
    h = np.asarray(fit.fitted_h, dtype=float)
    span = float(np.ptp(h))
    block = min(max(_BLOCKS_PER_CORR * corr, 4.0 * dh), span / _MIN_BLOCKS) if span > 0 else 1.0
    label_sample = {lab: lab.rsplit("/", 2)[0] for lab in fit.groups}
    codes = {smp: i for i, smp in enumerate(sorted(set(label_sample.values())))}
    sog = np.array([codes[label_sample[lab]] for lab in fit.groups], dtype=np.intp)
    lags = int(math.ceil(corr / block)) + 1 if block > 0 else 2
    cov, n_cl = statistical_cov(fit, sog, block=block, lags=lags)
    sig = _sandwich_sigma(fit, cov)
    n_coef = len([n for n in fit.coef["shared_names"] if n != "h0"])
    return _Stat("effective n (h-block sandwich)", sig, float(max(n_cl - n_coef, 1)),
                 {"block": block, "lags": lags, "clusters": n_cl, "corr_length": corr, "heaps": K})


def _leave_one_heap_out(table: ProfileTable, model: str, kw: dict[str, Any], base: dict[str, float]
                        ) -> dict[str, dict[str, float]]:
    df = table.data
    out = {}
    for smp in sorted(df["sample"].astype(str).unique()):
        r = _refit(ProfileTable(df[df["sample"].astype(str) != smp].reset_index(drop=True), table.meta), model, kw)
        if r is not None:
            out[smp] = {k: r.params[k].value for k in base}
    return out


def _jackknife_sigma(values: list[float]) -> float:
    a = np.asarray(values, dtype=float)
    m = a.size
    return float(math.sqrt((m - 1) / m * np.sum((a - a.mean()) ** 2))) if m >= 2 else math.nan


def _change_sigma(table: ProfileTable, fit: FitResult, model: str, kw: dict[str, Any], stat: _Stat,
                  parts: list[tuple[float, np.ndarray, dict[str, Any], FitResult]]) -> dict[str, float]:
    """Statistical standard deviation of ``sum_j sign_j (theta_j - theta_full)``, the refits on subsets.

    ``parts``: ``(sign, rows, kw_j, fit_j)`` per refit: the table rows it uses, its fit options and
    result. With several heaps the jackknife over heaps repeats each refit without each heap (the
    statistical part's own resampling, applied to the change itself); otherwise the change is the
    linear function of the residuals that it is, and :func:`change_cov` gives its scatter from
    the residuals shifted along the profiles.
    """
    base = _shared_values(fit)
    df = table.data
    if stat.reps is not None:
        d_loo: dict[str, list[float]] = {k: [] for k in base}
        for smp, full_k in stat.reps.items():
            keep_heap = df["sample"].astype(str).to_numpy() != smp
            vals = {k: 0.0 for k in base}
            ok = True
            for sign, rows, kw_j, _ in parts:
                sub = df[rows & keep_heap].reset_index(drop=True)
                r = _refit(ProfileTable(sub, table.meta), model, kw_j) if len(sub) else None
                if r is None:
                    ok = False
                    break
                for k in base:
                    vals[k] += sign * (r.params[k].value - full_k[k])
            if ok:
                for k in base:
                    d_loo[k].append(vals[k])
        return {k: _jackknife_sigma(v) for k, v in d_loo.items()}
    hmin = kw.get("hmin")
    used = df["h"].to_numpy(float) >= hmin if hmin is not None else np.ones(len(df), dtype=bool)
    if int(used.sum()) != len(fit.residuals):
        return {k: math.nan for k in base}
    h_used = df["h"].to_numpy(float)[used]
    subsets = []
    noise = np.asarray(fit.residuals, dtype=float).copy()
    for _, rows, kw_j, fit_j in parts:
        keep = np.asarray(rows, dtype=bool)[used]
        if kw_j.get("hmin") is not None:
            keep &= h_used >= float(kw_j["hmin"])
        if int(keep.sum()) != len(fit_j.residuals):
            return {k: math.nan for k in base}
        subsets.append(keep)
        # the refit's own residuals where it has them: what it absorbs is not noise
        noise[keep] = np.asarray(fit_j.residuals, dtype=float)
    cov = change_cov(fit, subsets, [p[0] for p in parts], noise=noise)
    return _sandwich_sigma(fit, cov)





def _nan0(v: float | None) -> float:
    return float(v) if v is not None and math.isfinite(float(v)) else 0.0


def _raw_note(raw: dict[str, float]) -> str:
    shown = {k: v for k, v in raw.items() if k in ("gamma", "l_e", "c")}
    return " (raw change " + ", ".join(f"{k} {v:.3g}" for k, v in shown.items()) + ")" if shown else ""


def excess_change(d: float, var_d: float) -> float:
    """Systematic part of an observed change ``d`` whose statistical variance is ``var_d``.

    ``sqrt(max(0, d**2 - var_d))`` (``var_d < 0`` counts as 0): the change a refit shows, less the
    scatter that its statistical variance explains, so that noise is not counted twice (once in
    the statistical part, once as a systematic).

    Parameters
    ----------
    d : float
        Observed change of a parameter between two fits (its unit).
    var_d : float
        Statistical variance of that change (unit squared).

    Returns
    -------
    float
        Systematic standard uncertainty (unit of ``d``), ``0 <= result <= |d|``.
    """
    return float(math.sqrt(max(0.0, d * d - max(0.0, var_d))))


def _systematic(table: ProfileTable, fit: FitResult, model: str, kw: dict[str, Any],
                sysm: Systematics, stat: _Stat | None = None) -> list[tuple[str, dict[str, float], str]]:
    base = _shared_values(fit)
    out: list[tuple[str, dict[str, float], str]] = []
    df = table.data
    if sysm.base_sigma > 0:
        moved = df.copy()
        moved["h"] = moved["h"].to_numpy(float) + sysm.base_sigma
        # the window's lower end is measured from the base too: the same points stay in the fit
        kw_moved = {**kw, "hmin": kw["hmin"] + sysm.base_sigma} if kw.get("hmin") is not None else kw
        r = _refit(ProfileTable(moved, table.meta), model, kw_moved)
        if r is not None:
            out.append(("base line", {k: abs(r.params[k].value - v) for k, v in base.items()},
                        f"all heights moved by the base line's sigma = {sysm.base_sigma:.3g} ({sysm.base_note})"))
    else:
        out.append(("base line", {k: 0.0 for k in base}, f"not included ({sysm.base_note})"))
    if sysm.scale_rel > 0:
        eps = sysm.scale_rel
        d = {k: 0.0 if k in ("gamma", "theta_deg") else abs(v) * eps for k, v in base.items()}
        out.append(("px/cm calibration", d, f"relative scale uncertainty {eps:.3g} (scene px_per_cm_rel_uncertainty)"))
    else:
        out.append(("px/cm calibration", {k: 0.0 for k in base}, "not included (no px_per_cm_rel_uncertainty)"))
    h_lo = float(np.min(np.asarray(fit.fitted_h, dtype=float)))
    if sysm.hmin_alternatives is not None:
        cuts = tuple(sysm.hmin_alternatives)
    else:
        _, dh = _corr_length(fit)
        cuts = (h_lo + 3.0 * dh, h_lo + 6.0 * dh)
    stat_full = _statistical(table, fit, model, kw) if stat is None else stat
    how = ("the jackknife over heaps of the change" if stat_full.reps is not None
           else "its weights on the residuals shifted along the profiles")
    all_rows = np.ones(len(df), dtype=bool)
    worst, raw, used = _cut_term(table, fit, model, kw, stat_full, [(all_rows, {**kw, "hmin": c}) for c in cuts], cuts)
    out.append(("h-window (hmin)", worst, "largest change with the lower end of the h-window at "
                + ", ".join(f"{c:.3g}" for c in used) + f" instead of {kw.get('hmin') if kw.get('hmin') is not None else h_lo:.3g}"
                + f", less what chance explains (the change's own scatter: {how})" + _raw_note(raw)))
    if sysm.top_cuts is not None:
        tops = tuple(sysm.top_cuts)
    else:
        _, dh = _corr_length(fit)
        tops = (10.0 * dh, 20.0 * dh)
    h_all = df["h"].to_numpy(float)
    h_top = df.groupby(["sample", "time", "side"], sort=False, observed=True)["h"].transform("max").to_numpy(float)
    worst, raw, used = _cut_term(table, fit, model, kw, stat_full, [(h_all < h_top - c, kw) for c in tops], tops)
    out.append(("h-window (top)", worst, "largest change with the top "
                + ", ".join(f"{c:.3g}" for c in used) + " of each profile left out (the apex, where the sides meet "
                f"and blur rounds the tip), less what chance explains ({how})" + _raw_note(raw)))
    sides = sorted(df["side"].astype(str).unique())
    if len(sides) == 2:
        side_tables = [ProfileTable(df[df["side"].astype(str) == sd].reset_index(drop=True), table.meta) for sd in sides]
        per_side = [_refit(t, model, kw) for t in side_tables]
        if all(r is not None for r in per_side):
            a, b = per_side
            assert a is not None and b is not None
            sa, sb = (_statistical(t, f, model, kw) for t, f in zip(side_tables, (a, b)))
            lr, lr_raw = {}, {}
            for k in base:
                d = abs(a.params[k].value - b.params[k].value) / 2.0
                # independent halves: var((a - b) / 2) = (var_a + var_b) / 4
                var_d = (_nan0(sa.sigma.get(k)) ** 2 + _nan0(sb.sigma.get(k)) ** 2) / 4.0
                lr_raw[k] = d
                lr[k] = excess_change(d, var_d)
            out.append(("left/right", lr, "half the difference between the sides fitted apart (tilt, light gradient, "
                        "apex axis), less what the sides' statistical variances, (var_a + var_b) / 4, explain"
                        + _raw_note(lr_raw)))
        else:
            out.append(("left/right", {k: 0.0 for k in base}, "not included (a side alone could not be fitted)"))
    else:
        out.append(("left/right", {k: 0.0 for k in base}, "not included (one side measured)"))
    if sysm.edge_method is not None and model in sysm.edge_method:
        em = sysm.edge_method[model]
        out.append(("edge method", {k: abs(float(em.get(k, 0.0))) for k in base}, sysm.edge_note))
    else:
        out.append(("edge method", {k: 0.0 for k in base}, f"not included ({sysm.edge_note})"))
    return out


def _cut_term(table: ProfileTable, fit: FitResult, model: str, kw: dict[str, Any], stat: _Stat,
              variants: list[tuple[np.ndarray, dict[str, Any]]], labels: tuple[float, ...]
              ) -> tuple[dict[str, float], dict[str, float], list[float]]:
    """Largest excess change (and raw change) over refits on nested subsets ``(rows, kw)``; the labels used."""
    base = _shared_values(fit)
    df = table.data
    worst = {k: 0.0 for k in base}
    raw = {k: 0.0 for k in base}
    used = []
    for (rows, kw_j), lab in zip(variants, labels):
        sub = table if bool(np.all(rows)) else ProfileTable(df[rows].reset_index(drop=True), table.meta)
        r = _refit(sub, model, kw_j)
        if r is None:
            continue
        used.append(lab)
        sd = _change_sigma(table, fit, model, kw, stat, [(1.0, rows, kw_j, r)])
        for k, v in base.items():
            d = abs(r.params[k].value - v)
            raw[k] = max(raw[k], d)
            worst[k] = max(worst[k], excess_change(d, _nan0(sd.get(k)) ** 2))
    return worst, raw, used


def drop_outliers(table: ProfileTable, *, n_mad: float = OUTLIER_MADS, **kw: Any) -> tuple[ProfileTable, int]:
    """Remove points far from the wet fit (stray edges: a wall, a plate reflection), for both models.

    The wet model is the more flexible one, so a dry heap or a wet one fits it without
    systematic residuals; a point whose residual exceeds ``n_mad`` robust standard deviations
    (1.4826 MAD) of all residuals is dropped. One pass.

    Parameters
    ----------
    table : ProfileTable
        The profiles, shape (n rows); ``h`` and ``x`` in the table's length unit (cm, px or
        lattice units).
    n_mad : float
        Threshold in robust standard deviations of the wet fit's residuals (dimensionless).
    **kw
        Passed to :func:`pileimg.fit.fit_profiles` (``hmin``, ``grain_size``...).

    Returns
    -------
    (ProfileTable, int)
        The table without the outliers, and how many were dropped.
    """
    fit = _refit(table, "wet", kw)
    if fit is None or fit.fitted_h is None:
        return table, 0
    e = np.asarray(fit.residuals, dtype=float)
    scale = 1.4826 * float(np.median(np.abs(e - np.median(e))))
    if not scale > 0:
        return table, 0
    bad = np.abs(e) > n_mad * scale
    if not bad.any():
        return table, 0
    df = table.data
    hmin = kw.get("hmin")
    # fit_tail keeps the input order after the hmin cut: fitted point i is row used[i]
    used = np.flatnonzero(df["h"].to_numpy(float) >= hmin) if hmin is not None else np.arange(len(df))
    if used.size != e.size:
        return table, 0
    keep_rows = np.ones(len(df), dtype=bool)
    keep_rows[used[bad]] = False
    out = ProfileTable(df[keep_rows].reset_index(drop=True), table.meta)
    log.info("dropped %d outlier point(s) (> %g robust sigma from the wet fit)", int(bad.sum()), n_mad)
    return out, int(bad.sum())


def fit_with_budget(
    table: ProfileTable, *, model: str = "dry", systematics: Systematics | None = None, **kw: Any
) -> FitResult:
    """Fit a profile table and replace the covariance ci95 of the shared parameters by the total budget.

    Parameters
    ----------
    table : ProfileTable
        Profiles (length unit of the table); the ``sample`` column names the independent heaps.
    model : {"dry", "wet"}
    systematics : Systematics, optional
        The measurement chain's systematic uncertainties (default: none known; the h-window
        sensitivity is always measured).
    **kw
        Passed to :func:`pileimg.fit.fit_profiles` (``grain_size``, ``hmin``, ``eta``, ``gamma``, ...;
        ``fit_h0``, ``by`` and ``bootstrap`` are not supported here).

    Returns
    -------
    FitResult
        ``params[name].stderr`` and ``.ci95`` are the totals; ``.budget`` lists the components
        (standard uncertainties, length unit of the parameter) and the covariance-only interval.
    """
    for bad in ("fit_h0", "by", "bootstrap"):
        if kw.get(bad):
            raise InputError(f"fit_with_budget does not support {bad}")
    sysm = systematics or Systematics()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_profiles(table, model=model, **kw)
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=2)
    assert isinstance(fit, FitResult)
    stat = _statistical(table, fit, model, kw)
    syst = _systematic(table, fit, model, kw, sysm, stat)
    params = dict(fit.params)
    for k, p in fit.params.items():
        if k not in SHARED_PARAMS or p.fixed:
            continue
        s_stat = stat.sigma.get(k, math.nan)
        sizes = [s_stat] + [float(d.get(k, 0.0)) for _, d, _ in syst]
        comps: list[dict[str, Any]] = [{"name": "statistical", "stderr": s_stat, "method": stat.method, "dof": stat.dof}]
        for (name, _, note), size in zip(syst, sizes[1:]):
            comps.append({"name": name, "stderr": size, "note": note})
        s_sys2 = sum(v**2 for v in sizes[1:] if math.isfinite(v))
        total = math.sqrt(s_stat**2 + s_sys2) if math.isfinite(s_stat) else math.nan
        # Welch-Satterthwaite: only the statistical part has finite degrees of freedom.
        nu = total**4 / (s_stat**4 / stat.dof) if math.isfinite(total) and s_stat > 0 else math.inf
        q = float(stdtrit(min(nu, 1e6), 0.975))
        largest = comps[int(np.argmax([v if math.isfinite(v) else -1.0 for v in sizes]))]["name"]
        budget = {
            "components": comps, "total_stderr": total, "dof_effective": nu if math.isfinite(nu) else None,
            "quantile": q, "largest": largest,
            "covariance_stderr": p.stderr, "covariance_ci95": list(p.ci95),
        }
        params[k] = replace(p, stderr=total, ci95=(p.value - q * total, p.value + q * total), budget=budget)
    info = dict(fit.info)
    info["budget"] = {"statistical": {"method": stat.method, "dof": stat.dof, **stat.detail},
                      "systematics": sysm.to_dict()}
    return replace(fit, params=params, info=info, method=f"{fit.method}+budget")
