"""The error budget's types: what the measurement chain knows, one term, and one parameter's budget.

* :class:`Systematics` -- the measurement chain's own knowledge of its systematic errors (base
  line, px/cm, the h-window, the edge-method spread), handed to
  :func:`pileimg.fit.budget.fit_with_budget`;
* :class:`BudgetTerm` -- one term of the budget for all shared parameters at once, as a term
  function of :mod:`pileimg.fit.terms` measures it;
* :class:`BudgetComponent` and :class:`Budget` -- one parameter's budget (``Param.budget``): its
  components, the total, the degrees of freedom and the covariance-only interval, with a JSON form.

Lengths are in the unit of the fitted table (cm, px or lattice units).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

__all__ = ["Systematics", "BudgetTerm", "BudgetComponent", "Budget", "STATISTICAL", "thinning_note"]

#: Name of the statistical component (always the first).
STATISTICAL = "statistical"


def _finite_or_none(v: Any) -> float | None:
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _float(v: Any) -> float:
    return math.nan if v is None else float(v)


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
        sensitivity; default (:data:`pileimg.fit.terms.HMIN_CUT_SPACINGS`): 6 median height
        spacings of a profile (6 px in an image) above the window's lower end.
    hmin : float, optional
        Lower end of the fitted h-window (length unit): the fit's ``hmin`` unless the caller of
        :func:`~pileimg.fit.budget.fit_with_budget` gives one.
    rms_limit : float, optional
        Residual RMS (length unit) above which the fit is flagged as unreliable (``info["flags"]``).
    edge_method : dict, optional
        ``{model: {parameter: standard uncertainty}}``, the spread between sub-pixel edge methods
        measured by :func:`pileimg.fit.terms.edge_method_spread`; ``None``: not included.
    edge_note : str
        How ``edge_method`` was measured.
    top_cuts : tuple of float, optional
        Heights (length unit) left out below each profile's top for the ``h-window (top)``
        sensitivity; default (:data:`pileimg.fit.terms.TOP_CUT_SPACINGS`): 10 median height
        spacings (10 px in an image).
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
        """JSON-ready form (recorded in ``info["budget"]["systematics"]`` and ``run.json``).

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

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Systematics:
        """Inverse of :meth:`to_dict` (lists back to tuples).

        Parameters
        ----------
        d : mapping
            As written by :meth:`to_dict`.

        Returns
        -------
        Systematics

        Raises
        ------
        TypeError
            An unknown key.
        """
        fields_ = dict(d)
        for key in ("hmin_alternatives", "top_cuts"):
            if fields_.get(key) is not None:
                fields_[key] = tuple(float(v) for v in fields_[key])
        return cls(**fields_)


@dataclass(frozen=True)
class BudgetTerm:
    """One systematic term of the budget, for every shared parameter at once.

    Attributes
    ----------
    name : str
        ``"base line"``, ``"px/cm calibration"``, ``"h-window (hmin)"``, ...
    sigma : mapping of str to float
        Standard uncertainty of each shared parameter (its unit); 0 where not included.
    method : str
        How the term is measured, in a few words (e.g. ``"refit with the heights moved"``).
    note : str
        What was done, with its numbers; for a term not included, why (``"not included (...)"``).
    included : bool
        Whether the term was measured and enters the total.
    raw : mapping of str to float, optional
        The observed change before what chance explains was taken off (terms measured by refits).
    failed : bool
        The term should have been measured but its measurement failed (the fit is flagged).
    """

    name: str
    sigma: Mapping[str, float]
    method: str
    note: str
    included: bool = True
    raw: Mapping[str, float] | None = None
    failed: bool = False

    @classmethod
    def left_out(cls, name: str, params: Mapping[str, float], method: str, why: str, *,
                 failed: bool = False) -> BudgetTerm:
        """A term that is not included: zero for every parameter, and the reason.

        Parameters
        ----------
        name : str
            The term's name.
        params : mapping
            The shared parameters (their names are used).
        method : str
            How the term would be measured.
        why : str
            Why it is not included (the note reads ``"not included (why)"``).
        failed : bool
            The measurement was due but failed.

        Returns
        -------
        BudgetTerm
        """
        return cls(name, {k: 0.0 for k in params}, method, f"not included ({why})", included=False, failed=failed)


@dataclass(frozen=True)
class BudgetComponent:
    """One component of a parameter's budget.

    Attributes
    ----------
    name : str
        ``"statistical"`` or the systematic term's name.
    stderr : float
        Standard uncertainty (the parameter's unit); NaN when it could not be estimated.
    method : str
        Statistical part: how it was estimated (``"jackknife over heaps"``, ``"effective n (h-block
        sandwich)"``); a systematic term: how it is measured.
    note : str
        A systematic term's note ('' for the statistical part).
    included : bool
        Whether it enters the total.
    dof : float or None
        Degrees of freedom of the statistical part (None for a systematic term: exact).
    """

    name: str
    stderr: float
    method: str = ""
    note: str = ""
    included: bool = True
    dof: float | None = None

    @property
    def is_statistical(self) -> bool:
        """True for the statistical part."""
        return self.name == STATISTICAL

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``stderr`` null when not finite).

        Returns
        -------
        dict
            Statistical part: ``name, stderr, method, dof``; a systematic term: ``name, stderr,
            note, method, included``.
        """
        if self.is_statistical:
            return {"name": self.name, "stderr": _finite_or_none(self.stderr), "method": self.method, "dof": self.dof}
        return {"name": self.name, "stderr": _finite_or_none(self.stderr), "note": self.note, "method": self.method,
                "included": self.included}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> BudgetComponent:
        """Inverse of :meth:`to_dict` (reads older files without ``method``/``included`` too).

        Parameters
        ----------
        d : mapping
            One entry of ``budget["components"]``.

        Returns
        -------
        BudgetComponent
        """
        note = str(d.get("note", ""))
        included = bool(d.get("included", not note.startswith("not included")))
        dof = d.get("dof")
        return cls(str(d["name"]), _float(d.get("stderr")), str(d.get("method", "")), note, included,
                   None if dof is None else float(dof))


@dataclass(frozen=True)
class Budget:
    """One parameter's error budget: ``Param.budget`` (:func:`pileimg.fit.budget.fit_with_budget`).

    Attributes
    ----------
    components : tuple of BudgetComponent
        The statistical part first, then the systematic terms in the order of
        :data:`pileimg.fit.terms.SYSTEMATIC_TERMS`.
    total_stderr : float
        Quadrature sum of the components (the parameter's unit).
    dof_effective : float or None
        Welch-Satterthwaite degrees of freedom of the total (None: normal, the systematics dominate).
    quantile : float
        The factor of the total in the ci95.
    covariance_stderr : float
        The fitter's covariance-only standard error, for comparison.
    covariance_ci95 : (float, float)
        The covariance-only 95 % interval.
    at_bound : bool
        The parameter is held at a physical bound (``c = 0``; :func:`pileimg.fit.select.bound_wet`).
    unconstrained_value : float or None
        The value before it was held at the bound.
    unconstrained_ci95 : (float, float) or None
        Its interval before.
    """

    components: tuple[BudgetComponent, ...]
    total_stderr: float
    dof_effective: float | None
    quantile: float
    covariance_stderr: float
    covariance_ci95: tuple[float, float]
    at_bound: bool = False
    unconstrained_value: float | None = None
    unconstrained_ci95: tuple[float, float] | None = field(default=None)

    @property
    def statistical(self) -> BudgetComponent:
        """The statistical component."""
        return self.component(STATISTICAL)

    @property
    def systematics(self) -> tuple[BudgetComponent, ...]:
        """The systematic components, in order."""
        return tuple(c for c in self.components if not c.is_statistical)

    @property
    def systematic_stderr(self) -> float:
        """Quadrature sum of the finite systematic components."""
        return math.sqrt(sum(c.stderr**2 for c in self.systematics if math.isfinite(c.stderr)))

    @property
    def names(self) -> tuple[str, ...]:
        """The components' names, in order."""
        return tuple(c.name for c in self.components)

    @property
    def largest(self) -> str:
        """Name of the largest component (non-finite ones count as smallest)."""
        sizes = [c.stderr if math.isfinite(c.stderr) else -1.0 for c in self.components]
        return self.components[max(range(len(sizes)), key=sizes.__getitem__)].name

    def component(self, name: str) -> BudgetComponent:
        """The component called *name*.

        Parameters
        ----------
        name : str
            ``"statistical"`` or a systematic term's name.

        Returns
        -------
        BudgetComponent

        Raises
        ------
        KeyError
            No component of that name.
        """
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(name)

    def held_at_bound(self, value: float, ci95: tuple[float, float]) -> Budget:
        """This budget for a parameter moved to a physical bound, remembering where it was.

        Parameters
        ----------
        value : float
            The unconstrained value.
        ci95 : (float, float)
            Its unconstrained interval.

        Returns
        -------
        Budget
        """
        return replace(self, at_bound=True, unconstrained_value=float(value),
                       unconstrained_ci95=(float(ci95[0]), float(ci95[1])))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form (``Param.to_dict()["budget"]``).

        Returns
        -------
        dict
            ``components`` (list of dicts), ``total_stderr``, ``dof_effective``, ``quantile``,
            ``largest``, ``covariance_stderr``, ``covariance_ci95``; plus ``at_bound``,
            ``unconstrained_value``, ``unconstrained_ci95`` for a parameter held at a bound.
        """
        d: dict[str, Any] = {
            "components": [c.to_dict() for c in self.components],
            "total_stderr": _finite_or_none(self.total_stderr), "dof_effective": self.dof_effective,
            "quantile": self.quantile, "largest": self.largest,
            "covariance_stderr": _finite_or_none(self.covariance_stderr),
            "covariance_ci95": [_finite_or_none(v) for v in self.covariance_ci95],
        }
        if self.at_bound:
            d.update({"at_bound": True, "unconstrained_value": self.unconstrained_value,
                      "unconstrained_ci95": None if self.unconstrained_ci95 is None else list(self.unconstrained_ci95)})
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Budget:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : mapping
            As written by :meth:`to_dict`.

        Returns
        -------
        Budget
        """
        cov = d.get("covariance_ci95") or [None, None]
        unc = d.get("unconstrained_ci95")
        dof = d.get("dof_effective")
        return cls(
            components=tuple(BudgetComponent.from_dict(c) for c in d.get("components", [])),
            total_stderr=_float(d.get("total_stderr")), dof_effective=None if dof is None else float(dof),
            quantile=_float(d.get("quantile")), covariance_stderr=_float(d.get("covariance_stderr")),
            covariance_ci95=(_float(cov[0]), _float(cov[1])), at_bound=bool(d.get("at_bound", False)),
            unconstrained_value=None if d.get("unconstrained_value") is None else float(d["unconstrained_value"]),
            unconstrained_ci95=None if unc is None else (_float(unc[0]), _float(unc[1])),
        )


def thinning_note(thinning: Mapping[str, Any]) -> str:
    """The frames a thinned budget was measured on, in words (``info["budget"]["thinning"]``).

    Parameters
    ----------
    thinning : mapping
        ``{"max_frames": m, "samples": {sample: {"frames": n, "every": k, "used": n_kept}}}``
        (:func:`pileimg.fit.budget.thin_frames`).

    Returns
    -------
    str
        ``"heap: every 5 of 1000 frames, 200 used"``, one entry per thinned sample.
    """
    return ", ".join(f"{name}: every {v['every']} of {v['frames']} frames, {v['used']} used"
                     for name, v in thinning["samples"].items())
