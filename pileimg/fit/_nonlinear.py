"""The fits that are not plain linear least squares.

- :func:`fit_h0_varpro`: a free origin ``h0`` of the heights, by variable projection
  (``minimize_scalar`` over ``h0`` with the linear solve inside, then Gauss-Newton
  polishing with Kaufman's projected Jacobian).
- :func:`fit_odr`: orthogonal distance regression (errors in ``h`` and ``x``), the point
  corrections ``delta_i`` as unknowns beside the coefficients, by Levenberg-Marquardt with
  the ``delta`` block eliminated (``scipy.odr`` is deprecated since SciPy 1.17 and warns on
  import, so it is not used).
- :func:`fit_nls`: nonlinear least squares of ``h`` against the stable inverse ``h(x)``.

All return a :class:`~pileimg.fit._linear.CoefFit` in the coefficients of
``x = A_g + B s + C s**2 + D ln s``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import svd
from scipy.optimize import least_squares, minimize_scalar

from pileimg.errors import FitError
from pileimg.fit._linear import CoefFit, basis, noise_scale, within_cov, within_solve
from pileimg.models import dxdh_coef, h_of_x_coef, turning_points_coef, x_of_h_coef

__all__ = ["fit_h0_varpro", "fit_odr", "fit_nls"]


def _names(wet: bool, B_fixed: float | None) -> list[str]:
    return [n for n in ("B", "C", "D") if (n != "B" or B_fixed is None) and (n != "C" or wet)]


def fit_h0_varpro(
    h: NDArray[np.float64],
    x: NDArray[np.float64],
    gidx: NDArray[np.intp],
    G: int,
    w: NDArray[np.float64],
    *,
    wet: bool,
    B_fixed: float | None,
    absolute_sigma: bool,
) -> CoefFit:
    """Fit ``x = A_g + B (h-h0) + [C (h-h0)**2] + D ln(h-h0)`` with ``h0`` free (``h0 < min h``).

    The search runs over ``t = ln(min h - h0)`` (scale free, keeps ``h - h0 > 0``): a coarse
    grid, bounded Brent, then Gauss-Newton steps on ``h0`` with the linear coefficients
    projected out.

    Parameters
    ----------
    h : ndarray, shape (n,)
        Heights above the base (length unit).
    x : ndarray, shape (n,)
        Distances from the apex axis (length unit).
    gidx : ndarray of int, shape (n,)
        Profile index ``0..G-1`` of each point.
    G : int
        Number of profiles (one offset ``A_g`` each).
    w : ndarray, shape (n,)
        Weights ``1/sigma**2`` of ``x``.
    wet : bool
        Include the ``(h - h0)**2`` term (eq. (6)).
    B_fixed : float or None
        ``B = -1/gamma`` held fixed, or ``None`` to fit it.
    absolute_sigma : bool
        Take the weights as absolute; otherwise scale the covariance by ``chi2/dof``.

    Returns
    -------
    CoefFit
        Coefficients of ``x = A_g + B s + C s**2 + D ln s`` with their covariance blocks.
    """
    names = _names(wet, B_fixed)
    hlo = float(h.min())
    span = float(np.ptp(h))
    scale = max(span, abs(hlo))

    def solve(h0: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        s = h - h0
        y = x - (B_fixed * s if B_fixed is not None else 0.0)
        return within_solve(basis(s, names), y, gidx, G, w)

    def chi2_t(t: float) -> float:
        try:
            _, _, r = solve(hlo - math.exp(t))
        except FitError:
            return math.inf
        return float(np.sum(w * r * r))

    t_lo, t_hi = math.log(1e-10 * scale), math.log(1e3 * scale)
    grid = np.linspace(t_lo, t_hi, 48)
    vals = np.array([chi2_t(t) for t in grid])
    if not np.any(np.isfinite(vals)):
        raise FitError("fit_h0: no origin h0 gives an identifiable fit")
    i = int(np.nanargmin(vals))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    opt = minimize_scalar(chi2_t, bounds=(a, b), method="bounded", options={"xatol": 1e-12})
    t_best = float(opt.x) if opt.fun <= vals[i] else float(grid[i])
    h0 = hlo - math.exp(t_best)
    beta, A, r = solve(h0)
    chi2 = float(np.sum(w * r * r))
    for _ in range(30):
        coef = dict(zip(names, beta))
        Bv = B_fixed if B_fixed is not None else coef["B"]
        s = h - h0
        dr = dxdh_coef(s, Bv, coef.get("C", 0.0), coef["D"])  # d(residual)/d(h0)
        X = basis(s, names)
        _, _, dr_perp = within_solve(X, dr, gidx, G, w)  # Kaufman: project out the linear part
        den = float(np.sum(w * dr_perp * dr_perp))
        if den <= 0.0 or not math.isfinite(den):
            break
        step = -float(np.sum(w * dr_perp * r)) / den
        cand = h0 + step
        if not cand < hlo:
            cand = 0.5 * (h0 + hlo)
        try:
            beta_c, A_c, r_c = solve(cand)
        except FitError:
            break
        chi2_c = float(np.sum(w * r_c * r_c))
        if not chi2_c <= chi2:
            break
        done = abs(cand - h0) <= 4 * np.finfo(float).eps * max(abs(h0), scale)
        h0, beta, A, r, chi2 = cand, beta_c, A_c, r_c, chi2_c
        if done:
            break
    # Covariance with the h0 column d(model)/d(h0) = -dx/ds.
    coef = dict(zip(names, beta))
    Bv = B_fixed if B_fixed is not None else coef["B"]
    s = h - h0
    X_aug = np.column_stack([basis(s, names), -dxdh_coef(s, Bv, coef.get("C", 0.0), coef["D"])])
    dof = h.size - G - len(names) - 1
    notes: list[str] = []
    s2 = noise_scale(chi2, dof, absolute_sigma, h.size, G + len(names) + 1, notes)
    cs, cos, var_o, ok = within_cov(X_aug, gidx, G, w, s2)
    if not ok:
        notes.append("singular covariance (h0 not separable from the other parameters): uncertainties not estimated")
    fixed: dict[str, float] = {}
    if B_fixed is not None:
        fixed["B"] = float(B_fixed)
    if not wet:
        fixed["C"] = 0.0
    return CoefFit(
        A, names + ["h0"], np.append(beta, h0), fixed, cs, cos, var_o, r, chi2, dof,
        cov_ok=ok and math.isfinite(s2), notes=notes,
    )


def _split_cov(cov: NDArray[np.float64], G: int) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    return cov[G:, G:], cov[:G, G:], np.diag(cov)[:G].copy()


def _inv_scaled(M: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool]:
    """Inverse of a symmetric positive semi-definite matrix via scaling and SVD."""
    d = np.sqrt(np.abs(np.diag(M)))
    if np.any(d == 0.0):
        return np.full_like(M, np.nan), False
    Ms = M / np.outer(d, d)
    U, sv, Vt = svd(Ms, check_finite=False)
    if sv[-1] <= sv[0] * M.shape[0] * np.finfo(float).eps * 10:
        return np.full_like(M, np.nan), False
    return ((Vt.T / sv) @ U.T) / np.outer(d, d), True


def _finish(
    theta: NDArray[np.float64], names: list[str], fixed: dict[str, float], G: int, cov_unscaled: NDArray[np.float64],
    ok: bool, resid_x: NDArray[np.float64], chi2: float, n: int, absolute_sigma: bool,
) -> CoefFit:
    dof = n - theta.size
    notes: list[str] = []
    s2 = noise_scale(chi2, dof, absolute_sigma, n, theta.size, notes)
    if not ok:
        notes.append("singular covariance: uncertainties not estimated")
    cs, cos, var_o = _split_cov(cov_unscaled * s2, G)
    return CoefFit(theta[:G].copy(), names, theta[G:].copy(), fixed, cs, cos, var_o, resid_x, chi2, dof,
                   cov_ok=ok and math.isfinite(s2), notes=notes)


def _coefs(theta: NDArray[np.float64], names: list[str], fixed: dict[str, float], G: int) -> tuple[NDArray[np.float64], float, float, float]:
    vals = dict(fixed)
    vals.update(zip(names, theta[G:]))
    return theta[:G], vals.get("B", 0.0), vals.get("C", 0.0), vals.get("D", 0.0)


def fit_odr(
    h: NDArray[np.float64],
    x: NDArray[np.float64],
    gidx: NDArray[np.intp],
    G: int,
    sigma_x: NDArray[np.float64],
    sigma_h: NDArray[np.float64],
    *,
    start: CoefFit,
    absolute_sigma: bool,
    max_iter: int = 200,
) -> CoefFit:
    """Orthogonal distance fit: minimise ``sum((x - m(h+d))**2/sigma_x**2 + d**2/sigma_h**2)``.

    Levenberg-Marquardt on the coefficients and the point corrections ``d`` together, with
    the diagonal ``d`` block eliminated in closed form at every step (the structure ODRPACK
    uses: a ``p x p`` solve per iteration, ``O(n p**2)``). The covariance of the coefficients
    is the coefficient block of ``(J^T J)^-1`` (the same Schur complement), scaled by
    ``chi2/(n - p)`` unless the sigmas are absolute, as in ODRPACK.

    Parameters
    ----------
    h : ndarray, shape (n,)
        Heights above the base (length unit).
    x : ndarray, shape (n,)
        Distances from the apex axis (length unit).
    gidx : ndarray of int, shape (n,)
        Profile index ``0..G-1`` of each point.
    G : int
        Number of profiles (one offset ``A_g`` each).
    sigma_x, sigma_h : ndarray, shape (n,)
        Uncertainties of ``x`` and ``h`` (length unit).
    start : CoefFit
        Starting point (the linear fit); its fixed coefficients stay fixed.
    absolute_sigma : bool
        Take the sigmas as absolute; otherwise scale the covariance by ``chi2/(n - p)``.
    max_iter : int
        Most Levenberg-Marquardt iterations.

    Returns
    -------
    CoefFit
        Coefficients of ``x = A_g + B s + C s**2 + D ln s`` with their covariance blocks.
    """
    names, fixed = list(start.shared_names), {k: v for k, v in start.fixed.items() if k != "h0"}
    n = h.size
    theta = np.concatenate([start.A, start.shared])
    d = np.zeros(n)
    wx, wh = 1.0 / sigma_x, 1.0 / sigma_h
    onehot = np.eye(G)[gidx]

    def resid(th: NDArray[np.float64], dd: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        A, B, C, D = _coefs(th, names, fixed, G)
        return (x - x_of_h_coef(h + dd, 0.0, B, C, D) - A[gidx]) * wx, dd * wh

    def pieces(th: NDArray[np.float64], dd: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        _, B, C, D = _coefs(th, names, fixed, G)
        s = h + dd
        Jt = np.column_stack([onehot, basis(s, names)]) * (-wx)[:, None]  # d r1 / d theta
        jd = -dxdh_coef(s, B, C, D) * wx  # d r1_i / d d_i
        return Jt, jd

    r1, r2 = resid(theta, d)
    cost = float(r1 @ r1 + r2 @ r2)
    lam = 1e-4
    for _ in range(max_iter):
        if cost == 0.0:
            break
        Jt, jd = pieces(theta, d)
        g_t = Jt.T @ r1
        g_d = jd * r1 + wh * r2
        Htt = Jt.T @ Jt
        Hd = jd * jd + wh * wh
        V = Jt * jd[:, None]
        improved = False
        while lam < 1e16:
            Hd_l = Hd * (1.0 + lam)
            S = Htt + lam * np.diag(np.diag(Htt)) - (V / Hd_l[:, None]).T @ V
            rhs = -g_t + V.T @ (g_d / Hd_l)
            step_t, ok = _solve_spd(S, rhs)
            if ok:
                step_d = -(g_d + V @ step_t) / Hd_l
                th_new, d_new = theta + step_t, d + step_d
                if np.all(h + d_new > 0.0):
                    r1n, r2n = resid(th_new, d_new)
                    cost_new = float(r1n @ r1n + r2n @ r2n)
                    if cost_new <= cost:
                        improved = True
                        break
            lam *= 10.0
        if not improved:
            break
        gain = cost - cost_new
        theta, d, r1, r2, cost = th_new, d_new, r1n, r2n, cost_new
        lam = max(lam / 10.0, 1e-12)
        if gain <= 1e-15 * cost:
            break
    A, B, C, D = _coefs(theta, names, fixed, G)
    Jt, jd = pieces(theta, d)
    dd = jd * jd + wh * wh
    v = Jt * jd[:, None]
    S = Jt.T @ Jt - (v / dd[:, None]).T @ v
    cov, ok = _inv_scaled(S)
    resid_x = x - x_of_h_coef(h, 0.0, B, C, D) - A[gidx]
    return _finish(theta, names, fixed, G, cov, ok, resid_x, cost, n, absolute_sigma)


def _solve_spd(S: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[NDArray[np.float64], bool]:
    """Solve ``S x = b`` for symmetric positive definite ``S``, with diagonal scaling."""
    dg = np.sqrt(np.abs(np.diag(S)))
    if np.any(dg == 0.0) or not np.all(np.isfinite(S)):
        return np.zeros_like(b), False
    try:
        z = np.linalg.solve(S / np.outer(dg, dg), b / dg)
    except np.linalg.LinAlgError:
        return np.zeros_like(b), False
    return z / dg, bool(np.all(np.isfinite(z)))


def fit_nls(
    h: NDArray[np.float64],
    x: NDArray[np.float64],
    gidx: NDArray[np.intp],
    G: int,
    *,
    sigma_h: NDArray[np.float64] | None,
    sigma_x: NDArray[np.float64] | None,
    start: CoefFit,
    absolute_sigma: bool,
) -> CoefFit:
    """Nonlinear least squares in ``h(x)`` space: minimise ``sum(((h - h_model(x))/sigma_h)**2)``.

    ``h_model`` is the stable inverse :func:`pileimg.models.h_of_x_coef`. Without ``sigma_h``
    but with ``sigma_x``, ``sigma_h = sigma_x |dh/dx|`` at the starting (linear) fit.

    Parameters
    ----------
    h : ndarray, shape (n,)
        Heights above the base (length unit).
    x : ndarray, shape (n,)
        Distances from the apex axis (length unit).
    gidx : ndarray of int, shape (n,)
        Profile index ``0..G-1`` of each point.
    G : int
        Number of profiles (one offset ``A_g`` each).
    sigma_h : ndarray, shape (n,), or None
        Uncertainty of ``h`` (length unit).
    sigma_x : ndarray, shape (n,), or None
        Uncertainty of ``x``, used when ``sigma_h`` is not given (length unit).
    start : CoefFit
        Starting point (the linear fit); its fixed coefficients stay fixed.
    absolute_sigma : bool
        Take the sigmas as absolute; otherwise scale the covariance by ``chi2/dof``.

    Returns
    -------
    CoefFit
        Coefficients of ``x = A_g + B s + C s**2 + D ln s`` with their covariance blocks.
    """
    names, fixed = list(start.shared_names), {k: v for k, v in start.fixed.items() if k != "h0"}
    n = h.size
    p = G + len(names)
    _, B0, C0, D0 = _coefs(np.concatenate([start.A, start.shared]), names, fixed, G)
    if not (B0 < 0.0 and D0 < 0.0):
        raise FitError("method='nls' needs a tail with gamma > 0 and l_e > 0; the linear fit gives otherwise")
    if sigma_h is not None:
        wh = 1.0 / sigma_h
    elif sigma_x is not None:
        wh = np.abs(dxdh_coef(h, B0, C0, D0)) / sigma_x
    else:
        wh = np.ones(n)
    members = [np.flatnonzero(gidx == g) for g in range(G)]

    def model_h(th: NDArray[np.float64]) -> NDArray[np.float64]:
        A, B, C, D = _coefs(th, names, fixed, G)
        out = np.empty(n)
        turns = turning_points_coef(B, C, D)
        for g, idx in enumerate(members):
            xg = x[idx]
            if turns.size:  # beyond the overhang the branch ends: clip (residual stays finite)
                xg = np.maximum(xg, x_of_h_coef(turns[0], A[g], B, C, D))
            out[idx] = h_of_x_coef(xg, float(A[g]), B, C, D)
        return out

    def fun(th: NDArray[np.float64]) -> NDArray[np.float64]:
        return (h - model_h(th)) * wh

    def jac(th: NDArray[np.float64]) -> NDArray[np.float64]:
        _, B, C, D = _coefs(th, names, fixed, G)
        hm = model_h(th)
        slope = dxdh_coef(hm, B, C, D)
        with np.errstate(divide="ignore", invalid="ignore"):
            fac = np.where(slope != 0.0, wh / slope, 0.0)  # d(resid)/d(theta) = basis / x'(h)
        return np.column_stack([np.eye(G)[gidx], basis(hm, names)]) * fac[:, None]

    lb = np.full(p, -np.inf)
    ub = np.full(p, np.inf)
    for j, nm in enumerate(names):
        if nm in ("B", "D"):
            ub[G + j] = -np.finfo(float).tiny  # gamma > 0, l_e > 0 keep h(x) defined
    theta0 = np.concatenate([start.A, start.shared])
    sol = least_squares(fun, theta0, jac=jac, bounds=(lb, ub), method="trf", x_scale="jac",
                        ftol=1e-12, xtol=1e-12, gtol=1e-12, max_nfev=200)
    J = sol.jac
    cov, ok = _inv_scaled(J.T @ J)
    A, B, C, D = _coefs(sol.x, names, fixed, G)
    resid_x = x - x_of_h_coef(h, 0.0, B, C, D) - A[gidx]
    return _finish(sol.x, names, fixed, G, cov, ok, resid_x, float(2.0 * sol.cost), n, absolute_sigma)
