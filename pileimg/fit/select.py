"""The dry/wet verdict (``--model auto``): a Wald test of ``c > 0`` with the total uncertainty, and a floor.

Both models are fitted with their error budgets (:func:`pileimg.fit.budget.fit_with_budget`).
The heap is called **wet** only when

1. ``z = c / sigma_c > Z_CRIT`` (:data:`Z_CRIT`), where ``sigma_c`` is the *total* standard
   uncertainty of ``c``: its statistical part counts correlated residuals (h-block sandwich or
   heaps resampled), so ``z`` is not inflated by the thousands of nearly repeated points that
   fool AIC; its systematic part covers what the measurement chain can fake; and
2. the wet term's largest effect on ``x``, ``max c (h + h_m) = 2 c h_m``, reaches the systematic
   floor ``max(FLOOR_MIN, 1.96 * sigma_c,sys * 2 h_m)`` (:data:`FLOOR_MIN`).

Otherwise it is **dry**. ``c`` is a physical non-negative quantity (``c = (sqrt 3 / 2) c' eta``):
the wet result reported for a fitted ``c < 0`` is held at the bound ``c = 0`` (the dry curve),
with ``ci95 = [0, 1.96 sigma_c]`` and ``budget.at_bound``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, overload

import numpy as np

from pileimg.fit.api import fit_profiles
from pileimg.fit.budget import fit_with_budget
from pileimg.fit.uncertainty import Systematics
from pileimg.fit.result import FitResult, Param
from pileimg.profiles import ProfileTable
from pileimg.progress import Progress, report

__all__ = ["select_model", "fit_wet", "bound_wet", "physics_flags", "Z_CRIT", "FLOOR_MIN", "CRITERION"]

#: One-sided threshold of ``c / sigma_c,total`` for a wet verdict.
Z_CRIT = 3.0
#: Smallest wet effect ``max c (h + h_m)`` ever called wet.
FLOOR_MIN = 0.02
CRITERION = (f"Wald test of c > 0 with the total uncertainty (statistical part robust to correlated residuals, "
             f"plus systematics): wet iff c / sigma_c > {Z_CRIT:g} and max c (h + h_m) >= the systematic floor "
             f"max({FLOOR_MIN:g}, 1.96 sigma_c,sys * 2 h_m)")


def _sys_sigma(p: Param) -> float:
    return p.budget.systematic_stderr if p.budget is not None else 0.0


def _h_m_max(fit: FitResult) -> float:
    vals = [v for v in fit.h_m.values() if math.isfinite(v)]
    return float(max(vals)) if vals else float(np.max(fit.fitted_h)) if fit.fitted_h is not None else math.nan


def bound_wet(wet: FitResult, dry: FitResult) -> FitResult:
    """The wet result held at the physical bound ``c >= 0``.

    For ``c >= 0`` it is *wet*, its ci95 cut at 0. For ``c < 0`` the constrained optimum is the dry
    curve (``c = 0``): the dry fit's parameters, plus ``c = 0`` with ``ci95 = [0, q sigma_c]``
    (``q`` and ``sigma_c`` of the unconstrained wet budget) and ``at_bound`` recorded.

    Parameters
    ----------
    wet : FitResult
        The unconstrained wet fit (eq. (6)), with its budget.
    dry : FitResult
        The dry fit (eq. (3)) of the same table, with its budget.

    Returns
    -------
    FitResult
        *wet* itself when it has no ``c`` or its ci95 lies in ``c >= 0``; *wet* with the ci95
        cut at 0 when only the interval crosses 0; else the dry parameters with ``model="wet"``
        and ``c = 0``.
    """
    c = wet.params.get("c")
    if c is None:
        return wet
    if c.value >= 0.0:
        if c.ci95[0] >= 0.0:
            return wet
        params = dict(wet.params)
        params["c"] = replace(c, ci95=(0.0, c.ci95[1]))  # the interval ends at the physical bound
        return replace(wet, params=params)
    if c.budget is not None:
        q = c.budget.quantile
    else:  # a covariance interval: its own quantile
        q = (c.ci95[1] - c.value) / c.stderr if c.stderr > 0 and math.isfinite(c.ci95[1]) else 1.96
    budget = c.budget.held_at_bound(c.value, c.ci95) if c.budget is not None else None
    params = dict(dry.params)
    params["c"] = Param("c", 0.0, c.stderr, (0.0, q * c.stderr), budget=budget)
    cp = wet.params.get("c_prime")
    if cp is not None:  # c' = 2 c / (gamma l eta) is at its bound with c
        qp = cp.budget.quantile if cp.budget is not None else q
        params["c_prime"] = Param("c_prime", 0.0, cp.stderr, (0.0, qp * cp.stderr),
                                  budget=cp.budget.held_at_bound(cp.value, cp.ci95) if cp.budget is not None else None)
    info = dict(dry.info)
    info["c_at_bound"] = {"unconstrained_c": c.value}
    return replace(dry, model="wet", params=params, info=info)


def physics_flags(fit: FitResult) -> list[str]:
    """Plain sentences for results a physicist must not quote blindly (``r > 1``, ``c`` at the bound).

    Parameters
    ----------
    fit : FitResult
        A dry or wet fit; a wet one held at ``c >= 0`` by :func:`bound_wet` records
        ``info["c_at_bound"]``.

    Returns
    -------
    list of str
        One sentence per flag raised; empty when none.
    """
    out = []
    r = fit.params.get("r")
    if r is not None and math.isfinite(r.value) and r.value > 1.0:
        out.append(f"r = l / l_e = {r.value:.3g} > 1: r is a trapping probability and cannot exceed 1; the grain size "
                   "or l_e is wrong (the paper's materials give r close to 1/3).")
    at_bound = fit.info.get("c_at_bound")
    if isinstance(at_bound, dict) and at_bound.get("unconstrained_c") is not None:
        out.append(f"The wet fit gave c = {float(at_bound['unconstrained_c']):.3g} < 0, which has no physical meaning "
                   "(c = (sqrt 3/2) c' eta >= 0); c is reported at the bound c = 0.")
    return out


@overload
def fit_wet(table: ProfileTable, *, by: None = ..., **kw: Any) -> FitResult: ...


@overload
def fit_wet(table: ProfileTable, *, by: str, **kw: Any) -> dict[str, FitResult]: ...


def fit_wet(table: ProfileTable, *, by: str | None = None, **kw: Any) -> FitResult | dict[str, FitResult]:
    """The wet fit, eq. (6), held at the physical bound ``c >= 0``: what ``--model wet`` reports.

    Both models are fitted with :func:`pileimg.fit.fit_profiles` (covariance or bootstrap
    intervals; no error budget) and combined by :func:`bound_wet`; :func:`physics_flags` notes a
    ``c`` held at the bound and an ``r > 1``.

    Parameters
    ----------
    table : ProfileTable
        The profiles (length unit of the table).
    by : {None, "sample", "time", "side"}
        Fit each value of this column separately (as :func:`pileimg.fit.fit_profiles`).
    **kw
        Passed to :func:`pileimg.fit.fit_profiles` (``grain_size``, ``hmin``, ``eta``, ``gamma`` ...).

    Returns
    -------
    FitResult or dict of str to FitResult
        The wet result (``model="wet"``) with ``info["flags"]``; with *by*, one per value.
    """
    dry_kw = _dry_options(kw)
    if by is not None:
        wets, drys = fit_profiles(table, model="wet", by=by, **kw), fit_profiles(table, model="dry", by=by, **dry_kw)
        return {k: _flagged(bound_wet(w, drys[k])) for k, w in wets.items()}
    return _flagged(bound_wet(fit_profiles(table, model="wet", **kw), fit_profiles(table, model="dry", **dry_kw)))


def _dry_options(kw: dict[str, Any]) -> dict[str, Any]:
    """The options of a dry fit beside a wet one: without ``eta``, which only sets ``c_prime``."""
    return {k: v for k, v in kw.items() if k != "eta"}


def _flagged(fit: FitResult) -> FitResult:
    info = dict(fit.info)
    info["flags"] = [*info.get("flags", []), *physics_flags(fit)]
    return replace(fit, info=info)


def select_model(
    table: ProfileTable, *, systematics: Systematics | None = None, progress: Progress | None = None, **kw: Any
) -> tuple[FitResult, dict[str, FitResult]]:
    """Fit dry and wet with budgets and choose (module docstring for the criterion).

    Parameters
    ----------
    table : ProfileTable
        The profiles (length unit of the table: cm, px or lattice units); the ``sample``
        column names the independent heaps.
    systematics : Systematics, optional
        Known systematic errors of the measurement chain, for both budgets; default: none
        included (``Systematics()``).
    progress : callable, optional
        :data:`pileimg.progress.Progress` callback: stage ``"fit"``, one unit per model, and each
        model's ``"budget:<model>"`` (:func:`~pileimg.fit.budget.fit_with_budget`).
    **kw
        Passed to :func:`pileimg.fit.budget.fit_with_budget`.

    Returns
    -------
    chosen : FitResult
        The chosen model's result (the wet one held at ``c >= 0``), with ``FitResult.selection``.
    fits : dict
        ``{"dry": FitResult, "wet": FitResult}`` (wet held at the bound), both with the selection.
    """
    report(progress, "fit", 0, 2)
    dry_kw = _dry_options(kw)
    dry = fit_with_budget(table, model="dry", systematics=systematics, progress=progress, **dry_kw)
    report(progress, "fit", 1, 2)
    wet_free = fit_with_budget(table, model="wet", systematics=systematics, progress=progress, **kw)
    report(progress, "fit", 2, 2)
    c = wet_free.params["c"]
    sig = c.stderr
    z = c.value / sig if sig > 0 and math.isfinite(sig) else math.nan
    span = 2.0 * _h_m_max(wet_free)
    effect = c.value * span
    floor = max(FLOOR_MIN, 1.96 * _sys_sigma(c) * span)
    is_wet = bool(math.isfinite(z) and z > Z_CRIT and effect >= floor)
    unit = wet_free.units.get("c", "")
    if is_wet:
        reasons = (f"c = {c.value:.3g} {unit} is {z:.1f} total standard uncertainties above 0 (> {Z_CRIT:g}) and its "
                   f"largest effect on x, max c (h + h_m) = {effect:.3g}, is above the systematic floor {floor:.3g}.")
    elif not math.isfinite(z):
        reasons = "the uncertainty of c could not be estimated; the dry model is kept."
    elif c.value <= 0:
        reasons = (f"the wet fit gives c = {c.value:.3g} {unit} <= 0 (z = {z:.1f}): no wet term; c is held at the "
                   "physical bound c = 0.")
    elif z <= Z_CRIT:
        reasons = (f"c = {c.value:.3g} {unit} is only {z:.1f} total standard uncertainties above 0 (needs > {Z_CRIT:g}): "
                   "the data do not show a wet term beyond their correlated noise and systematics.")
    else:
        reasons = (f"c = {c.value:.3g} {unit} is significant (z = {z:.1f}) but its largest effect on x, "
                   f"max c (h + h_m) = {effect:.3g}, is below the systematic floor {floor:.3g}.")
    chosen = "wet" if is_wet else "dry"
    selection: dict[str, Any] = {
        "chosen": chosen,
        "criterion": CRITERION,
        "evidence": {
            "c": c.value, "c_stderr_total": sig, "c_stderr_systematic": _sys_sigma(c), "z": z, "z_crit": Z_CRIT,
            "max_c_h_plus_h_m": effect, "systematic_floor": floor,
            "aic_dry": dry.aic, "aic_wet": wet_free.aic,
            "delta_aic_naive": dry.aic - wet_free.aic,
            "note": "AIC assumes independent residuals and is shown for reference only",
        },
        "reasons": ("Wet: " if is_wet else "Dry: ") + reasons,
    }
    wet = bound_wet(wet_free, dry)
    out = {}
    for name, f in (("dry", dry), ("wet", wet)):
        info = dict(f.info)
        info["flags"] = [*info.get("flags", []), *physics_flags(f)]
        out[name] = replace(f, selection=selection, info=info)
    return out[chosen], out
