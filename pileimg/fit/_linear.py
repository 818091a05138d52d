"""Weighted linear least squares in ``x(h)`` form, with one free offset per profile.

The model ``x = A_g + B s + C s**2 + D ln s`` (``s = h - h0``) is linear in its
coefficients. The per-profile offsets ``A_g`` are removed by the *within*
transformation (subtracting each profile's weighted means, Frisch-Waugh-Lovell),
so the cost is ``O(n k**2)`` for any number of profiles. Centring and column
scaling keep the stiff cases (``l_e/h_m`` down to 1e-8, ``h`` down to 1e-6 ``h_m``)
well conditioned. :func:`within_fast` solves the scaled normal equations with two
steps of iterative refinement (a few BLAS passes, microseconds); when the scaled
Gram matrix is ill conditioned, the SVD route (:func:`within_solve`,
:func:`within_cov`, also the reference twin in the tests) takes over. The offsets
and the covariance blocks follow in closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import svd

from pileimg.errors import FitError

__all__ = ["CoefFit", "basis", "within_solve", "within_cov", "within_fast", "linear_fit", "noise_scale", "ALL_SHARED"]

#: Shared (non-offset) coefficient names, in order.
ALL_SHARED: tuple[str, ...] = ("B", "C", "D", "h0")


@dataclass
class CoefFit:
    """Coefficients of ``x = A_g + B s + C s**2 + D ln s`` with covariance blocks.

    ``cov_shared`` is the covariance of the free shared coefficients ``shared_names``;
    ``cov_os[g]`` the covariance of ``A_g`` with them and ``var_o[g]`` the variance of ``A_g``.
    Fixed coefficients (``B`` for a fixed gamma, ``C = 0`` for the dry model, ``h0 = 0``) are
    in ``fixed``. Lengths are in the unit of the fitted data (cm, px or lattice units).

    Parameters
    ----------
    A : ndarray, shape (G,)
        Offset ``A_g`` of each profile (length unit).
    shared_names : list of str
        Names of the free shared coefficients, a subset of ``B, C, D, h0`` in that order.
    shared : ndarray, shape (k,)
        Their values, in the order of ``shared_names``.
    fixed : dict of str to float
        The coefficients held fixed and their values.
    cov_shared : ndarray, shape (k, k)
        Covariance of ``shared``.
    cov_os : ndarray, shape (G, k)
        Covariance of each ``A_g`` with ``shared``.
    var_o : ndarray, shape (G,)
        Variance of each ``A_g``.
    residuals : ndarray, shape (n,)
        ``x - x_model`` at the fitted points (length unit).
    chi2 : float
        Weighted sum of squared residuals.
    dof : int
        Degrees of freedom (points minus fitted coefficients).
    cov_ok : bool
        Whether the covariance could be estimated.
    notes : list of str
        Why it could not (no degrees of freedom, singular matrix ...).
    """

    A: NDArray[np.float64]
    shared_names: list[str]
    shared: NDArray[np.float64]
    fixed: dict[str, float]
    cov_shared: NDArray[np.float64]
    cov_os: NDArray[np.float64]
    var_o: NDArray[np.float64]
    residuals: NDArray[np.float64]
    chi2: float
    dof: int
    cov_ok: bool = True
    notes: list[str] = field(default_factory=list)

    def value(self, name: str) -> float:
        """Value of a shared coefficient (free or fixed).

        Parameters
        ----------
        name : {"B", "C", "D", "h0"}
            The coefficient.

        Returns
        -------
        float
            Its value (0 for one neither fitted nor fixed).
        """
        if name in self.shared_names:
            return float(self.shared[self.shared_names.index(name)])
        return float(self.fixed.get(name, 0.0))


def basis(s: NDArray[np.float64], names: list[str]) -> NDArray[np.float64]:
    """Design columns ``s``, ``s**2``, ``ln s`` for the names ``B``, ``C``, ``D``.

    Parameters
    ----------
    s : ndarray, shape (n,)
        Heights above the origin, ``> 0`` (length unit).
    names : list of str
        Column names, each ``"B"``, ``"C"`` or ``"D"``.

    Returns
    -------
    ndarray, shape (n, len(names))
        The columns in the order of ``names``.
    """
    cols = {"B": lambda: s, "C": lambda: s * s, "D": lambda: np.log(s)}
    return np.column_stack([cols[n]() for n in names]) if names else np.empty((s.size, 0))


def _group_means(M: NDArray[np.float64], gidx: NDArray[np.intp], G: int, w: NDArray[np.float64], Wg: NDArray[np.float64]) -> NDArray[np.float64]:
    """Weighted per-group column means of ``M`` (n, k) -> (G, k)."""
    if M.shape[1] == 0:
        return np.empty((G, 0))
    return np.column_stack([np.bincount(gidx, weights=w * M[:, j], minlength=G) for j in range(M.shape[1])]) / Wg[:, None]


def _rank_tol(Z: NDArray[np.float64], sv: NDArray[np.float64]) -> float:
    return float(sv[0]) * max(Z.shape) * np.finfo(float).eps if sv.size else 0.0


def within_solve(
    X: NDArray[np.float64], y: NDArray[np.float64], gidx: NDArray[np.intp], G: int, w: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Solve ``y ~ A_g + X beta`` in weighted least squares.

    Parameters
    ----------
    X : ndarray, shape (n, k)
        Shared columns.
    y : ndarray, shape (n,)
        Response (``x``, length unit).
    gidx : ndarray of int, shape (n,)
        Profile index ``0..G-1`` of each point.
    G : int
        Number of profiles.
    w : ndarray, shape (n,)
        Weights ``1/sigma**2``.

    Returns
    -------
    beta : ndarray, shape (k,)
        Shared coefficients.
    A : ndarray, shape (G,)
        Offset of each profile.
    residuals : ndarray, shape (n,)
        ``y - A_g - X beta``.

    Raises
    ------
    FitError
        The shared coefficients are not identifiable (rank-deficient design).
    """
    # numpy's stubs type bincount as integer even with float weights
    Wg = cast("NDArray[np.float64]", np.bincount(gidx, weights=w, minlength=G))
    mX = _group_means(X, gidx, G, w, Wg)
    my = np.bincount(gidx, weights=w * y, minlength=G) / Wg
    k = X.shape[1]
    if k:
        sw = np.sqrt(w)
        Z = (X - mX[gidx]) * sw[:, None]
        yt = (y - my[gidx]) * sw
        scale = np.sqrt(np.einsum("ij,ij->j", Z, Z))
        if np.any(scale == 0.0):
            raise FitError("the design is degenerate: a model term is constant within every profile")
        Z /= scale
        U, sv, Vt = svd(Z, full_matrices=False, check_finite=False)
        if sv[-1] <= _rank_tol(Z, sv):
            raise FitError("the model terms are linearly dependent on these heights: parameters not identifiable")
        beta = (Vt.T @ ((U.T @ yt) / sv)) / scale
        # One step of iterative refinement: recovers digits the SVD loses on stiff designs.
        r = yt - Z @ (beta * scale)
        beta += (Vt.T @ ((U.T @ r) / sv)) / scale
        A = my - mX @ beta
        resid = y - A[gidx] - X @ beta
    else:
        beta = np.empty(0)
        A = my
        resid = y - A[gidx]
    return beta, A, resid


def within_cov(
    X: NDArray[np.float64], gidx: NDArray[np.intp], G: int, w: NDArray[np.float64], s2: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool]:
    """Covariance blocks of ``(A_g, beta)`` for ``y ~ A_g + X beta`` with weights ``w``, scaled by ``s2``.

    Parameters
    ----------
    X : ndarray, shape (n, k)
        Shared columns.
    gidx : ndarray of int, shape (n,)
        Profile index ``0..G-1`` of each point.
    G : int
        Number of profiles.
    w : ndarray, shape (n,)
        Weights ``1/sigma**2``.
    s2 : float
        Covariance scale (:func:`noise_scale`).

    Returns
    -------
    cov_shared : ndarray, shape (k, k)
        Covariance of ``beta`` (NaN when singular).
    cov_os : ndarray, shape (G, k)
        Covariance of each ``A_g`` with ``beta``.
    var_o : ndarray, shape (G,)
        Variance of each ``A_g``.
    ok : bool
        Whether the matrix was well conditioned enough to invert.
    """
    # numpy's stubs type bincount as integer even with float weights
    Wg = cast("NDArray[np.float64]", np.bincount(gidx, weights=w, minlength=G))
    mX = _group_means(X, gidx, G, w, Wg)
    k = X.shape[1]
    ok = True
    if k:
        Z = (X - mX[gidx]) * np.sqrt(w)[:, None]
        scale = np.sqrt(np.einsum("ij,ij->j", Z, Z))
        if np.any(scale == 0.0):
            return np.full((k, k), np.nan), np.full((G, k), np.nan), np.full(G, np.nan), False
        Z = Z / scale
        _, sv, Vt = svd(Z, full_matrices=False, check_finite=False)
        if sv[-1] <= _rank_tol(Z, sv):
            ok = False
            cs = np.full((k, k), np.nan)
        else:
            cs = ((Vt.T / sv**2) @ Vt) / np.outer(scale, scale) * s2
    else:
        cs = np.empty((0, 0))
    cos = -mX @ cs
    var_o = s2 / Wg + np.einsum("gi,ij,gj->g", mX, cs, mX)
    return cs, cos, var_o, ok


def within_fast(
    Xt: NDArray[np.float64],
    y: NDArray[np.float64],
    gidx: NDArray[np.intp] | None,
    G: int,
    w: NDArray[np.float64] | None,
    *,
    overwrite: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]] | None:
    """Fast twin of :func:`within_solve` / :func:`within_cov`: semi-normal equations with refinement.

    The centred, column-scaled Gram matrix (``k x k``) is inverted in closed form; two steps
    of iterative refinement on the exact residual make the solution as accurate as the SVD
    route while the scaled Gram matrix is well conditioned (1-norm condition < 1e10, i.e.
    ``cond(Z) < 1e5``). Otherwise it returns ``None`` and the caller uses the SVD. Everything
    is a handful of BLAS-1 passes over the data (the work is ``O(n k**2)``).

    Parameters
    ----------
    Xt : ndarray, shape (k, n)
        Shared columns, one per row (rows are contiguous: fast sums and dot products).
    y : ndarray, shape (n,)
        Response (``x``, length unit).
    gidx : ndarray of int, shape (n,), or None
        Profile index of each point (``None``: one profile).
    G : int
        Number of profiles.
    w : ndarray, shape (n,), or None
        Weights; ``None`` means all equal to 1 (the caller scales the covariance).
    overwrite : bool
        Centre ``Xt`` in place (saves a ``(k, n)`` array; ``Xt`` is changed even when ``None`` is returned).

    Returns
    -------
    tuple or None
        ``beta (k,)``, ``A (G,)``, ``residuals (n,)``, ``(Z^T W Z)^-1 (k, k)``, the weighted
        profile means of the columns ``(G, k)`` and the profile weights ``(G,)``.

    Raises
    ------
    FitError
        A column is constant within every profile.
    """
    n = y.size
    k = Xt.shape[0]
    if G == 1:
        if w is None:
            Wg = np.array([float(n)])
            mX = np.add.reduce(Xt, axis=1) / n
            my = float(np.add.reduce(y)) / n
        else:
            W = float(w.sum())
            Wg = np.array([W])
            mX = (Xt @ w) / W
            my = float(w @ y) / W
        if overwrite:
            Xt -= mX[:, None]
            Zt = Xt
        else:
            Zt = Xt - mX[:, None]
        yc = y - my
        mX = mX[None, :]
        myv = np.array([my])
    else:
        assert gidx is not None  # the caller passes None only for one profile
        # row by row and in place: a few (n,) temporaries instead of (k, n) ones (10^7 points fit in 1 GB)
        if w is None:
            Wg = np.bincount(gidx, minlength=G).astype(float)
            mX = np.stack([np.bincount(gidx, weights=row, minlength=G) for row in Xt], axis=1) / Wg[:, None]
            myv = np.bincount(gidx, weights=y, minlength=G) / Wg
        else:
            Wg = np.bincount(gidx, weights=w, minlength=G)
            mX = np.stack([np.bincount(gidx, weights=w * row, minlength=G) for row in Xt], axis=1) / Wg[:, None]
            myv = np.bincount(gidx, weights=w * y, minlength=G) / Wg
        Zt = Xt if overwrite else np.empty_like(Xt)  # overwrite: centre Xt itself (the caller rebuilds it if needed)
        row = np.empty(n)
        for i in range(k):
            np.take(mX[:, i], gidx, out=row)
            np.subtract(Xt[i], row, out=Zt[i])
        del row
        yc = myv[gidx]
        np.subtract(y, yc, out=yc)
    if w is None:
        Zw, yw = Zt, yc
    else:
        sw = np.sqrt(w)
        Zw, yw = Zt * sw, yc * sw
    if k <= 3:  # a few dot products beat a (k, n) x (n, k) matmul here
        gram = np.empty((k, k))
        for i in range(k):
            for j in range(i + 1):
                gram[i, j] = gram[j, i] = Zw[i] @ Zw[j]
    else:
        gram = Zw @ Zw.T
    d = np.sqrt(gram.diagonal())
    if (d == 0.0).any():
        raise FitError("the design is degenerate: a model term is constant within every profile")
    dd = d[:, None] * d[None, :]
    gs = gram / dd
    gsi = _inv_small(gs)
    if gsi is None or not np.add.reduce(np.abs(gs), axis=0).max() * np.add.reduce(np.abs(gsi), axis=0).max() < 1e10:
        return None
    ginv = gsi / dd
    beta = ginv @ (Zw @ yw)
    # The normal equations lose accuracy (cond**2, and small terms drown in large ones):
    # two refinement steps on the exact residual recover it.
    for _ in range(2):
        r = beta @ Zw
        np.subtract(yw, r, out=r)  # in place: one (n,) temporary
        beta = beta + ginv @ (Zw @ r)
        del r
    resid = beta @ Zt
    np.subtract(yc, resid, out=resid)
    A = myv - mX @ beta
    return beta, A, resid, ginv, mX, Wg


def _inv_small(a: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Inverse of a small symmetric matrix (closed form for 1x1..3x3: no LAPACK call overhead)."""
    k = a.shape[0]
    if k == 1:
        return None if a[0, 0] == 0.0 else 1.0 / a
    if k == 2:
        (p, q), (_, r) = a.tolist()
        det = p * r - q * q
        return None if not det > 0.0 else np.array([[r, -q], [-q, p]]) / det
    if k == 3:
        (a00, a01, a02), (_, a11, a12), (_, _, a22) = a.tolist()
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        if not det > 0.0:
            return None
        c11 = a00 * a22 - a02 * a02
        c12 = a01 * a02 - a00 * a12
        c22 = a00 * a11 - a01 * a01
        return np.array([[c00, c01, c02], [c01, c11, c12], [c02, c12, c22]]) / det
    try:
        return cast("NDArray[np.float64]", np.linalg.inv(a))
    except np.linalg.LinAlgError:
        return None


def linear_fit(
    s: NDArray[np.float64],
    x: NDArray[np.float64],
    gidx: NDArray[np.intp],
    G: int,
    w: NDArray[np.float64] | None,
    *,
    wet: bool,
    B_fixed: float | None,
    absolute_sigma: bool,
    w_const: float | None = None,
) -> CoefFit:
    """Weighted linear fit of ``x = A_g + B s + [C s**2] + D ln s`` (``s > 0``).

    Parameters
    ----------
    s : ndarray, shape (n,)
        Heights above the origin (``h - h0``), > 0 (length unit).
    x : ndarray, shape (n,)
        Distances from the apex axis (length unit).
    gidx : ndarray of int, shape (n,)
        Profile index ``0..G-1`` of each point.
    G : int
        Number of profiles.
    w : ndarray, shape (n,), or None
        Weights ``1/sigma**2``; may be ``None`` when ``w_const`` is given.
    wet : bool
        Include the ``s**2`` term.
    B_fixed : float or None
        ``B = -1/gamma`` held fixed, or ``None`` to fit it.
    absolute_sigma : bool
        Take the weights as absolute; otherwise scale the covariance by ``chi2/dof``.
    w_const : float, optional
        All weights equal this value (lets the kernel skip the weighting).

    Returns
    -------
    CoefFit
        Coefficients, covariance blocks and residuals.

    Notes
    -----
    :func:`within_fast` solves the normal equations with refinement; if the scaled Gram
    matrix is ill conditioned the SVD route (:func:`within_solve`, :func:`within_cov`) takes over.
    """
    names = [n for n in ("B", "C", "D") if (n != "B" or B_fixed is None) and (n != "C" or wet)]
    fixed: dict[str, float] = {"h0": 0.0}
    if B_fixed is not None:
        fixed["B"] = float(B_fixed)
    if not wet:
        fixed["C"] = 0.0
    y = x - B_fixed * s if B_fixed is not None else x

    def design() -> NDArray[np.float64]:
        Xt = np.empty((len(names), s.size))
        for i, nm in enumerate(names):
            if nm == "B":
                Xt[i] = s
            elif nm == "C":
                np.multiply(s, s, out=Xt[i])
            else:
                np.log(s, out=Xt[i])
        return Xt

    weighted = w_const is None
    # overwrite: the design is centred in place (10^7 points keep one (k, n) array, not two)
    fast = within_fast(design(), y, gidx if G > 1 else None, G, w if weighted else None, overwrite=True)
    dof = s.size - G - len(names)
    notes: list[str] = []
    if fast is not None:
        beta, A, resid, ginv, mX, Wg = fast
        if not weighted:
            assert w_const is not None
            ginv = ginv / w_const
            Wg = Wg * w_const
            chi2 = float(w_const * (resid @ resid))
        else:
            assert w is not None  # weighted: w_const is None, so the caller gave the weights
            chi2 = float(w @ (resid * resid))
        s2 = noise_scale(chi2, dof, absolute_sigma, s.size, G + len(names), notes)
        cs = ginv * s2
        cos = -mX @ cs
        var_o = s2 / Wg - np.add.reduce(cos * mX, axis=1)
        ok = True
    else:
        if w is None:
            w = np.full(s.size, w_const)
        X = design().T
        beta, A, resid = within_solve(X, y, gidx, G, w)
        chi2 = float(np.sum(w * resid * resid))
        s2 = noise_scale(chi2, dof, absolute_sigma, s.size, G + len(names), notes)
        cs, cos, var_o, ok = within_cov(X, gidx, G, w, s2)
        if not ok:
            notes.append("singular covariance: uncertainties not estimated")
    return CoefFit(A, names, beta, fixed, cs, cos, var_o, resid, chi2, dof, cov_ok=ok and math.isfinite(s2), notes=notes)


def noise_scale(chi2: float, dof: int, absolute_sigma: bool, n: int, p: int, notes: list[str]) -> float:
    """Covariance scale: 1 for absolute sigma, else chi2/dof (NaN, with a note, when dof <= 0).

    Parameters
    ----------
    chi2 : float
        Weighted sum of squared residuals.
    dof : int
        Degrees of freedom.
    absolute_sigma : bool
        The weights are absolute (``1/sigma**2`` with a known sigma).
    n, p : int
        Number of points and of fitted coefficients (for the note).
    notes : list of str
        Appended to (in place) when the scale cannot be estimated.

    Returns
    -------
    float
        The factor applied to the unscaled covariance.
    """
    if absolute_sigma:
        return 1.0
    if dof > 0:
        return chi2 / dof
    notes.append(f"no degrees of freedom ({n} points, {p} parameters): uncertainties not estimated")
    return math.nan
