"""Error budget of a tail fit: a statistical part that respects correlated residuals, plus systematics.

The covariance of :func:`pileimg.fit.fit_tail` assumes independent residuals. Along a measured
profile they are not (grain texture, blur, codec blocks), and the frames of one heap repeat nearly
the same measurement. :func:`fit_with_budget` therefore replaces it, for the shared parameters, by
the quadrature sum of

* the **statistical** part (:func:`pileimg.fit.terms.statistical_part`: a jackknife over heaps, or
  a bias-reduced h-block cluster sandwich), and
* the **systematic** terms of :data:`pileimg.fit.terms.SYSTEMATIC_TERMS` (base line, px/cm, the
  h-window at the foot and at the apex, left/right, edge method), each measured by one function on
  a shared :class:`~pileimg.fit.terms.BudgetContext` from what the measurement chain knows
  (:class:`~pileimg.fit.uncertainty.Systematics`).

Each shared parameter gets a typed :class:`~pileimg.fit.uncertainty.Budget` (``Param.budget``).
The total ci95 uses Student t with the Welch-Satterthwaite effective degrees of freedom (normal
when the systematics dominate). The cost is linear in the number of points and profiles
(``pileimg.fit._sandwich``).

Besides, :func:`~pileimg.fit.outliers.drop_outliers` removes stray points (far from the wet fit)
before fitting.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import replace
from typing import Any

import numpy as np
from scipy.special import stdtrit

from pileimg.errors import InputError
from pileimg.fit._threads import single_blas_thread
from pileimg.fit.api import fit_profiles
from pileimg.fit.result import FitResult, Param
from pileimg.fit.terms import SHARED_PARAMS, SYSTEMATIC_TERMS, BudgetContext, StatisticalPart
from pileimg.fit.uncertainty import STATISTICAL, Budget, BudgetComponent, BudgetTerm, Systematics
from pileimg.profiles import ProfileTable
from pileimg.progress import Progress, report

__all__ = ["fit_with_budget"]

log = logging.getLogger(__name__)

def _param_budget(name: str, p: Param, stat: StatisticalPart, terms: list[BudgetTerm]) -> Budget:
    """One parameter's budget from the statistical part and the terms."""
    s_stat = stat.sigma.get(name, math.nan)
    comps = [BudgetComponent(STATISTICAL, s_stat, stat.method, dof=stat.dof)]
    comps += [BudgetComponent(t.name, float(t.sigma.get(name, 0.0)), t.method, t.note, t.included) for t in terms]
    s_sys2 = sum(c.stderr**2 for c in comps[1:] if math.isfinite(c.stderr))
    total = math.sqrt(s_stat**2 + s_sys2) if math.isfinite(s_stat) else math.nan
    # Welch-Satterthwaite: only the statistical part has finite degrees of freedom.
    nu = total**4 / (s_stat**4 / stat.dof) if math.isfinite(total) and s_stat > 0 else math.inf
    q = float(stdtrit(min(nu, 1e6), 0.975))
    return Budget(tuple(comps), total, nu if math.isfinite(nu) else None, q, p.stderr, (p.ci95[0], p.ci95[1]))


def _scatter_flag(fit: FitResult, limit: float | None) -> str | None:
    """A flag when the profiles scatter about the fitted curve by more than *limit* (RMS)."""
    if limit is None or not fit.n_points:
        return None
    rms = float(np.sqrt(np.mean(np.square(fit.residuals))))
    if not rms > limit:
        return None
    unit = fit.units.get("l_e", "")
    return (f"the profiles scatter about the fitted curve by {rms:.3g} {unit} RMS, more than {limit:.3g} {unit}: "
            "the surface extraction has probably gone wrong (tilt, stray edges); these numbers are not reliable")


def fit_with_budget(
    table: ProfileTable, *, model: str = "dry", systematics: Systematics | None = None,
    progress: Progress | None = None, **kw: Any
) -> FitResult:
    """Fit a profile table and replace the covariance ci95 of the shared parameters by the total budget.

    Parameters
    ----------
    table : ProfileTable
        Profiles (length unit of the table); the ``sample`` column names the independent heaps.
    model : {"dry", "wet"}
    systematics : Systematics, optional
        The measurement chain's systematic uncertainties (default: none known; the h-window
        sensitivity is always measured). Its ``hmin`` is the fit's when ``hmin`` is not given, and
        a fit scattering by more than its ``rms_limit`` is flagged (``info["flags"]``).
    progress : callable, optional
        :data:`pileimg.progress.Progress` callback: stage ``"budget:<model>"``, one unit per term.
    **kw
        Passed to :func:`pileimg.fit.fit_profiles` (``grain_size``, ``hmin``, ``eta``, ``gamma``, ...;
        ``fit_h0``, ``by`` and ``bootstrap`` are not supported here).

    Returns
    -------
    FitResult
        ``params[name].stderr`` and ``.ci95`` are the totals; ``.budget`` (:class:`Budget`) lists the
        components (standard uncertainties, unit of the parameter) and the covariance-only interval.

    Raises
    ------
    InputError
        An unsupported option, or bad input to the fit.
    """
    for bad in ("fit_h0", "by", "bootstrap"):
        if kw.get(bad):
            raise InputError(f"fit_with_budget does not support {bad}")
    known = systematics or Systematics()
    if kw.get("hmin") is None and known.hmin is not None:
        kw = {**kw, "hmin": known.hmin}
    with single_blas_thread():
        return _fit_with_budget(table, model, known, progress, kw)


def _fit_with_budget(table: ProfileTable, model: str, known: Systematics, progress: Progress | None,
                     kw: dict[str, Any]) -> FitResult:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_profiles(table, model=model, **kw)
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=3)
    assert isinstance(fit, FitResult)
    stage, total = f"budget:{model}", 1 + len(SYSTEMATIC_TERMS)
    report(progress, stage, 0, total)
    ctx = BudgetContext(table, fit, model, dict(kw), known)
    stat = ctx.statistical()
    report(progress, stage, 1, total)
    terms: list[BudgetTerm] = []
    for i, (name, measure) in enumerate(SYSTEMATIC_TERMS):
        term = measure(ctx)
        assert term.name == name, f"{measure.__name__} measured {term.name!r}, listed as {name!r}"
        terms.append(term)
        report(progress, stage, 2 + i, total)
    params = dict(fit.params)
    for k, p in fit.params.items():
        if k not in SHARED_PARAMS or p.fixed:
            continue
        budget = _param_budget(k, p, stat, terms)
        q, s = budget.quantile, budget.total_stderr
        params[k] = replace(p, stderr=s, ci95=(p.value - q * s, p.value + q * s), budget=budget)
    info = dict(fit.info)
    info["budget"] = {"statistical": {"method": stat.method, "dof": stat.dof, **stat.detail},
                      "systematics": known.to_dict()}
    flags = [f"budget: the {t.name} term could not be measured ({t.note})" for t in terms if t.failed]
    scatter = _scatter_flag(fit, known.rms_limit)
    if scatter is not None:
        log.warning(scatter)
        flags.append(scatter)
    if flags:
        info["flags"] = [*info.get("flags", []), *flags]
    return replace(fit, params=params, info=info, method=f"{fit.method}+budget")
