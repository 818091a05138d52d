"""The result of a tail fit: parameters with uncertainties, goodness of fit, JSON round trip."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike, NDArray

from pileimg.errors import InputError
from pileimg.io.files import read_text
from pileimg.fit.uncertainty import Budget, thinning_note
from pileimg.io.atomic import jsonable, write_text_atomic
from pileimg.models import x_of_h_coef

__all__ = ["Param", "FitResult", "UncertaintyWarning", "FitWarning"]

_FORMAT = "pileimg-fitresult/1"


class FitWarning(UserWarning):
    """A fit that ran but whose result needs care (e.g. a fitted overhang inside the data)."""


class UncertaintyWarning(FitWarning):
    """Uncertainties could not be estimated (no degrees of freedom, or a singular covariance)."""


def _num(v: float | None) -> float | None:
    """JSON has no NaN: map non-finite numbers to ``None``."""
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def _unnum(v: float | None) -> float:
    return math.nan if v is None else float(v)


@dataclass(frozen=True)
class Param:
    """One fitted or derived parameter.

    Attributes
    ----------
    name : str
        ``gamma``, ``theta_deg``, ``l_e``, ``r``, ``c``, ``c_prime``, ``h0`` or ``h_m`` /
        ``h_m[<profile>]``.
    value, stderr : float
        Estimate and its standard error (NaN when it cannot be estimated).
    ci95 : tuple of float
        95 % confidence interval ``(lo, hi)``.
    fixed : bool
        Held fixed (not fitted), e.g. ``gamma`` with ``gamma=...``.
    budget : Budget, optional
        Error budget (:func:`pileimg.fit.budget.fit_with_budget`): its components, the total, the
        largest item and the covariance-only interval. When present, ``stderr`` and ``ci95`` are
        the totals.
    """

    name: str
    value: float
    stderr: float = math.nan
    ci95: tuple[float, float] = (math.nan, math.nan)
    fixed: bool = False
    budget: Budget | None = None

    def __repr__(self) -> str:
        """One line: the value with its (total) uncertainty and ci95, not the budget's dump."""
        from pileimg.notebook import param_repr

        return param_repr(self)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of the parameter; NaN is written as null.

        Returns
        -------
        dict
            ``{"value", "stderr", "ci95": [lo, hi]}``, plus ``"fixed": true`` when fixed and
            ``"budget"`` when there is an error budget.
        """
        d: dict[str, Any] = {
            "value": _num(self.value),
            "stderr": _num(self.stderr),
            "ci95": [_num(self.ci95[0]), _num(self.ci95[1])],
        }
        if self.fixed:
            d["fixed"] = True
        if self.budget is not None:
            d["budget"] = jsonable(self.budget.to_dict())
        return d

    @classmethod
    def from_dict(cls, name: str, d: dict[str, Any]) -> Param:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        name : str
            Parameter name (``gamma``, ``l_e``, ``h_m[<profile>]`` ...).
        d : dict
            As written by :meth:`to_dict` (null for NaN).

        Returns
        -------
        Param
        """
        lo, hi = d.get("ci95", [None, None])
        budget = d.get("budget")
        return cls(name, _unnum(d.get("value")), _unnum(d.get("stderr")), (_unnum(lo), _unnum(hi)),
                   bool(d.get("fixed", False)), None if budget is None else Budget.from_dict(budget))


@dataclass
class FitResult:
    """Result of :func:`pileimg.fit.fit_tail` / :func:`pileimg.fit.fit_profiles`.

    The model is kept in its linear form ``x = A_g + B s + C s**2 + D ln s`` with
    ``s = h - h0`` and one offset ``A_g`` per profile ``g``; ``params`` holds the
    physical parameters derived from it (``gamma = -1/B``, ``l_e = -D``, ``c = -C/B``,
    ``h_m`` per profile) with delta-method (or bootstrap) uncertainties.

    Attributes
    ----------
    model : str
        ``"dry"`` or ``"wet"``.
    method : str
        ``"linear"``, ``"odr"`` or ``"nls"`` (``+bootstrap`` when the uncertainties are bootstrapped).
    params : dict of str to Param
        Parameters, in a fixed order.
    coef : dict
        Linear coefficients ``{"A": [per profile], "B", "C", "D", "h0"}``.
    groups : list of str
        Profile labels, in the order of ``coef["A"]``.
    residuals : ndarray, shape (n,)
        ``x - x_model`` at the fitted points (length unit).
    chi2 : float
        Weighted sum of squared residuals (``sum(((x - x_model)/sigma)**2)``; sigma = 1 if not given).
    dof : int
        ``n_points - n_fitted``.
    n_points : int
        Points used in the fit (after ``hmin``).
    runtime_s : float
        Wall time of the fit (s).
    units : dict of str to str
        Unit of each parameter and of ``h``/``x``.
    absolute_sigma : bool
        ``sigma`` was given and taken as the absolute x-uncertainty (covariance not rescaled).
    n_fitted : int
        Number of fitted quantities (shared coefficients, one offset per profile, and the noise
        level when it is estimated); the ``k`` of :attr:`aic` and :attr:`bic`.
    loglike : float
        Gaussian log-likelihood of the residuals at the optimum (NaN when not available).
    info : dict
        Options and diagnostics (``gamma_fixed``, ``eta``, ``grain_size``, ``hmin``,
        ``n_dropped``, ``overhang``, ``warnings``, bootstrap settings, ...).
    fitted_h : ndarray, shape (n,), optional
        Heights of the fitted points (after ``hmin``), in the order of ``residuals``.
    fitted_group : ndarray of int, shape (n,), optional
        Index into ``groups`` of each fitted point.
    selection : dict, optional
        The dry/wet verdict of :func:`pileimg.fit.select.select_model` (``chosen``, ``criterion``,
        ``evidence``, ``reasons``) when this result is the chosen one of ``--model auto``.
    """

    model: str
    method: str
    params: dict[str, Param]
    coef: dict[str, Any]
    groups: list[str]
    residuals: NDArray[np.float64]
    chi2: float
    dof: int
    n_points: int
    runtime_s: float
    units: dict[str, str]
    absolute_sigma: bool = False
    n_fitted: int = 0
    loglike: float = math.nan
    info: dict[str, Any] = field(default_factory=dict)
    fitted_h: NDArray[np.float64] | None = None
    fitted_group: NDArray[np.intp] | None = None
    selection: dict[str, Any] | None = None

    # --- goodness of fit -------------------------------------------------------------------
    @property
    def redchi(self) -> float:
        """Reduced chi-square ``chi2 / dof`` (NaN when ``dof <= 0``)."""
        return self.chi2 / self.dof if self.dof > 0 else math.nan

    @property
    def aic(self) -> float:
        """Akaike information criterion ``-2 ln L + 2 k`` (Gaussian likelihood, ``k`` fitted parameters
        plus the noise level when it is estimated)."""
        return -2.0 * self.loglike + 2.0 * self.n_fitted

    @property
    def bic(self) -> float:
        """Bayesian information criterion ``-2 ln L + k ln n``."""
        return -2.0 * self.loglike + self.n_fitted * math.log(max(self.n_points, 1))

    @property
    def h_m(self) -> dict[str, float]:
        """Apex height ``h_m`` of each profile (label -> value, length unit, above the origin ``h0``)."""
        if len(self.groups) == 1:
            return {self.groups[0]: self.params["h_m"].value}
        return {g: self.params[f"h_m[{g}]"].value for g in self.groups}

    def __getitem__(self, name: str) -> Param:
        return self.params[name]

    # --- prediction ------------------------------------------------------------------------
    def predict_x(self, h: ArrayLike, *, group: str | int | None = None) -> NDArray[np.float64]:
        """Model ``x(h)`` of one profile at heights ``h`` (same origin as the fitted data).

        Parameters
        ----------
        h : array_like
            Heights (length unit), ``h > h0``.
        group : str or int, optional
            Profile label (see ``groups``) or index; needed when several profiles were fitted.

        Returns
        -------
        ndarray
            Distances ``x`` from the apex axis (length unit), shape of ``h``.
        """
        if group is None:
            if len(self.groups) != 1:
                raise InputError(f"predict_x: give group=, one of {self.groups[:5]}{'...' if len(self.groups) > 5 else ''}")
            gi = 0
        elif isinstance(group, (int, np.integer)):
            gi = int(group)
        else:
            if group not in self.groups:
                raise InputError(f"predict_x: unknown group {group!r}")
            gi = self.groups.index(group)
        s = np.asarray(h, dtype=float) - float(self.coef.get("h0", 0.0))
        if np.any(~(s > 0.0)):
            raise InputError("predict_x: heights must lie above the origin h0")
        c = self.coef
        return x_of_h_coef(s, float(c["A"][gi]), float(c["B"]), float(c["C"]), float(c["D"]))

    def residual_table(self) -> pd.DataFrame:
        """Residuals ``x - x_model`` of the fitted points, one row per point.

        Returns
        -------
        pandas.DataFrame
            Columns ``profile`` (label), ``h`` and ``residual`` (length unit), ``n_points`` rows
            in the order of ``residuals``.
        """
        n = np.asarray(self.residuals).size
        h = np.full(n, np.nan) if self.fitted_h is None else np.asarray(self.fitted_h, dtype=float)
        g = np.zeros(n, dtype=np.intp) if self.fitted_group is None else np.asarray(self.fitted_group, dtype=np.intp)
        labels = np.asarray(self.groups, dtype=object)[g] if self.groups else np.full(n, "", dtype=object)
        return pd.DataFrame({"profile": labels, "h": h, "residual": np.asarray(self.residuals, dtype=float)})

    # --- output ----------------------------------------------------------------------------
    def summary(self) -> dict[str, Any]:
        """The ``pileimg fit --json`` document (JSON-ready; NaN written as null).

        Returns
        -------
        dict
            ``model``, ``params`` (name -> :meth:`Param.to_dict`), ``units``, ``n_points``,
            ``n_profiles``, ``profiles``, ``method``, ``runtime_s``, ``chi2``, ``dof``,
            ``redchi``, ``aic``, ``bic``, ``absolute_sigma``, ``info`` and, when set, ``selection``.
        """
        return {
            "model": self.model,
            "params": {k: p.to_dict() for k, p in self.params.items()},
            "units": dict(self.units),
            "n_points": int(self.n_points),
            "n_profiles": len(self.groups),
            "profiles": list(self.groups),
            "method": self.method,
            "runtime_s": float(self.runtime_s),
            "chi2": _num(self.chi2),
            "dof": int(self.dof),
            "redchi": _num(self.redchi),
            "aic": _num(self.aic),
            "bic": _num(self.bic),
            "absolute_sigma": bool(self.absolute_sigma),
            "info": jsonable(self.info),
            **({"selection": jsonable(self.selection)} if self.selection is not None else {}),
        }

    def report(self) -> str:
        """A human-readable multi-line report: verdict, parameters rounded to their uncertainty, budget, goodness of fit.

        Returns
        -------
        str
            The report, lines separated by ``"\\n"``, in the manner of lmfit's ``fit_report``.
        """
        from pileimg.fit.rounding import round_to_uncertainty

        lines = [f"[[Tail fit: {self.model} model, method {self.method}]]"]
        if self.selection is not None:
            lines.append(f"    verdict    = {self.selection.get('reasons', self.selection.get('chosen'))}")
        lines += [
            f"    points     = {self.n_points} in {len(self.groups)} profile(s); dof = {self.dof}",
            f"    chi-square = {self.chi2:.6g}; reduced = {self.redchi:.6g}",
            f"    AIC = {self.aic:.6g}; BIC = {self.bic:.6g} (assume independent residuals)",
            f"    runtime    = {self.runtime_s * 1e3:.3g} ms",
            "[[Parameters]]",
        ]
        width = max(len(k) for k in self.params) if self.params else 4
        for k, p in self.params.items():
            unit = self.units.get(k.split("[")[0], "")
            unit = "" if unit == "1" else unit
            if p.fixed:
                lines.append(f"    {k:<{width}} = {p.value:.8g} (fixed) {unit}")
                continue
            v, e = round_to_uncertainty(p.value, p.stderr)
            lo, hi = round_to_uncertainty(p.ci95[0], p.stderr)[0], round_to_uncertainty(p.ci95[1], p.stderr)[0]
            rel = abs(p.stderr / p.value) * 100 if p.value != 0 and math.isfinite(p.stderr) else math.nan
            tag = " (total)" if p.budget is not None else ""
            if p.budget is not None and p.budget.at_bound:
                tag += " (at the bound c >= 0)"
            lines.append(f"    {k:<{width}} = {v} +/- {e} ({rel:.2g}%) ci95 [{lo}, {hi}] {unit}{tag}".rstrip())
        budgeted = [(k, p.budget) for k, p in self.params.items() if p.budget is not None]
        if budgeted:
            lines.append("[[Error budget]] (standard uncertainties)")
            names = budgeted[0][1].names
            lines.append("    " + f"{'':<{width}}  " + "  ".join(f"{n:>17}" for n in names) + f"  {'total':>12}")
            for k, b in budgeted:
                comp = {c.name: c.stderr for c in b.components}
                cells = "  ".join(f"{_g(comp.get(n)):>17}" for n in names)
                lines.append(f"    {k:<{width}}  {cells}  {_g(b.total_stderr):>12}")
            st = budgeted[0][1].statistical
            lines.append(f"    statistical part: {st.method} (dof {_g(st.dof)})")
            thinning = (self.info.get("budget") or {}).get("thinning")
            if thinning:
                lines.append(f"    budget measured on every k-th frame of a sample with more than {thinning['max_frames']} "
                             f"({thinning_note(thinning)})")
        for w in self.info.get("warnings", []):
            lines.append(f"    warning: {w}")
        for f in self.info.get("flags", []):
            lines.append(f"    note: {f}")
        return "\n".join(lines)

    def to_json(self) -> str:
        """Serialise everything needed to rebuild the result (including residuals).

        Returns
        -------
        str
            A JSON document (format ``pileimg-fitresult/1``); :meth:`from_json` reads it back.
        """
        doc = {
            "format": _FORMAT,
            **self.summary(),
            "coef": jsonable(self.coef),
            "groups": list(self.groups),
            "residuals": [float(v) for v in np.asarray(self.residuals, dtype=float)],
            "fitted_h": None if self.fitted_h is None else [float(v) for v in np.asarray(self.fitted_h, dtype=float)],
            "fitted_group": None if self.fitted_group is None else [int(v) for v in np.asarray(self.fitted_group)],
            "chi2_exact": float(self.chi2),
            "n_fitted": int(self.n_fitted),
            "loglike": _num(self.loglike),
        }
        return json.dumps(doc, allow_nan=False)

    @classmethod
    def from_json(cls, text: str) -> FitResult:
        """Inverse of :meth:`to_json`.

        Parameters
        ----------
        text : str
            The JSON document.

        Returns
        -------
        FitResult

        Raises
        ------
        InputError
            Not JSON, or not a FitResult document.
        """
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(f"not a FitResult JSON document ({exc})") from exc
        if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
            raise InputError(f"not a FitResult JSON document (format {doc.get('format') if isinstance(doc, dict) else None!r})")
        return cls(
            model=doc["model"],
            method=doc["method"],
            params={k: Param.from_dict(k, v) for k, v in doc["params"].items()},
            coef=doc["coef"],
            groups=list(doc["groups"]),
            residuals=np.asarray(doc["residuals"], dtype=float),
            chi2=float(doc["chi2_exact"]),
            dof=int(doc["dof"]),
            n_points=int(doc["n_points"]),
            runtime_s=float(doc["runtime_s"]),
            units=dict(doc["units"]),
            absolute_sigma=bool(doc["absolute_sigma"]),
            n_fitted=int(doc["n_fitted"]),
            loglike=_unnum(doc.get("loglike")),
            info=doc.get("info", {}),
            fitted_h=None if doc.get("fitted_h") is None else np.asarray(doc["fitted_h"], dtype=float),
            fitted_group=None if doc.get("fitted_group") is None else np.asarray(doc["fitted_group"], dtype=np.intp),
            selection=doc.get("selection"),
        )

    def __repr__(self) -> str:
        """One line: the verdict and the main parameters with their total uncertainty (the CLI's closing line)."""
        from pileimg.notebook import fit_repr

        return fit_repr(self)

    def _repr_html_(self) -> str:
        """Jupyter's view: the summary box and the error-budget table (as in the HTML report)."""
        from pileimg.notebook import fit_html

        return fit_html(self)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write :meth:`to_json` to *path* atomically.

        Parameters
        ----------
        path : str or os.PathLike
            File to write (conventionally ``fit.json``).

        Returns
        -------
        pathlib.Path
            The path written.
        """
        return write_text_atomic(path, self.to_json() + "\n")

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FitResult:
        """Read a result written by :meth:`save`.

        Parameters
        ----------
        path : str or os.PathLike
            The JSON file.

        Returns
        -------
        FitResult
        """
        return cls.from_json(read_text(path))


def _g(v: Any) -> str:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return "-"
    return f"{f:.2g}" if math.isfinite(f) else "-"
