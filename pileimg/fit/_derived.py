"""Physical parameters from the linear coefficients, with delta-method uncertainties.

``gamma = -1/B``, ``theta = atan(gamma)``, ``l_e = -D``, ``r = l/l_e``, ``c = -C/B``,
``c' = 2 c / (gamma l eta) = 2 C / (l eta)`` and, per profile, ``h_m`` solving
``A_g + B h_m + C h_m**2 + D ln h_m = 0`` (Wright omega for the dry model; the
gradient of the implicit solution is ``-(1, h_m, h_m**2, ln h_m) / x'(h_m)``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.special import ndtri, stdtrit, wrightomega

from pileimg.fit._linear import CoefFit
from pileimg.fit.result import Param
from pileimg.models import dxdh_coef, zero_crossings_many

__all__ = ["solve_h_m", "derive_params", "quantile95"]


def quantile95(dof: int, absolute_sigma: bool) -> float:
    """Two-sided 95 % quantile: normal for known sigma, Student t with ``dof`` otherwise.

    Parameters
    ----------
    dof : int
        Degrees of freedom of the fit.
    absolute_sigma : bool
        The sigmas are known (normal quantile) rather than estimated (Student t).

    Returns
    -------
    float
        The factor ``q`` of ``ci95 = value -/+ q stderr`` (NaN for ``dof <= 0`` and estimated sigma).
    """
    # scipy.special rather than scipy.stats: the same quantiles without stats' import time.
    if absolute_sigma:
        return float(ndtri(0.975))
    return float(stdtrit(dof, 0.975)) if dof > 0 else math.nan


def solve_h_m(A: NDArray[np.float64], B: float, C: float, D: float, s_top: NDArray[np.float64]) -> NDArray[np.float64]:
    """Apex height of each profile: the root of ``x(h) = 0`` next to the profile's top point.

    Parameters
    ----------
    A : ndarray, shape (G,)
        Offsets.
    B, C, D : float
        Shared coefficients.
    s_top : ndarray, shape (G,)
        Highest fitted height of each profile (picks the root when there are several).

    Returns
    -------
    ndarray, shape (G,)
        ``h_m`` (NaN where ``x(h) = 0`` has no root).
    """
    A = np.asarray(A, dtype=float)
    if C == 0.0 and B < 0.0 and D < 0.0:
        # Unique root, Wright omega: (B/D) h + ln h = -A/D.
        return (D / B) * np.real(wrightomega(-A / D + math.log(B / D)))
    roots = zero_crossings_many(A, B, C, D)  # (G, m), NaN where an interval has no root
    out = np.full(A.shape, np.nan)
    with np.errstate(invalid="ignore", divide="ignore"):
        dist = np.abs(np.log(roots / np.asarray(s_top, dtype=float)[:, None]))
    has = np.isfinite(dist).any(axis=1)
    if has.any():
        pick = np.nanargmin(np.where(np.isfinite(dist[has]), dist[has], np.nan), axis=1)
        out[has] = roots[has, pick]
    return out


def derive_params(
    fit: CoefFit,
    *,
    wet: bool,
    groups: list[str],
    s_top: NDArray[np.float64],
    eta: float | None,
    grain_size: float,
    absolute_sigma: bool,
    gamma_fixed: float | None = None,
) -> tuple[dict[str, Param], NDArray[np.float64], list[str]]:
    """Parameters (in report order), the per-profile ``h_m`` and notes on what could not be derived.

    ``gamma_fixed`` is reported as given (not as ``-1/B`` rounded twice).

    Parameters
    ----------
    fit : CoefFit
        The coefficient fit.
    wet : bool
        The wet model (derive ``c`` and, with ``eta``, ``c_prime``).
    groups : list of str
        Profile labels, one per offset ``A_g``.
    s_top : ndarray, shape (G,)
        Highest fitted height of each profile above the origin (length unit).
    eta : float or None
        Blocking probability, for ``c_prime``.
    grain_size : float
        Grain size ``l`` (length unit), for ``r`` and ``c_prime``.
    absolute_sigma : bool
        Known sigmas (normal quantile for the ci95) or estimated ones (Student t).
    gamma_fixed : float, optional
        The fixed ``gamma``, when it was not fitted.

    Returns
    -------
    params : dict of str to Param
        ``gamma``, ``theta_deg``, ``l_e``, ``r``, [``c``, ``c_prime``,] [``h0``,] ``h_m`` or
        ``h_m[<profile>]``, with delta-method stderr and ci95.
    h_m : ndarray, shape (G,)
        Apex height of each profile (length unit; NaN where undefined).
    notes : list of str
        What could not be derived, and why.
    """
    names = fit.shared_names
    col = {n: i for i, n in enumerate(names)}
    k = len(names)
    B, C, D = fit.value("B"), fit.value("C"), fit.value("D")
    q = quantile95(fit.dof, absolute_sigma)
    notes: list[str] = []

    # Shared quantities: (name, value, {coefficient: d value / d coefficient}, fixed).
    held = "B" not in names
    gamma = -1.0 / B if B != 0.0 else math.nan
    if held and gamma_fixed is not None:
        gamma = float(gamma_fixed)
    rows: list[tuple[str, float, dict[str, float], bool]] = [
        ("gamma", gamma, {"B": 1.0 / B**2}, held),
        ("theta_deg", math.degrees(math.atan(gamma)), {"B": math.degrees(1.0) / (1.0 + gamma**2) / B**2}, held),
        ("l_e", -D, {"D": -1.0}, False),
        ("r", -grain_size / D if D != 0.0 else math.nan, {"D": grain_size / D**2 if D != 0.0 else math.nan}, False),
    ]
    if wet:
        rows.append(("c", -C / B, {"C": -1.0 / B, "B": C / B**2}, False))
        if eta is not None:
            rows.append(("c_prime", 2.0 * C / (grain_size * eta), {"C": 2.0 / (grain_size * eta)}, False))
    if "h0" in names:
        rows.append(("h0", fit.value("h0"), {"h0": 1.0}, False))
    J = np.zeros((len(rows), k))
    for i, (_, _, parts, _) in enumerate(rows):
        for nm, v in parts.items():
            if nm in col:
                J[i, col[nm]] = v
    cov_ok = fit.cov_ok
    if cov_ok and k:
        var = ((J @ fit.cov_shared) * J).sum(axis=1)
    else:
        var = np.full(len(rows), np.nan if not cov_ok else 0.0)
    params: dict[str, Param] = {}
    for (name, value, _, fixed), v in zip(rows, var.tolist()):
        if fixed:
            params[name] = Param(name, value, 0.0, (value, value), fixed=True)
        else:
            se = math.sqrt(v) if v > 0.0 else (0.0 if v == 0.0 or v < 0.0 else math.nan)
            params[name] = Param(name, value, se, (value - q * se, value + q * se))

    # h_m per profile: implicit root of A_g + B h + C h^2 + D ln h = 0; gradient -(1, h, h^2, ln h)/x'(h).
    h_m = solve_h_m(fit.A, B, C, D, s_top)
    if len(groups) == 1:
        _h_m_single(params, fit, float(h_m[0]), B, C, D, col, q, notes)
        return params, h_m, notes
    good = np.isfinite(h_m)
    if not good.all():
        notes.append("the fitted curve never reaches x = 0 for some profile: h_m undefined there")
    hm_safe = np.where(good, h_m, 1.0)
    slope = dxdh_coef(hm_safe, B, C, D)
    g_o = -1.0 / slope
    Jh = np.zeros((h_m.size, k))
    for nm, val in (("B", hm_safe), ("C", hm_safe * hm_safe), ("D", np.log(hm_safe))):
        if nm in col:
            Jh[:, col[nm]] = val * g_o
    if cov_ok:
        var_h = g_o * g_o * fit.var_o + 2.0 * g_o * (fit.cov_os * Jh).sum(axis=1)
        if k:
            var_h = var_h + ((Jh @ fit.cov_shared) * Jh).sum(axis=1)
        se_h = np.sqrt(np.maximum(var_h, 0.0))
    else:
        se_h = np.full(h_m.size, np.nan)
    single = len(groups) == 1
    for g, label in enumerate(groups):
        key = "h_m" if single else f"h_m[{label}]"
        hm = float(h_m[g])
        if not good[g]:
            params[key] = Param(key, math.nan)
            continue
        se = float(se_h[g])
        params[key] = Param(key, hm, se, (hm - q * se, hm + q * se))
    return params, h_m, notes


def _h_m_single(params: dict[str, Param], fit: CoefFit, hm: float, B: float, C: float, D: float,
                col: dict[str, int], q: float, notes: list[str]) -> None:
    """``h_m`` of a single profile with scalar arithmetic (the common case; no array overhead)."""
    if not math.isfinite(hm):
        notes.append("the fitted curve never reaches x = 0 for some profile: h_m undefined there")
        params["h_m"] = Param("h_m", math.nan)
        return
    slope = B + 2.0 * C * hm + D / hm
    g_o = -1.0 / slope
    jh = [0.0] * len(col)
    for nm, val in (("B", hm), ("C", hm * hm), ("D", math.log(hm))):
        if nm in col:
            jh[col[nm]] = val * g_o
    if fit.cov_ok:
        cs = fit.cov_shared.tolist()
        cos = fit.cov_os[0].tolist()
        var = g_o * g_o * float(fit.var_o[0])
        for i, ji in enumerate(jh):
            var += 2.0 * g_o * cos[i] * ji
            for j, jj in enumerate(jh):
                var += ji * cs[i][j] * jj
        se = math.sqrt(var) if var > 0.0 else 0.0
    else:
        se = math.nan
    params["h_m"] = Param("h_m", hm, se, (hm - q * se, hm + q * se))
