"""Tail models of a 2-D sand heap (Alonso & Herrmann, PRL 76, 4911 (1996)).

Dry tail, eq. (3), and wet tail, eq. (6) in its general form::

    x(h) = (h_m - h)/gamma * (1 - c (h + h_m)) + l_e ln(h_m / h)      (c = 0: dry)

``h`` is the height above the base and ``x`` the horizontal distance from the
apex axis, both in one length unit (cm, px or lattice units); ``gamma = tan
theta`` is dimensionless, ``l_e = l / r`` a length and ``c`` an inverse length.

In ``x(h)`` form both models are linear in the coefficients of the basis
``{1, h, h**2, ln h}``::

    x = A + B h + C h**2 + D ln h,   B = -1/gamma, C = c/gamma, D = -l_e,
    A = (h_m - c h_m**2)/gamma + l_e ln h_m

which is what the fitter uses. The inverse ``h(x)`` is computed stably: with the
Wright omega function for the dry model (the naive Lambert-W form overflows
``exp`` once ``l_e << h_m``) and by a bracketed root search for the wet model.
Where ``dx/dh`` changes sign (the wet overhang) ``h(x)`` is multivalued; this is
reported by :class:`OverhangError`, never returned as a number.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.integrate import solve_ivp
from scipy.optimize import brentq
from scipy.optimize import elementwise as _elementwise
from scipy.special import wrightomega

from pileimg.errors import InputError

__all__ = [
    "zero_crossings_many",
    "OverhangError",
    "DryTail",
    "WetTail",
    "theta_deg",
    "r_from_l_e",
    "c_prime_from_c",
    "c_from_c_prime",
    "x_of_h_coef",
    "dxdh_coef",
    "h_of_x_coef",
    "turning_points_coef",
    "zero_crossings_coef",
]


class OverhangError(InputError):
    """``h(x)`` asked for where the profile is multivalued (``dx/dh`` changes sign)."""


def theta_deg(gamma: float) -> float:
    """Angle of repose theta = atan(gamma), in degrees.

    Parameters
    ----------
    gamma : float
        Slope ``tan theta`` of the straight part (dimensionless).

    Returns
    -------
    float
        ``theta`` in degrees.
    """
    return math.degrees(math.atan(gamma))


def r_from_l_e(l_e: float, grain_size: float = 1.0) -> float:
    """Trapping rate r = l / l_e for grain size ``l``.

    Parameters
    ----------
    l_e : float
        Extra horizontal displacement (length unit, e.g. cm or lattice units).
    grain_size : float
        Grain size ``l``, in the unit of ``l_e`` (1 = lattice units).

    Returns
    -------
    float
        ``r`` (dimensionless).
    """
    return grain_size / l_e


def c_prime_from_c(c: float, *, gamma: float, eta: float, grain_size: float = 1.0) -> float:
    """c' = 2 c / (gamma l eta), from ``c = gamma l c' eta / 2`` (the paper's equation 6).

    Parameters
    ----------
    c : float
        Wet coefficient (1 / length unit).
    gamma : float
        Slope ``tan theta`` (dimensionless).
    eta : float
        Blocking probability of the simulator (dimensionless, > 0).
    grain_size : float
        Grain size ``l`` (length unit; 1 = lattice units).

    Returns
    -------
    float
        ``c'`` (1 / length unit squared times ``l``; dimensionless in lattice units).
    """
    return 2.0 * c / (gamma * grain_size * eta)


def c_from_c_prime(c_prime: float, *, gamma: float, eta: float, grain_size: float = 1.0) -> float:
    """c = gamma l c' eta / 2 (the paper's equation 6 in its general form).

    Parameters
    ----------
    c_prime : float
        The paper's ``c'``.
    gamma : float
        Slope ``tan theta`` (dimensionless).
    eta : float
        Blocking probability (dimensionless, > 0).
    grain_size : float
        Grain size ``l`` (length unit; 1 = lattice units).

    Returns
    -------
    float
        ``c`` (1 / length unit).
    """
    return gamma * grain_size * c_prime * eta / 2.0


# --- the linear-coefficient form, shared with the fitter --------------------------------------


def x_of_h_coef(h: ArrayLike, A: float | NDArray[np.float64], B: float, C: float, D: float) -> NDArray[np.float64]:
    """``x = A + B h + C h**2 + D ln h`` for ``h > 0``.

    Parameters
    ----------
    h : array_like
        Heights above the base, ``> 0`` (length unit), any shape.
    A : float or ndarray
        Offset; an array broadcasts against ``h`` (one offset per point or per profile).
    B, C, D : float
        Coefficients of the linear form (``B = -1/gamma``, ``C = c/gamma``, ``D = -l_e``).

    Returns
    -------
    ndarray
        ``x(h)``, the broadcast shape of ``h`` and ``A``, same length unit.
    """
    h = np.asarray(h, dtype=float)
    return A + h * (B + C * h) + D * np.log(h)


def dxdh_coef(h: ArrayLike, B: float, C: float, D: float) -> NDArray[np.float64]:
    """``dx/dh = B + 2 C h + D / h``.

    Parameters
    ----------
    h : array_like
        Heights, ``> 0`` (length unit), any shape.
    B, C, D : float
        Coefficients of ``x = A + B h + C h**2 + D ln h``.

    Returns
    -------
    ndarray
        ``dx/dh`` (dimensionless), shape of ``h``.
    """
    h = np.asarray(h, dtype=float)
    return B + 2.0 * C * h + D / h


def turning_points_coef(B: float, C: float, D: float) -> NDArray[np.float64]:
    """Heights ``h > 0`` where ``dx/dh = 0``, sorted (roots of ``2 C h**2 + B h + D``).

    Parameters
    ----------
    B, C, D : float
        Coefficients of ``x = A + B h + C h**2 + D ln h``.

    Returns
    -------
    ndarray, shape (k,)
        The positive finite turning points (``k`` = 0, 1 or 2), ascending (length unit).
    """
    if C == 0.0:
        roots = [] if B == 0.0 else [-D / B]
    else:
        disc = B * B - 8.0 * C * D
        if disc < 0.0:
            roots = []
        else:
            # Stable quadratic formula: no cancellation between -B and sqrt(disc).
            q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
            roots = [q / (2.0 * C)] + ([D / q] if q != 0.0 else [])
    return np.array(sorted(r for r in roots if r > 0.0 and math.isfinite(r)), dtype=float)


def _dry_inverse(x: NDArray[np.float64], A: float, B: float, D: float) -> NDArray[np.float64]:
    """Solve ``A + B h + D ln h = x`` for ``B < 0``, ``D < 0`` with Wright omega (no overflow)."""
    # (B/D) h + ln h = (x - A)/D  ->  u + ln u = z with u = (B/D) h.
    scale = D / B
    z = (x - A) / D + math.log(1.0 / scale)
    return scale * np.real(wrightomega(z))


def h_of_x_coef(x: ArrayLike, A: float, B: float, C: float, D: float) -> NDArray[np.float64]:
    """Stable inverse of :func:`x_of_h_coef` on its decreasing branch at small ``h``.

    Requires ``B < 0`` and ``D <= 0`` (``gamma > 0``, ``l_e >= 0``), the physical case: the
    branch is ``0 < h < h_*`` with ``h_*`` the first turning point (``inf`` if none).

    Parameters
    ----------
    x : array_like
        Distances from the apex axis (length unit), any shape, finite.
    A, B, C, D : float
        Coefficients of ``x = A + B h + C h**2 + D ln h``.

    Returns
    -------
    ndarray
        Heights ``h(x)`` on the branch, shape of ``x`` (length unit).

    Raises
    ------
    OverhangError
        An ``x`` lies below the branch's minimum ``x(h_*)``: no solution on the branch.
    InputError
        Coefficients outside the physical range.
    """
    xa = np.asarray(x, dtype=float)
    if not (B < 0.0 and D <= 0.0) or not all(map(math.isfinite, (A, B, C, D))):
        raise InputError(f"h(x) needs gamma > 0 and l_e >= 0 (B < 0, D <= 0); got B={B:g}, D={D:g}")
    if not np.all(np.isfinite(xa)):
        raise InputError("h(x): x has NaN or infinite values")
    turns = turning_points_coef(B, C, D)
    h_star = float(turns[0]) if turns.size else math.inf
    if math.isfinite(h_star):
        with np.errstate(over="ignore"):
            x_star = float(x_of_h_coef(h_star, A, B, C, D)) if D < 0.0 else A + h_star * (B + C * h_star)
        if not math.isfinite(x_star):
            # a subnormal C puts the turning point where x itself overflows: as good as none
            h_star = math.inf
        elif np.any(xa < x_star):
            raise OverhangError(
                f"dx/dh changes sign at h = {h_star:.6g} (x = {x_star:.6g}): "
                f"h(x) is multivalued there and undefined on the tail branch for x < {x_star:.6g}"
            )
    if D == 0.0:
        # Quadratic (l_e = 0): root on the branch h < h_*, written without cancellation.
        if C == 0.0:
            return (xa - A) / B
        disc = np.maximum(B * B - 4.0 * C * (A - xa), 0.0)
        q = -0.5 * (B - np.sqrt(disc))  # B < 0: -B + sqrt(disc) > 0, no cancellation
        return (A - xa) / q
    if C == 0.0 or (C > 0.0 and not math.isfinite(h_star)):
        # A turning point beyond the float range: C h**2 is below round-off wherever h is finite.
        return _dry_inverse(xa, A, B, D)
    # Analytic bracket from the dry inverse (x_wet - x_dry = C h**2 has one sign), then
    # Chandrupatla in s = ln h (scale free).
    if C > 0.0:
        h_lo = _dry_inverse(xa, A, B, D)
        h_hi = np.full_like(xa, h_star)
    else:
        h_hi = _dry_inverse(xa, A, B, D)
        h_lo = _dry_inverse(xa - C * h_hi**2, A, B, D)
    h_lo = np.minimum(h_lo, h_hi)
    s_lo, s_hi = np.log(h_lo), np.log(h_hi)

    def f(s: NDArray[np.float64], xt: NDArray[np.float64]) -> NDArray[np.float64]:
        return x_of_h_coef(np.exp(s), A, B, C, D) - xt

    flat_x = xa.ravel()
    lo, hi = s_lo.ravel(), s_hi.ravel()
    f_lo, f_hi = f(lo, flat_x), f(hi, flat_x)
    # Where rounding leaves no strict sign change the bracket has shrunk to a few ulps:
    # take the endpoint with the smaller residual.
    res = np.where(np.abs(f_lo) <= np.abs(f_hi), np.exp(lo), np.exp(hi))
    need = (f_lo > 0.0) & (f_hi < 0.0)
    if need.any():
        sol = _elementwise.find_root(
            f, (lo[need], hi[need]), args=(flat_x[need],), tolerances={"xatol": 0.0, "xrtol": 4 * np.finfo(float).eps}
        )
        res[need] = np.exp(sol.x)
    out = res.reshape(xa.shape)
    return out


def zero_crossings_coef(A: float, B: float, C: float, D: float) -> NDArray[np.float64]:
    """All ``h > 0`` with ``x(h) = 0`` (at most three), sorted.

    Parameters
    ----------
    A, B, C, D : float
        Coefficients of ``x = A + B h + C h**2 + D ln h``.

    Returns
    -------
    ndarray, shape (k,)
        The heights (length unit) where the curve meets the apex axis, ascending; ``k <= 3``.
    """
    edges = [0.0, *turning_points_coef(B, C, D).tolist(), math.inf]
    roots = []

    def g(s: float) -> float:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return float(x_of_h_coef(np.exp(s), A, B, C, D))

    for a, b in zip(edges[:-1], edges[1:]):
        # Work in s = ln h; replace the open ends 0 and inf by far points (x ~ D ln h or ~ C h**2 there).
        open_a, open_b = not a > 0.0, not math.isfinite(b)
        sa = math.log(a) if not open_a else None
        sb = math.log(b) if not open_b else None
        if sa is None and sb is None:
            # No turning point: x(h) is monotonic on (0, inf); grow the bracket both ways.
            sa, sb = -1.0, 1.0
        # Expand geometrically towards the open end(s), within exp's range (|s| < 700).
        if sa is None:
            assert sb is not None  # both open ends were handled above
            sa = sb - 1.0
        if sb is None:
            sb = sa + 1.0
        while g(sa) * g(sb) > 0.0 and ((open_a and sa > -700.0) or (open_b and sb < 700.0)):
            width = sb - sa
            if open_a:
                sa = max(sa - 2.0 * width, -700.0)
            if open_b:
                sb = min(sb + 2.0 * width, 700.0)
        ga, gb = g(sa), g(sb)
        if not (math.isfinite(ga) and math.isfinite(gb)):
            continue
        if ga == 0.0:
            roots.append(math.exp(sa))
        elif ga * gb < 0.0:
            roots.append(math.exp(brentq(g, sa, sb, xtol=1e-300, rtol=4 * np.finfo(float).eps, maxiter=500)))
    return np.array(sorted(set(roots)), dtype=float)


def zero_crossings_many(A: ArrayLike, B: float, C: float, D: float) -> NDArray[np.float64]:
    """:func:`zero_crossings_coef` for many offsets at once (one ``B, C, D``), vectorised.

    The curves ``x = A_g + B h + C h**2 + D ln h`` share their turning points, so each offset's
    roots are bracketed on the same monotonic intervals (open ends grown as in the scalar
    function) and solved together (Chandrupatla in ``ln h``, to 4 ulp).

    Parameters
    ----------
    A : array_like, shape (G,)
        Offsets.
    B, C, D : float
        Shared coefficients.

    Returns
    -------
    ndarray, shape (G, m)
        The roots ``h > 0`` of each offset on each of the ``m <= 3`` monotonic intervals, in
        ascending order along each row; NaN where an interval has none.
    """
    a = np.asarray(A, dtype=float).ravel()
    edges = [0.0, *turning_points_coef(B, C, D).tolist(), math.inf]
    out = np.full((a.size, len(edges) - 1), np.nan)

    def g(s: NDArray[np.float64], off: NDArray[np.float64]) -> NDArray[np.float64]:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            return x_of_h_coef(np.exp(s), off, B, C, D)

    for j, (lo_h, hi_h) in enumerate(zip(edges[:-1], edges[1:])):
        open_a, open_b = not lo_h > 0.0, not math.isfinite(hi_h)
        if open_a and open_b:
            sa, sb = np.full(a.size, -1.0), np.full(a.size, 1.0)
        else:
            sa = np.full(a.size, math.log(lo_h) if not open_a else math.log(hi_h) - 1.0)
            sb = np.full(a.size, math.log(hi_h) if not open_b else math.log(lo_h) + 1.0)
        while True:
            grow = np.sign(g(sa, a)) * np.sign(g(sb, a)) > 0.0  # signs: the product of two large x overflows
            grow &= (open_a & (sa > -700.0)) | (open_b & (sb < 700.0))
            if not grow.any():
                break
            width = sb[grow] - sa[grow]
            if open_a:
                sa[grow] = np.maximum(sa[grow] - 2.0 * width, -700.0)
            if open_b:
                sb[grow] = np.minimum(sb[grow] + 2.0 * width, 700.0)
        ga, gb = g(sa, a), g(sb, a)
        finite = np.isfinite(ga) & np.isfinite(gb)
        at_a = finite & (ga == 0.0)
        out[at_a, j] = np.exp(sa[at_a])
        cross = finite & ~at_a & (np.sign(ga) * np.sign(gb) < 0.0)
        if cross.any():
            sol = _elementwise.find_root(g, (sa[cross], sb[cross]), args=(a[cross],),
                                         tolerances={"xatol": 0.0, "xrtol": 4 * np.finfo(float).eps})
            out[cross, j] = np.exp(sol.x)
    return out


# --- the models --------------------------------------------------------------------------------


def _check(name: str, value: float, *, positive: bool = False, nonneg: bool = False) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} must be finite, got {value!r}")
    if positive and v <= 0.0:
        raise InputError(f"{name} must be > 0, got {v:g}")
    if nonneg and v < 0.0:
        raise InputError(f"{name} must be >= 0, got {v:g}")
    return v


@dataclass(frozen=True)
class WetTail:
    """Wet tail, equation (6): ``x = (h_m - h)/gamma (1 - c (h + h_m)) + l_e ln(h_m/h)``.

    Parameters
    ----------
    gamma : float
        tan of the angle of repose (dimensionless, > 0).
    l_e : float
        Extra horizontal displacement ``l / r`` (length, >= 0).
    h_m : float
        Height of the heap at the apex (length, > 0).
    c : float
        Wet coefficient ``gamma l c' eta / 2`` (1/length). ``c = 0`` is the dry tail.
    """

    gamma: float
    l_e: float
    h_m: float
    c: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "gamma", _check("gamma", self.gamma, positive=True))
        object.__setattr__(self, "l_e", _check("l_e", self.l_e, nonneg=True))
        object.__setattr__(self, "h_m", _check("h_m", self.h_m, positive=True))
        object.__setattr__(self, "c", _check("c", self.c))

    # coefficients of x = A + B h + C h**2 + D ln h
    @property
    def coefficients(self) -> tuple[float, float, float, float]:
        """``(A, B, C, D)`` of the linear form ``x = A + B h + C h**2 + D ln h``."""
        g, le, hm, c = self.gamma, self.l_e, self.h_m, self.c
        return (hm * (1.0 - c * hm) / g + le * math.log(hm), -1.0 / g, c / g, -le)

    @property
    def theta_deg(self) -> float:
        """Angle of repose atan(gamma) in degrees."""
        return theta_deg(self.gamma)

    def r(self, grain_size: float = 1.0) -> float:
        """Trapping rate ``r = l / l_e``.

        Parameters
        ----------
        grain_size : float
            Grain size ``l`` in the model's length unit (1 = lattice units).

        Returns
        -------
        float
            ``r`` (dimensionless).
        """
        return r_from_l_e(self.l_e, grain_size)

    @property
    def overhang_h(self) -> float | None:
        """Height ``h_*`` below the apex where ``dx/dh`` changes sign, or ``None`` (none below ``h_m``)."""
        _, B, C, D = self.coefficients
        turns = turning_points_coef(B, C, D)
        return float(turns[0]) if turns.size and turns[0] < self.h_m else None

    @property
    def overhang_limit_h(self) -> float:
        """First height ``h_*`` where ``dx/dh = 0`` (``inf`` if none); single valued for ``h_m < h_*``."""
        _, B, C, D = self.coefficients
        turns = turning_points_coef(B, C, D)
        return float(turns[0]) if turns.size else math.inf

    def x_of_h(self, h: ArrayLike) -> NDArray[np.float64]:
        """Closed form ``x(h)`` for heights ``h > 0``.

        Parameters
        ----------
        h : array_like
            Heights above the base, ``> 0`` (length unit), any shape.

        Returns
        -------
        ndarray
            Distances from the apex axis, shape of ``h`` (length unit).
        """
        h = np.asarray(h, dtype=float)
        if np.any(~(h > 0.0)):
            raise InputError("x(h) needs heights h > 0 (ln h diverges at the base)")
        g, le, hm, c = self.gamma, self.l_e, self.h_m, self.c
        # log(hm) - log(h) rather than log(hm/h): exact for tiny h, no under/overflow.
        return (hm - h) / g * (1.0 - c * (h + hm)) + le * (math.log(hm) - np.log(h))

    def dxdh(self, h: ArrayLike) -> NDArray[np.float64]:
        """``dx/dh = -1/gamma + 2 c h / gamma - l_e / h``.

        Parameters
        ----------
        h : array_like
            Heights, ``> 0`` (length unit), any shape.

        Returns
        -------
        ndarray
            ``dx/dh`` (dimensionless), shape of ``h``.
        """
        _, B, C, D = self.coefficients
        return dxdh_coef(h, B, C, D)

    def dhdx(self, h: ArrayLike) -> NDArray[np.float64]:
        """ODE form, eqs. (2)/(5): ``dh/dx = -gamma / (1 + gamma l_e / h - 2 c h)`` as a function of ``h``.

        Parameters
        ----------
        h : array_like
            Heights, ``> 0`` (length unit), any shape.

        Returns
        -------
        ndarray
            ``dh/dx`` (dimensionless), shape of ``h``.
        """
        h = np.asarray(h, dtype=float)
        return -self.gamma / (1.0 + self.gamma * self.l_e / h - 2.0 * self.c * h)

    def h_of_x(self, x: ArrayLike) -> NDArray[np.float64]:
        """Stable inverse ``h(x)`` on the tail branch (``x >= 0`` gives ``0 < h <= h_m``).

        Parameters
        ----------
        x : array_like
            Distances from the apex axis (length unit), any shape, finite.

        Returns
        -------
        ndarray
            Heights above the base, shape of ``x`` (length unit).

        Raises
        ------
        OverhangError
            When the model overhangs (``dx/dh`` changes sign below ``h_m``), or ``x`` lies
            beyond the branch; the message gives the height where it happens.
        """
        xa = np.asarray(x, dtype=float)
        h_star = self.overhang_h
        if h_star is not None:
            x_star = float(self.x_of_h(h_star))
            raise OverhangError(
                f"wet tail overhangs: dx/dh changes sign at h = {h_star:.6g} < h_m = {self.h_m:.6g} "
                f"(x = {x_star:.6g}); h(x) is multivalued for {x_star:.6g} < x < 0"
            )
        if self.c == 0.0 and self.l_e > 0.0:
            g, le, hm = self.gamma, self.l_e, self.h_m
            if not np.all(np.isfinite(xa)):
                raise InputError("h(x): x has NaN or infinite values")
            z = (hm - g * xa) / (g * le) + math.log(hm / (g * le))
            return g * le * np.real(wrightomega(z))
        return h_of_x_coef(xa, *self.coefficients)

    def solve_ode(
        self, x: ArrayLike, *, method: str = "Radau", rtol: float = 1e-11, atol: float = 1e-13
    ) -> NDArray[np.float64]:
        """Integrate the ODE form from the apex (``x = 0``, ``h = h_m``) to the points ``x``.

        The ODE ``dh/dx = -gamma / (1 + gamma l_e / h - 2 c h)`` is integrated for ``s = ln h``
        (``ds/dx = (dh/dx) / h``), which makes the tolerances relative in ``h`` over many
        decades, with a stiff solver (``Radau``, ``BDF`` or ``LSODA``).

        Parameters
        ----------
        x : array_like, shape (n,)
            Distances from the apex axis, ``>= 0`` (length unit).
        method : {"Radau", "BDF", "LSODA"}
            Stiff solver of :func:`scipy.integrate.solve_ivp`.
        rtol, atol : float
            Relative and absolute tolerances of the solver, on ``s = ln h``.

        Returns
        -------
        ndarray, shape (n,)
            Heights ``h(x)`` (length unit).
        """
        xa = np.asarray(x, dtype=float)
        if xa.ndim != 1 or np.any(~np.isfinite(xa)) or np.any(xa < 0.0):
            raise InputError("solve_ode: x must be a 1-D array of finite values >= 0")
        if self.overhang_h is not None:
            self.h_of_x(xa)  # raises OverhangError with the details
        g, le, c = self.gamma, self.l_e, self.c

        def rhs(_x: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
            h = np.exp(s)
            return -g / (h + g * le - 2.0 * c * h * h)

        def jac(_x: float, s: NDArray[np.float64]) -> NDArray[np.float64]:
            h = np.exp(s)
            den = h + g * le - 2.0 * c * h * h
            return np.atleast_2d(g * (h - 4.0 * c * h * h) / den**2)

        order = np.argsort(xa)
        xs = xa[order]
        x_end = float(xs[-1]) if xs.size else 0.0
        if x_end == 0.0:
            return np.full_like(xa, self.h_m)
        sol = solve_ivp(
            rhs, (0.0, x_end), [math.log(self.h_m)], method=method, t_eval=xs, rtol=rtol, atol=atol,
            **({"jac": jac} if method in ("Radau", "BDF", "LSODA") else {}),
        )
        if not sol.success:
            raise InputError(f"ODE integration failed: {sol.message}")
        out = np.empty_like(xa)
        out[order] = np.exp(sol.y[0])
        return out


@dataclass(frozen=True)
class DryTail(WetTail):
    """Dry tail, equation (3): ``x = (h_m - h)/gamma + l_e ln(h_m/h)``.

    Parameters
    ----------
    gamma : float
        tan of the angle of repose (dimensionless, > 0).
    l_e : float
        Extra horizontal displacement ``l / r`` (length, >= 0).
    h_m : float
        Height of the heap at the apex (length, > 0).
    """

    def __init__(self, gamma: float, l_e: float, h_m: float) -> None:
        object.__setattr__(self, "c", 0.0)
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(self, "l_e", l_e)
        object.__setattr__(self, "h_m", h_m)
        self.__post_init__()

    def __repr__(self) -> str:
        return f"DryTail(gamma={self.gamma!r}, l_e={self.l_e!r}, h_m={self.h_m!r})"
