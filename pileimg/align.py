"""Alignment of a time series of profiles x(h) by horizontal shift.

A heap grown in steady state keeps its shape and moves outwards: the profile
of frame k is ``x_k(h) = X(h) + d_k`` for one curve ``X``.  The shifts are
found by linear least squares on the straight part of the profile (phase
correlation fails on ramps): all frames jointly against a common smooth curve
``X(h)`` (a polynomial in h without constant term, whose constant the shifts
absorb), solved exactly through the Schur complement of the shifts, so the
cost is linear in the number of points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pileimg.errors import InputError

__all__ = ["Alignment", "straight_range", "align_profiles"]


@dataclass(frozen=True)
class Alignment:
    """Result of :func:`align_profiles`.

    Attributes
    ----------
    shift : ndarray, shape (K,)
        Displacement of each profile relative to the reference, ``d_k`` in
        ``x_k(h) = X(h) + d_k`` (length unit of x; positive = further from the
        apex axis). Subtract it from ``x`` to superpose. NaN where a profile
        has too few points in ``h_range``.
    residual_rms : ndarray, shape (K,)
        RMS of the aligned profile about the common curve, over ``h_range``.
    n_points : ndarray of int, shape (K,)
        Points of each profile inside ``h_range``.
    h_range : (float, float)
        Heights used.
    reference : int
        Index of the profile whose shift is 0.
    coef : ndarray
        Coefficients of the common curve ``X(h) - X(h_c)`` in powers of ``(h - h_c)/h_s``.
    """

    shift: np.ndarray
    residual_rms: np.ndarray
    n_points: np.ndarray
    h_range: tuple[float, float]
    reference: int
    coef: np.ndarray


def straight_range(profiles: Sequence[tuple[np.ndarray, np.ndarray]], *, band: tuple[float, float] = (0.3, 0.85)
                   ) -> tuple[float, float]:
    """Default height range of the straight part: ``band`` times the lowest profile top.

    Below ~0.3 of the height the logarithmic tail bends the profile; near the top, the apex rounds it.

    Parameters
    ----------
    profiles : sequence of (h, x)
        One pair of 1-D arrays per profile (any length unit).
    band : (float, float)
        Lower and upper fraction of the lowest profile top.

    Returns
    -------
    (float, float)
        Heights ``(lo, hi)`` in the unit of ``h``.

    Raises
    ------
    InputError
        No profile has finite points.
    """
    tops = [float(np.nanmax(h)) for h, _ in profiles if np.size(h) and np.isfinite(np.nanmax(h))]
    if not tops:
        raise InputError("no profile has points to align")
    top = min(tops)
    return band[0] * top, band[1] * top


def align_profiles(
    profiles: Sequence[tuple[np.ndarray, np.ndarray]],
    *,
    h_range: tuple[float, float] | None = None,
    reference: int = 0,
    degree: int = 2,
    min_points: int = 5,
) -> Alignment:
    """Shifts that superpose profiles x(h), by joint least squares.

    Parameters
    ----------
    profiles : sequence of (h, x)
        One pair of 1-D arrays per frame (one side), any length unit.
    h_range : (float, float), optional
        Heights of the straight part to use; default :func:`straight_range`.
    reference : int
        Profile that gets shift 0.
    degree : int
        Degree of the common curve X(h) (1 = a straight line; 2 allows a slight bend).
    min_points : int
        Profiles with fewer points in range get NaN.

    Returns
    -------
    Alignment

    Raises
    ------
    InputError
        No profiles, a bad reference, or the reference without enough points.

    Examples
    --------
    Three frames of a heap growing in steady state: the same profile moved outwards by
    0.25 cm and 0.6 cm.

    >>> import numpy as np
    >>> from pileimg.align import align_profiles
    >>> from pileimg.models import DryTail
    >>> h = np.linspace(0.1, 4.0, 80)                          # cm
    >>> x = DryTail(gamma=0.98, l_e=0.15, h_m=5.0).x_of_h(h)    # cm
    >>> al = align_profiles([(h, x), (h, x + 0.25), (h, x + 0.6)])
    >>> [round(float(s), 6) for s in al.shift]                 # cm, relative to profile 0
    [0.0, 0.25, 0.6]
    >>> al.h_range                                             # the straight part used (cm)
    (1.2, 3.4)
    """
    k_all = len(profiles)
    if k_all == 0:
        raise InputError("no profiles to align")
    if not 0 <= reference < k_all:
        raise InputError(f"reference {reference} is not a profile index (0..{k_all - 1})")
    if degree < 1:
        raise InputError(f"degree must be >= 1, got {degree}")
    lo, hi = straight_range(profiles) if h_range is None else (float(h_range[0]), float(h_range[1]))
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise InputError(f"h_range must be an increasing pair of numbers, got {(lo, hi)}")
    hc, hs = 0.5 * (lo + hi), 0.5 * (hi - lo)
    sel: list[tuple[np.ndarray, np.ndarray]] = []
    n = np.zeros(k_all, dtype=np.int64)
    for k, (h, x) in enumerate(profiles):
        hh = np.asarray(h, dtype=float)
        xx = np.asarray(x, dtype=float)
        if hh.shape != xx.shape:
            raise InputError(f"profile {k}: h and x have different shapes {hh.shape} and {xx.shape}")
        m = np.isfinite(hh) & np.isfinite(xx) & (hh >= lo) & (hh <= hi)
        sel.append(((hh[m] - hc) / hs, xx[m]))
        n[k] = int(m.sum())
    use = n >= max(min_points, degree + 1)
    if not use[reference]:
        raise InputError(f"reference profile {reference} has only {n[reference]} point(s) in h in [{lo:g}, {hi:g}]")
    # unknowns: a shift per profile and coefficients of X(h) without constant term
    p = degree
    A = np.zeros((p, p))
    rhs = np.zeros(p)
    sums: list[tuple[np.ndarray, float]] = []
    for k in range(k_all):
        if not use[k]:
            sums.append((np.zeros(p), 0.0))
            continue
        u, x = sel[k]
        B = np.vander(u, p + 1, increasing=True)[:, 1:]
        b = B.sum(axis=0)
        sx = float(x.sum())
        A += B.T @ B - np.outer(b, b) / n[k]
        rhs += B.T @ x - b * sx / n[k]
        sums.append((b, sx))
    try:
        coef = np.linalg.solve(A, rhs)
    except np.linalg.LinAlgError as exc:
        raise InputError("alignment is degenerate: the profiles do not span a range of heights") from exc
    s = np.full(k_all, np.nan)
    rms = np.full(k_all, np.nan)
    for k in range(k_all):
        if not use[k]:
            continue
        b, sx = sums[k]
        s[k] = (sx - b @ coef) / n[k]
        u, x = sel[k]
        r = x - s[k] - np.vander(u, p + 1, increasing=True)[:, 1:] @ coef
        rms[k] = float(np.sqrt(np.mean(r * r)))
    shift = s - s[reference]
    return Alignment(shift=shift, residual_rms=rms, n_points=n, h_range=(lo, hi), reference=reference, coef=coef)
