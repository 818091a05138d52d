"""The coefficient fit by method: one place that :func:`~pileimg.fit.api.fit_tail` and the bootstrap share.

:func:`fit_coef` fits ``x = A_g + B s + C s**2 + D ln s`` (``s = h - h0``) to validated points
by the chosen method (linear least squares, ``h0`` variable projection, orthogonal distance or
nonlinear least squares in ``h(x)``); :func:`pileimg.fit.api.fit_tail` calls it on its input and
:func:`pileimg.fit._bootstrap.bootstrap_params` on each resample.
"""

from __future__ import annotations

from typing import Protocol, TypedDict

import numpy as np
from numpy.typing import NDArray

from pileimg.fit._linear import CoefFit, linear_fit

__all__ = ["fit_coef", "FitInput", "CoefOpts"]


class FitInput(Protocol):
    """What :func:`fit_coef` reads: the validated input of :func:`~pileimg.fit.api.fit_tail`, or a resample of it.

    An input may also have ``w_const`` (float or None): one weight for all points, which
    lets the linear fit skip the weighting.
    """

    @property
    def h(self) -> NDArray[np.float64]:
        """Heights above the base, shape (n,) (length unit)."""

    @property
    def x(self) -> NDArray[np.float64]:
        """Distances from the apex axis, shape (n,) (length unit)."""

    @property
    def gidx(self) -> NDArray[np.intp]:
        """Profile index of each point, ``0 .. G - 1``, shape (n,)."""

    @property
    def G(self) -> int:
        """Number of profiles."""

    @property
    def w(self) -> NDArray[np.float64]:
        """Weights ``1 / sigma**2``, shape (n,)."""

    @property
    def sigma(self) -> NDArray[np.float64] | None:
        """Uncertainty of ``x``, shape (n,) (length unit), or ``None`` where not given."""

    @property
    def sigma_h(self) -> NDArray[np.float64] | None:
        """Uncertainty of ``h``, shape (n,) (length unit), or ``None`` where not given."""


class CoefOpts(TypedDict):
    """Keyword options of :func:`fit_coef` that :func:`~pileimg.fit.api.fit_tail` passes on to the bootstrap.

    Attributes
    ----------
    wet : bool
        The wet model (a free ``C``).
    B_fixed : float or None
        ``B = -1/gamma`` held fixed, or ``None``.
    absolute_sigma : bool
        Sigmas taken as absolute.
    """

    wet: bool
    B_fixed: float | None
    absolute_sigma: bool


def fit_coef(
    data: FitInput, *, method: str, fit_h0: bool, wet: bool, B_fixed: float | None, absolute_sigma: bool,
) -> CoefFit:
    """Coefficients of the tail model fitted by one method.

    Parameters
    ----------
    data : FitInput
        Points ``h``, ``x`` (length unit), profile index ``gidx`` of ``G`` profiles, weights and sigmas.
    method : {"linear", "odr", "nls"}
        Linear least squares in ``x(h)``; orthogonal distance (a missing one of ``sigma`` and
        ``sigma_h`` defaults to the other); nonlinear least squares of ``h`` against ``h(x)``.
        The nonlinear methods start from the linear fit.
    fit_h0 : bool
        Also fit the height origin ``h0`` (variable projection; linear method only).
    wet : bool
        The wet model (a free ``C``).
    B_fixed : float or None
        ``B = -1/gamma`` held fixed, or ``None``.
    absolute_sigma : bool
        Sigmas taken as absolute (else the covariance is scaled by the residual variance).

    Returns
    -------
    CoefFit
        The coefficients with their covariance blocks.
    """
    if fit_h0:
        from pileimg.fit._nonlinear import fit_h0_varpro  # scipy.optimize: only when used

        return fit_h0_varpro(data.h, data.x, data.gidx, data.G, data.w, wet=wet, B_fixed=B_fixed, absolute_sigma=absolute_sigma)
    w_const = getattr(data, "w_const", None)
    lin = linear_fit(data.h, data.x, data.gidx, data.G, None if w_const is not None else data.w, wet=wet,
                     B_fixed=B_fixed, absolute_sigma=absolute_sigma, w_const=w_const)
    if method == "linear":
        return lin
    import pileimg.fit._nonlinear as nonlinear

    if method == "odr":
        # A missing one of sigma / sigma_h defaults to the other (geometric orthogonal distance).
        sx, sh = data.sigma, data.sigma_h
        if sx is None:
            sx = sh if sh is not None else np.ones(data.h.size)
        if sh is None:
            sh = sx
        return nonlinear.fit_odr(data.h, data.x, data.gidx, data.G, sx, sh, start=lin, absolute_sigma=absolute_sigma)
    sh = data.sigma_h
    return nonlinear.fit_nls(data.h, data.x, data.gidx, data.G, sigma_h=sh, sigma_x=data.sigma, start=lin, absolute_sigma=absolute_sigma)
