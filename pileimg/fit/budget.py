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

Frames that repeat each other. A long video of one heap gives thousands of profiles that measure
nearly the same surface: the statistical part already counts them once per height block, so the
budget of a sample with more than :data:`BUDGET_MAX_FRAMES` frames is measured on every k-th of
its frames (the smallest odd k that leaves at most that many, odd so that the fields of an
interlaced video alternate; both sides of a frame kept), while the
values, the per-frame ``h_m`` and the residuals stay those of the fit of every frame. On the
1000- and 3000-frame videos of ``benchmarks/video_scaling.py`` the total uncertainties of gamma
and l_e measured on every 5th and every 15th frame are within 2 % of those measured on all of
them (docs/calibration.md); where frames are independent measurements, the thinned budget is
that of fewer frames, so wider. ``info["budget"]["thinning"]`` records what was used.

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
import pandas as pd
from scipy.special import stdtrit

from pileimg.errors import FitError, InputError
from pileimg.fit._threads import single_blas_thread
from pileimg.fit.api import fit_profiles
from pileimg.fit.result import FitResult, Param
from pileimg.fit.terms import SHARED_PARAMS, SYSTEMATIC_TERMS, BudgetContext, StatisticalPart
from pileimg.fit.uncertainty import STATISTICAL, Budget, BudgetComponent, BudgetTerm, Systematics, thinning_note
from pileimg.profiles import ProfileTable
from pileimg.progress import Progress, report

__all__ = ["fit_with_budget", "thin_frames", "BUDGET_MAX_FRAMES"]

log = logging.getLogger(__name__)

#: Frames of one sample above which the budget is measured on every k-th frame (module docstring).
BUDGET_MAX_FRAMES = 200


def _odd_step(n: np.ndarray, max_frames: int) -> np.ndarray:
    """The smallest odd step that leaves at most *max_frames* of *n* frames (1 where none need leaving out).

    Odd, so that the frames kept alternate between the two fields of an interlaced video (their
    times alternate) instead of all falling on one of them.
    """
    k = -(-n // max_frames)
    return np.where(k > 1, k | 1, 1)


def thin_frames(table: ProfileTable, *, max_frames: int) -> tuple[ProfileTable, dict[str, Any] | None]:
    """Every k-th frame of each sample that has more than *max_frames* frames (k the smallest odd step).

    Parameters
    ----------
    table : ProfileTable
        Profiles; a frame is one ``(sample, time)``, both its sides.
    max_frames : int
        Most frames kept per sample (at least 1).

    Returns
    -------
    table : ProfileTable
        The kept frames' rows (the table itself when no sample has more than *max_frames*).
    thinning : dict or None
        ``{"max_frames": m, "samples": {sample: {"frames": n, "every": k, "used": n_kept}}}`` for the
        thinned samples; None when nothing was left out.

    Raises
    ------
    InputError
        ``max_frames`` below 1.
    """
    if max_frames < 1:
        raise InputError(f"max_frames must be at least 1, got {max_frames}")
    df = table.data
    frames = df[["sample", "time"]].drop_duplicates().sort_values(["sample", "time"], kind="stable")
    by_sample = frames.groupby("sample", observed=True, sort=False)
    n = by_sample["time"].transform("size").to_numpy()
    if not len(n) or int(n.max()) <= max_frames:
        return table, None
    every = _odd_step(n, max_frames)
    kept = frames[by_sample.cumcount().to_numpy() % every == 0]
    rows = pd.MultiIndex.from_frame(df[["sample", "time"]]).isin(pd.MultiIndex.from_frame(kept))
    sizes = by_sample.size()
    samples = {str(sample): {"frames": int(size), "every": int(k), "used": -(-int(size) // int(k))}
               for sample, size, k in zip(sizes.index, sizes.to_numpy(), _odd_step(sizes.to_numpy(), max_frames))
               if k > 1}
    return ProfileTable(df[rows].reset_index(drop=True), table.meta), {"max_frames": int(max_frames), "samples": samples}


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
    progress: Progress | None = None, budget_frames: int | None = BUDGET_MAX_FRAMES, **kw: Any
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
    budget_frames : int or None
        A sample with more frames has its budget measured on every k-th frame
        (:func:`thin_frames`, module docstring); None: on every frame.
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
        return _fit_with_budget(table, model, known, progress, budget_frames, kw)


def _measured_on(table: ProfileTable, fit: FitResult, model: str, budget_frames: int | None,
                 kw: dict[str, Any]) -> tuple[ProfileTable, FitResult, dict[str, Any] | None]:
    """The table and fit the budget is measured on: every frame, or every k-th (:func:`thin_frames`)."""
    if budget_frames is None:
        return table, fit, None
    thin, thinning = thin_frames(table, max_frames=budget_frames)
    if thinning is None:
        return table, fit, None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the fit of every frame has raised its own
        try:
            thin_fit = fit_profiles(thin, model=model, **kw)
        except (InputError, FitError) as exc:
            log.info("budget: the fit of every k-th frame failed (%s); measured on every frame", exc)
            return table, fit, None
    assert isinstance(thin_fit, FitResult)
    log.info("budget:%s measured on every k-th frame of the samples with more than %d frames: %s", model,
             budget_frames, thinning_note(thinning))
    return thin, thin_fit, thinning


def _fit_with_budget(table: ProfileTable, model: str, known: Systematics, progress: Progress | None,
                     budget_frames: int | None, kw: dict[str, Any]) -> FitResult:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_profiles(table, model=model, **kw)
    for w in caught:
        warnings.warn(w.message, w.category, stacklevel=3)
    assert isinstance(fit, FitResult)
    stage, total = f"budget:{model}", 1 + len(SYSTEMATIC_TERMS)
    report(progress, stage, 0, total)
    measured_table, measured_fit, thinning = _measured_on(table, fit, model, budget_frames, kw)
    ctx = BudgetContext(measured_table, measured_fit, model, dict(kw), known)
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
                      "systematics": known.to_dict(), "thinning": thinning}
    flags = [f"budget: the {t.name} term could not be measured ({t.note})" for t in terms if t.failed]
    scatter = _scatter_flag(fit, known.rms_limit)
    if scatter is not None:
        log.warning(scatter)
        flags.append(scatter)
    if flags:
        info["flags"] = [*info.get("flags", []), *flags]
    return replace(fit, params=params, info=info, method=f"{fit.method}+budget")
