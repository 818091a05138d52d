"""Numerics of the budget's statistical parts, linear in the number of points and profiles.

The tail model ``x = A_g + B s + C s**2 + D ln s`` has one offset per profile. Its hat matrix is
``H = P + Y Y'``: ``P`` projects onto the profiles' means (``1/n_g`` on the points of profile
``g``) and ``Y = Zs L`` is the within-profile design of the shared coefficients (``L L' =
(Zs' Zs)^-1``). A cluster of the h-block sandwich holds the points of every profile of a heap
in one block of height, so its block ``H_cc`` has one rank per profile plus the shared
coefficients: dense algebra on it costs the cube of the number of frames. Here

* :func:`cr2_residuals` applies the bias reduction ``(I - H_cc)^(-1/2)`` through the integral
  ``(I - H)^(-1/2) = (2/pi) int_0^(pi/2) (I - cos^2(t) H)^(-1) dt`` (the midpoint rule converges
  geometrically: the integrand is periodic and analytic), each resolvent by the Sherman-Morrison-
  Woodbury identity on ``P`` (block-diagonal per profile) plus the rank-k ``Y``; every node costs
  sums over (cluster, profile) pairs only, so the whole is ``O(n k^2)``;
* :func:`shifted_change_cov` gets the covariance of a refit's change from the residuals shifted
  along the profiles by every shift at once, as circular cross-correlations (FFT), ``O(n log n)``;
* :func:`corr_length` gets the residuals' autocorrelation from FFTs of all profiles together.

Each has a plain reference twin (``*_dense`` / ``*_reference``), the direct algorithm, that the
tests compare it with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import fft as _fft

from pileimg.fit._linear import basis

__all__ = ["WithinDesign", "within_design", "cr2_residuals", "cr2_residuals_dense", "shifted_change_cov",
           "shifted_change_cov_dense", "profile_ranks", "Ranks", "corr_length", "corr_length_reference", "LEVERAGE_CAP",
           "CR2_TOL"]

#: Eigenvalues of ``H_cc`` are capped here (a profile entirely inside one cluster has leverage 1 on
#: its mean, where its residuals sum to zero).
LEVERAGE_CAP = 1.0 - 1e-6
#: Target relative error of the quadrature of ``(I - H_cc)^(-1/2)``.
CR2_TOL = 1e-13


@dataclass(frozen=True)
class WithinDesign:
    """Within-profile (offset-free) design of the shared coefficients.

    Attributes
    ----------
    Zs : ndarray, shape (n, k)
        Design columns less their profile means, scaled to unit norm.
    scale : ndarray, shape (k,)
        The column norms removed.
    bread : ndarray, shape (k, k)
        ``(Zs' Zs)^-1``.
    counts : ndarray, shape (G,)
        Points per profile (at least 1, as float).
    """

    Zs: NDArray[np.float64]
    scale: NDArray[np.float64]
    bread: NDArray[np.float64]
    counts: NDArray[np.float64]

    @property
    def weights(self) -> NDArray[np.float64]:
        """``W`` (n, k): the change of the shared coefficients is ``W' e`` for a change ``e`` of ``x``."""
        W = self.Zs @ self.bread
        W /= self.scale
        return W


def within_design(s: NDArray[np.float64], g: NDArray[np.intp], G: int, names: list[str]) -> WithinDesign:
    """The within-profile design of the shared coefficients *names* at heights *s*.

    Parameters
    ----------
    s : ndarray, shape (n,)
        Heights above the fitted origin (length unit).
    g : ndarray of int, shape (n,)
        Profile index of each point, ``0 <= g < G``.
    G : int
        Number of profiles.
    names : list of str
        Shared coefficients (``B``, ``C``, ``D``).

    Returns
    -------
    WithinDesign
    """
    Z = basis(s, names)
    cnt = np.bincount(g, minlength=G).astype(float)
    safe = np.maximum(cnt, 1.0)
    for j in range(Z.shape[1]):  # column by column, in place: no second (n, k) array
        Z[:, j] -= (np.bincount(g, weights=Z[:, j], minlength=G) / safe)[g]
    scale = np.sqrt(np.einsum("ij,ij->j", Z, Z))
    Z /= scale
    return WithinDesign(Z, np.asarray(scale, dtype=float), np.asarray(np.linalg.inv(Z.T @ Z), dtype=float), safe)


def _segment_sums(index: NDArray[np.intp], values: NDArray[np.float64], size: int) -> NDArray[np.float64]:
    """Column-wise ``bincount``: sums of the rows of *values* (n, k) by *index*, shape (size, k)."""
    return np.column_stack([np.bincount(index, weights=values[:, j], minlength=size) for j in range(values.shape[1])])


def cr2_residuals(design: WithinDesign, e: NDArray[np.float64], g: NDArray[np.intp], cluster: NDArray[np.intp], *,
                  tol: float = CR2_TOL) -> NDArray[np.float64]:
    """Bias-reduced (CR2, Bell & McCaffrey) residuals ``(I - H_cc)^(-1/2) e_c`` of every cluster.

    The fit pulls the curve towards a cluster with high leverage (the foot's few blocks carry most
    of ``l_e``), so raw residuals there understate the errors. ``H_cc`` is the cluster's block of the
    hat matrix, shared coefficients plus the per-profile offsets. Same result as
    :func:`cr2_residuals_dense` to about *tol* (relative), at a cost linear in the points.

    Parameters
    ----------
    design : WithinDesign
        The full fit's design (:func:`within_design`).
    e : ndarray, shape (n,)
        Residuals (length unit).
    g : ndarray of int, shape (n,)
        Profile index of each point.
    cluster : ndarray of int, shape (n,)
        Cluster of each point.
    tol : float
        Target relative error of the quadrature.

    Returns
    -------
    ndarray, shape (n,)
        The bias-reduced residuals (length unit).
    """
    Zs, cnt = design.Zs, design.counts
    k = Zs.shape[1]
    Y = Zs @ np.linalg.cholesky(design.bread)
    clusters, cl = np.unique(cluster, return_inverse=True)
    n_cl = clusters.size
    G = int(cnt.size)
    pair_keys, pair = np.unique(cl.astype(np.int64) * G + g, return_inverse=True)
    pair_cl = (pair_keys // G).astype(np.intp)
    n_pair = pair_keys.size
    m = np.bincount(pair, minlength=n_pair).astype(float)  # points of the profile in the cluster
    n_g = cnt[(pair_keys % G).astype(np.intp)]  # points of the profile
    sum_e = np.bincount(pair, weights=e, minlength=n_pair)
    sum_Y = _segment_sums(pair, Y, n_pair)
    YtY = np.empty((n_cl, k, k))
    for a in range(k):
        for b in range(a, k):
            YtY[:, a, b] = YtY[:, b, a] = np.bincount(cl, weights=Y[:, a] * Y[:, b], minlength=n_cl)
    Yte = _segment_sums(cl, Y * e[:, None], n_cl)
    # A profile wholly inside the cluster has leverage 1 on its mean, where e and Y have no part:
    # leave that direction alone (the dense twin caps it at LEVERAGE_CAP, on a zero component).
    whole = m >= n_g
    frac = np.where(whole, 0.0, m / n_g)
    # Nodes from a bound on the largest eigenvalue, lambda <= max_g m/n_g + lambda_max(Y_c' Y_c):
    # the midpoint rule's error falls as exp(-4 N acosh(1/sqrt(lambda))).
    lam_p = np.zeros(n_cl)
    np.maximum.at(lam_p, pair_cl, frac)
    bound = np.minimum(lam_p + np.linalg.eigvalsh(YtY)[:, -1], LEVERAGE_CAP)
    width = np.arccosh(1.0 / np.sqrt(np.maximum(bound, 1e-300)))
    nodes = np.maximum(4.0, np.ceil(math.log(2.0 / tol) / (4.0 * width)))
    klass = (2 ** np.ceil(np.log2(nodes))).astype(np.int64)  # one pass per power of two
    acc_e = np.zeros(n_pair)  # sum over nodes of alpha * sum_e
    acc_w = np.zeros((n_cl, k))  # ... of the Woodbury coefficients
    acc_yw = np.zeros(n_pair)  # ... of alpha * sum_Y . w
    eye = np.eye(k)
    for N in np.unique(klass):
        csel = klass == N
        psel = csel[pair_cl]
        local = (np.cumsum(csel) - 1)[pair_cl[psel]]
        n_sel = int(csel.sum())
        m_s, n_s, se_s, sY_s, whole_s = m[psel], n_g[psel], sum_e[psel], sum_Y[psel], whole[psel]
        YtY_s, Yte_s = YtY[csel], Yte[csel]
        a_e, a_w, a_yw = np.zeros(se_s.size), np.zeros((n_sel, k)), np.zeros(se_s.size)
        for t in np.cos((np.arange(N) + 0.5) * (0.5 * np.pi / N)) ** 2:
            # (I - t P)^-1 = I + alpha 1 1' on each profile's points in the cluster
            alpha = np.where(whole_s, 0.0, (t / n_s) / (1.0 - t * m_s / n_s))
            ase = alpha * se_s
            rhs = Yte_s + _segment_sums(local, sY_s * ase[:, None], n_sel)
            gram = YtY_s.copy()
            aY = sY_s * alpha[:, None]
            for a in range(k):
                for b in range(a, k):
                    s_ab = np.bincount(local, weights=aY[:, a] * sY_s[:, b], minlength=n_sel)
                    gram[:, a, b] += s_ab
                    if b != a:
                        gram[:, b, a] += s_ab
            w = t * np.linalg.solve(eye[None] - t * gram, rhs[:, :, None])[:, :, 0]
            a_e += ase
            a_w += w
            a_yw += alpha * np.einsum("pk,pk->p", sY_s, w[local])
        acc_e[psel] = a_e / N
        acc_w[csel] = a_w / N
        acc_yw[psel] = a_yw / N
    return e + acc_e[pair] + np.einsum("ik,ik->i", Y, acc_w[cl]) + acc_yw[pair]


def cr2_residuals_dense(design: WithinDesign, e: NDArray[np.float64], g: NDArray[np.intp],
                        cluster: NDArray[np.intp]) -> NDArray[np.float64]:
    """Reference twin of :func:`cr2_residuals`: a dense SVD of every cluster's ``H_cc`` (cubic in its profiles).

    Parameters
    ----------
    design : WithinDesign
        The full fit's design.
    e : ndarray, shape (n,)
        Residuals (length unit).
    g : ndarray of int, shape (n,)
        Profile index of each point.
    cluster : ndarray of int, shape (n,)
        Cluster of each point.

    Returns
    -------
    ndarray, shape (n,)
        The bias-reduced residuals (length unit).
    """
    out = e.copy()
    Lb = np.linalg.cholesky(design.bread)
    cnt = design.counts
    order = np.argsort(cluster, kind="stable")
    cuts = np.flatnonzero(np.diff(cluster[order])) + 1
    for idx in np.split(order, cuts):
        gc = g[idx]
        ug, inv = np.unique(gc, return_inverse=True)
        D = np.zeros((idx.size, ug.size))
        D[np.arange(idx.size), inv] = 1.0 / np.sqrt(cnt[gc])
        A = np.hstack([design.Zs[idx] @ Lb, D])  # H_cc = A A'
        U, sv, _ = np.linalg.svd(A, full_matrices=False)
        lev = np.clip(sv * sv, 0.0, LEVERAGE_CAP)
        ec = e[idx]
        out[idx] = ec + U @ ((1.0 / np.sqrt(1.0 - lev) - 1.0) * (U.T @ ec))
    return out


#: :func:`profile_ranks`' result: order, counts, start, rank.
Ranks = tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]


def profile_ranks(s: NDArray[np.float64], g: NDArray[np.intp], G: int) -> Ranks:
    """Each point's rank from the bottom of its profile.

    Parameters
    ----------
    s : ndarray, shape (n,)
        Heights.
    g : ndarray of int, shape (n,)
        Profile index of each point.
    G : int
        Number of profiles.

    Returns
    -------
    order : ndarray, shape (n,)
        The points profile by profile, each from its bottom up.
    counts, start : ndarray, shape (G,)
        Points of each profile, and where it starts in *order*.
    rank : ndarray, shape (n,)
        Rank of each point in its profile (0 at the bottom).
    """
    order = np.lexsort((s, g))
    cnt = np.bincount(g, minlength=G)
    start = np.concatenate([[0], np.cumsum(cnt)[:-1]]).astype(np.intp)
    rank = np.empty(g.size, dtype=np.intp)
    rank[order] = np.arange(g.size) - start[g[order]]
    return order, cnt, start, rank


#: Points transformed at once by :func:`shifted_change_cov` (bounds its memory: about 100 bytes a point).
_FFT_BATCH = 1 << 18


def _valid_shifts(g: NDArray[np.intp], rank: NDArray[np.intp], cnt: NDArray[np.intp],
                  dropped: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Shifts ``0 < m < max(cnt)`` under which no profile's dropped points are partly wrapped past its top.

    Point ``r`` is wrapped when ``r + m >= n_g``: for dropped ranks in ``[lo, hi]`` that is partial
    for ``n_g - hi <= m < n_g - lo``.
    """
    M = int(cnt.max())
    bad = np.zeros(M + 2, dtype=np.int64)
    if dropped.any():
        G = cnt.size
        hi = np.full(G, -1, dtype=np.intp)
        lo = np.full(G, M + 1, dtype=np.intp)
        np.maximum.at(hi, g[dropped], rank[dropped])
        np.minimum.at(lo, g[dropped], rank[dropped])
        has = hi >= 0
        np.add.at(bad, np.clip(cnt[has] - hi[has], 0, M + 1), 1)
        np.add.at(bad, np.clip(cnt[has] - lo[has], 0, M + 1), -1)
    invalid = np.cumsum(bad)[:M] > 0
    shifts = np.arange(1, M)
    return shifts[~invalid[1:M]]


def shifted_change_cov(W: NDArray[np.float64], eta: NDArray[np.float64], f: NDArray[np.float64],
                       s: NDArray[np.float64], g: NDArray[np.intp], G: int, dropped: NDArray[np.bool_], *,
                       ranks: Ranks | None = None) -> NDArray[np.float64]:
    """``mean_m d_m d_m'`` with ``d_m = sum_i W_i f_i eta[i + m]``, the noise shifted ``m`` points up each profile.

    ``i + m`` is taken circularly within ``i``'s profile; the mean runs over every shift ``m > 0``
    that keeps each profile's dropped points on a contiguous run of the shifted noise. All shifts at
    once, as per-profile circular cross-correlations (FFT over profiles of equal length).

    Parameters
    ----------
    W : ndarray, shape (n, k)
        Weights of the combined coefficient change on each point.
    eta : ndarray, shape (n,)
        Noise scaled to unit level (residuals / *f*).
    f : ndarray, shape (n,)
        Noise scale at each point (applied at the target point).
    s : ndarray, shape (n,)
        Heights (order along each profile).
    g : ndarray of int, shape (n,)
        Profile index of each point.
    G : int
        Number of profiles.
    dropped : ndarray of bool, shape (n,)
        Points some refit leaves out.
    ranks : tuple, optional
        :func:`profile_ranks` of ``s, g`` when already known.

    Returns
    -------
    ndarray, shape (k, k)
        The covariance (zeros when no shift is valid).
    """
    k = W.shape[1]
    order, cnt, start, rank = profile_ranks(s, g, G) if ranks is None else ranks
    shifts = _valid_shifts(g, rank, cnt, dropped)
    if shifts.size == 0:
        return np.zeros((k, k))
    A = W * f[:, None]
    d = np.zeros((shifts.size, k))
    for L in np.unique(cnt[cnt > 0]):
        same = np.flatnonzero(cnt == L)
        corr = np.zeros((int(L), k))
        # batches of about _FFT_BATCH points bound the temporaries, whatever the number of profiles
        for profs in np.array_split(same, max(1, -(-same.size * int(L) // _FFT_BATCH))):
            pts = order[start[profs][:, None] + np.arange(L)[None, :]]  # (profiles, L), bottom up
            spec_eta = _fft.rfft(eta[pts], axis=1)
            spec_A = _fft.rfft(A[pts], axis=1)
            corr += _fft.irfft(np.conj(spec_A) * spec_eta[:, :, None], n=int(L), axis=1).sum(axis=0)  # (L, k)
        d += corr[shifts % L]
    return d.T @ d / shifts.size


def shifted_change_cov_dense(W: NDArray[np.float64], eta: NDArray[np.float64], f: NDArray[np.float64],
                             s: NDArray[np.float64], g: NDArray[np.intp], G: int, dropped: NDArray[np.bool_]
                             ) -> NDArray[np.float64]:
    """Reference twin of :func:`shifted_change_cov`: one pass over the points per shift.

    Parameters
    ----------
    W : ndarray, shape (n, k)
        Weights of the combined coefficient change on each point.
    eta : ndarray, shape (n,)
        Noise scaled to unit level.
    f : ndarray, shape (n,)
        Noise scale at each point.
    s : ndarray, shape (n,)
        Heights.
    g : ndarray of int, shape (n,)
        Profile index of each point.
    G : int
        Number of profiles.
    dropped : ndarray of bool, shape (n,)
        Points some refit leaves out.

    Returns
    -------
    ndarray, shape (k, k)
        The covariance.
    """
    k = W.shape[1]
    order, cnt, start, rank = profile_ranks(s, g, G)
    n_drop = np.bincount(g[dropped], minlength=G)
    cov = np.zeros((k, k))
    n_used = 0
    for m in range(1, int(cnt.max())):
        wrapped = rank + m >= cnt[g]
        n_wrap = np.bincount(g[dropped & wrapped], minlength=G)
        if np.any((n_wrap > 0) & (n_wrap < n_drop)):
            continue
        src = order[start[g] + (rank + m) % cnt[g]]
        d = W.T @ (eta[src] * f)
        cov += np.outer(d, d)
        n_used += 1
    return cov / max(n_used, 1)


#: Profiles shorter than this do not enter the residual autocorrelation.
_MIN_ACF_POINTS = 20
#: Lags of the residual autocorrelation looked at, at most.
_MAX_LAGS = 200


def corr_length(h: NDArray[np.float64], g: NDArray[np.intp], e: NDArray[np.float64], *,
                ranks: Ranks | None = None) -> tuple[float, float]:
    """Residual autocorrelation length along ``h`` and the median height spacing (length unit).

    The autocorrelation is averaged over the profiles of at least 20 points (each demeaned, up to a
    quarter of the shortest one's length and at most 200 lags); the length is the first lag where it
    drops below 0.1, times the median spacing. Computed for all profiles at once with FFTs.

    Parameters
    ----------
    h : ndarray, shape (n,)
        Heights of the fitted points.
    g : ndarray of int, shape (n,)
        Profile index of each point.
    e : ndarray, shape (n,)
        Residuals.
    ranks : tuple, optional
        :func:`profile_ranks` of ``h, g`` when already known.

    Returns
    -------
    (float, float)
        Correlation length and median spacing.
    """
    G = int(g.max()) + 1 if g.size else 0
    order, cnt, start, _ = profile_ranks(h, g, G) if ranks is None else ranks
    long_enough = np.flatnonzero(cnt >= _MIN_ACF_POINTS)
    if long_enough.size == 0:
        dh = float(np.ptp(h)) / max(h.size, 1)
        return dh, dh
    L = int(cnt[long_enough].max())
    idx = start[long_enough][:, None] + np.arange(L)[None, :]
    inside = np.arange(L)[None, :] < cnt[long_enough][:, None]
    pts = order[np.where(inside, idx, 0)]
    hh = np.where(inside, h[pts], np.nan)
    spacings = np.nanmedian(np.diff(hh, axis=1), axis=1)
    ee = np.where(inside, e[pts], 0.0)
    ee = np.where(inside, ee - ee.sum(axis=1, keepdims=True) / cnt[long_enough][:, None], 0.0)
    var = np.einsum("ij,ij->i", ee, ee)
    dh = float(np.median(spacings))
    keep = var > 0
    if not keep.any():
        return dh, dh
    nl = int(min(_MAX_LAGS, int(cnt[long_enough][keep].min()) // 4))
    spec = _fft.rfft(ee[keep], n=2 * L, axis=1)
    acf = _fft.irfft(spec * np.conj(spec), n=2 * L, axis=1)[:, :nl] / var[keep][:, None]
    return _length_of(acf.mean(axis=0), nl, dh)


def _length_of(acf: NDArray[np.float64], nl: int, dh: float) -> tuple[float, float]:
    below = np.flatnonzero(acf < 0.1)
    lag = int(below[0]) if below.size else nl
    return max(lag, 1) * max(dh, 1e-300), dh


def corr_length_reference(h: NDArray[np.float64], g: NDArray[np.intp], e: NDArray[np.float64]) -> tuple[float, float]:
    """Reference twin of :func:`corr_length`: one profile and one lag at a time.

    Parameters
    ----------
    h : ndarray, shape (n,)
        Heights of the fitted points.
    g : ndarray of int, shape (n,)
        Profile index of each point.
    e : ndarray, shape (n,)
        Residuals.

    Returns
    -------
    (float, float)
        Correlation length and median spacing.
    """
    spacings, acfs = [], []
    for j in np.unique(g):
        m = g == j
        if m.sum() < _MIN_ACF_POINTS:
            continue
        o = np.argsort(h[m])
        hh, ee = h[m][o], e[m][o]
        spacings.append(float(np.median(np.diff(hh))))
        ee = ee - ee.mean()
        var = float(ee @ ee)
        if var <= 0:
            continue
        nl = min(_MAX_LAGS, ee.size // 4)
        acfs.append(np.array([float(ee[: ee.size - k] @ ee[k:]) / var for k in range(nl)]))
    dh = float(np.median(spacings)) if spacings else float(np.ptp(h)) / max(h.size, 1)
    if not acfs:
        return dh, dh
    nl = min(a.size for a in acfs)
    return _length_of(np.mean([a[:nl] for a in acfs], axis=0), nl, dh)
