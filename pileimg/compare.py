"""Experiment against simulation: the same fitter on both, side by side, in grain units.

Heights and distances are divided by the grain size ``l`` (cm for experiments,
1 lattice unit for the simulator), so that ``l_e / l``, ``r = l / l_e`` and
``δ(h)/l`` compare directly between centimetres and lattice units.

One data flow
-------------
``analyze`` (experiment), ``simulate`` (simulation) and ``compare`` use the profiles in
one way:

1. **Fit** the profiles as extracted (``profiles.csv``), all jointly: γ, l_e (and c)
   shared, one apex height h_m per profile (:func:`pileimg.fit.fit_profiles`). The free
   h_m is what superposes profiles of a heap grown by a shift, so the fit needs no
   aligned input; ``compare`` never reads ``profiles_aligned.csv``.
2. **Average** δ(h) = x − (h_m − h)/γ with each point's own profile's fitted h_m
   (:func:`pileimg.average.deviation_from_fit`).
3. **Align** (``alignment.csv``, ``profiles_aligned.csv``; :func:`pileimg.align.align_profiles`)
   only to show that the heap grows by a horizontal shift: a diagnostic, no input of 1 or 2.
4. Before 1, points more than :data:`~pileimg.fit.outliers.OUTLIER_MADS` robust sigma from the
   wet fit are dropped from an **experiment** (stray edges of the image chain:
   :func:`pileimg.fit.outliers.drop_outliers`, as ``analyze`` does). A simulation's
   profiles are lattice rows without stray edges, so that stage is left out for it, as
   ``simulate`` leaves it out; ``Comparison.stages`` says which ran.

Two shift algorithms, and why
-----------------------------
The experiment's alignment (:func:`pileimg.align.align_profiles`) solves all shifts jointly
against one smooth common curve (a quadratic on the straight part), because image profiles
have noisy, sub-pixel heights that differ from frame to frame. The simulator's check of
growth by a shift (``sim.measure.shift_collapse``) compares each profile with one reference
on the heights they share, shift = mean difference: lattice profiles sit on the same exact
row heights, so no curve need be modelled, and the comparison can run down into the curved
tail, where a quadratic would not fit. On profiles sharing one height grid the two agree:
the joint least-squares shift against a free common curve *is* the mean difference
(``tests/pileimg/test_compare.py`` checks this on exactly shifted profiles). ``sim`` may
not import ``pileimg``, which keeps ``shift_collapse`` on its side.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import pandas as pd

from pileimg.average import deviation_from_fit
from pileimg.errors import InputError
from pileimg.fit import FitResult, fit_profiles
from pileimg.fit.outliers import OUTLIER_MADS, drop_outliers
from pileimg.fit.uncertainty import Systematics
from pileimg.fit.select import select_model
from pileimg.profiles import ProfileTable

__all__ = ["Comparison", "compare_tables", "normalised_deviation"]

log = logging.getLogger(__name__)

_QUANTITIES = ("gamma", "theta_deg", "l_e_over_l", "r", "c_times_l", "c_prime")
_BUDGET_COLUMNS = ["fit", "parameter", "component", "stderr"]


@dataclass(frozen=True)
class Comparison:
    """Side-by-side fits of an experiment and a simulation.

    Attributes
    ----------
    table : DataFrame
        One row per (model, quantity): ``experiment``, its ci95, ``simulation``, its ci95.
    deviation : DataFrame
        Normalised δ(h)/l against h/l per dataset: columns ``label, h, mean, std, count``.
    fits : dict
        ``{"experiment_dry": FitResult, "simulation_dry": ..., ...}``.
    budget : DataFrame
        Error-budget components (``fit, parameter, component, stderr``); empty unless ``auto``.
    stages : tuple of (str, bool, str)
        ``(stage, ran, why)`` of the stages that depend on the data (``outliers:experiment``...).
    """

    table: pd.DataFrame
    deviation: pd.DataFrame
    fits: dict[str, FitResult]
    budget: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=_BUDGET_COLUMNS))
    stages: tuple[tuple[str, bool, str], ...] = ()

    def __repr__(self) -> str:
        """One line: l_e/l and gamma of experiment and simulation (and the verdicts with ``auto``)."""
        from pileimg.notebook import comparison_repr

        return comparison_repr(self)

    def _repr_html_(self) -> str:
        """Jupyter's view: the experiment-against-simulation table and the error budget."""
        from pileimg.notebook import comparison_html

        return comparison_html(self)


def _quantity(fit: FitResult, name: str, grain: float) -> tuple[float, float, float]:
    def get(key: str, scale: float = 1.0) -> tuple[float, float, float]:
        p = fit.params.get(key)
        if p is None:
            return (math.nan, math.nan, math.nan)
        lo, hi = sorted((p.ci95[0] * scale, p.ci95[1] * scale))
        return (p.value * scale, lo, hi)

    if name == "l_e_over_l":
        return get("l_e", 1.0 / grain)
    if name == "c_times_l":
        return get("c", grain)
    return get(name)


def normalised_deviation(table: ProfileTable, fit: FitResult, *, grain_size: float, n_bins: int = 25) -> pd.DataFrame:
    """δ(h)/l in bins of h/l for every profile of *table*, each with its fitted h_m.

    Parameters
    ----------
    table : ProfileTable
        The profiles the fit was made on (length unit of the table).
    fit : FitResult
        A joint fit of *table* (one h_m per profile).
    grain_size : float
        Grain size l in the table's length unit.
    n_bins : int
        Number of bins over the h range.

    Returns
    -------
    pandas.DataFrame
        Columns ``h`` (bin centre, in l), ``mean``, ``std`` (in l) and ``count``
        (:func:`pileimg.average.deviation_from_fit` with ``scale = grain_size``).
    """
    h = table.data["h"].to_numpy(float) / grain_size
    width = (h.max() - h.min()) / n_bins if h.size else 1.0
    return deviation_from_fit(table, fit, bin_width=max(width, 1e-12), scale=grain_size)


def _drop_experiment_outliers(table: ProfileTable, kw: dict[str, Any]) -> tuple[ProfileTable, tuple[str, bool, str]]:
    """Step 4 of the data flow: the experiment without its stray edges, and the stage's record."""
    clean, n_out = drop_outliers(table, **kw)
    if n_out:
        return clean, ("outliers:experiment", True, f"{n_out} point(s) more than {OUTLIER_MADS:g} robust sigma from "
                                                     "the wet fit dropped (stray edges), as analyze does")
    return clean, ("outliers:experiment", False, f"no point more than {OUTLIER_MADS:g} robust sigma from the wet fit")


def _auto_fits(tables: dict[str, ProfileTable], grains: dict[str, float], exp_systematics: Systematics | None,
               ) -> dict[str, tuple[FitResult, dict[str, FitResult]]]:
    """Both models of each dataset with their error budgets, and the verdict (``select_model``)."""
    selected = {}
    for ds, table in tables.items():
        kw: dict[str, Any] = {"grain_size": grains[ds]}
        known = exp_systematics if ds == "experiment" else None
        if known is not None and known.hmin is not None:
            kw["hmin"] = known.hmin
        selected[ds] = select_model(table, systematics=known, **kw)
    return selected


def _rows(model: str, fits: dict[str, FitResult], grains: dict[str, float], ci95_from: str) -> list[dict[str, Any]]:
    """The rows of one model in :attr:`Comparison.table`."""
    rows: list[dict[str, Any]] = []
    for q in _QUANTITIES:
        if model == "dry" and q in ("c_times_l", "c_prime"):
            continue
        e = _quantity(fits["experiment"], q, grains["experiment"])
        s = _quantity(fits["simulation"], q, grains["simulation"])
        if all(math.isnan(v) for v in (*e, *s)):
            continue
        rows.append({"model": model, "quantity": q, "experiment": e[0], "experiment_ci95_low": e[1],
                     "experiment_ci95_high": e[2], "simulation": s[0], "simulation_ci95_low": s[1],
                     "simulation_ci95_high": s[2], "ci95_from": ci95_from})
    rows.append({"model": model, "quantity": "aic", "experiment": fits["experiment"].aic,
                 "simulation": fits["simulation"].aic})
    return rows


def _budget(fits: dict[str, FitResult]) -> pd.DataFrame:
    """The error-budget components of every fit, one row each."""
    rows = [{"fit": name, "parameter": k, "component": c.name, "stderr": c.stderr}
            for name, f in fits.items() for k, p in f.params.items() if p.budget is not None
            for c in p.budget.components]
    return pd.DataFrame(rows, columns=_BUDGET_COLUMNS)


def compare_tables(
    experiment: ProfileTable,
    simulation: ProfileTable,
    *,
    exp_grain_size: float,
    sim_grain_size: float = 1.0,
    exp_eta: float | None = None,
    sim_eta: float | None = None,
    models: tuple[str, ...] = ("dry", "wet"),
    bootstrap: int = 200,
    seed: int = 0,
    exp_systematics: Systematics | None = None,
) -> Comparison:
    """Fit both tables with the same fitter and tabulate the parameters in grain units.

    The profiles go through the one data flow of the module docstring: the experiment
    without its outliers, each table fitted jointly with one h_m per profile.

    Parameters
    ----------
    experiment, simulation : ProfileTable
        Profiles as extracted (not aligned), in cm and in lattice units.
    exp_grain_size, sim_grain_size : float
        Grain size l in each table's length unit.
    exp_eta, sim_eta : float, optional
        Blocking probability, for c' of the wet model (known for simulations).
    models : tuple of {"dry", "wet", "auto"}
        ``("auto",)`` fits both models of each dataset with their error budgets
        (:func:`pileimg.fit.select.select_model`): the ci95 are the totals, a ``verdict`` row
        gives each dataset's choice, and ``Comparison.budget`` the components.
    bootstrap : int
        Resamples of whole profiles for the ci95 (0: the fitter's covariance, which assumes
        independent residuals and is too narrow when points along a profile are correlated).
    seed : int
        Seed of the bootstrap.
    exp_systematics : Systematics, optional
        The experiment's systematic uncertainties for ``auto`` (as ``analyze`` recorded them in
        ``run.json``; its recommended ``hmin`` is used too).

    Returns
    -------
    Comparison
        The table of quantities, δ(h)/l of both datasets (dry fit), the fits, the budget and the stages.
    """
    if exp_grain_size <= 0 or sim_grain_size <= 0:
        raise InputError("grain sizes must be positive")
    grains = {"experiment": exp_grain_size, "simulation": sim_grain_size}
    auto = tuple(models) == ("auto",)
    out_kw: dict[str, Any] = {"grain_size": exp_grain_size}
    if auto and exp_systematics is not None and exp_systematics.hmin is not None:
        out_kw["hmin"] = exp_systematics.hmin
    clean, stage = _drop_experiment_outliers(experiment, out_kw)
    tables = {"experiment": clean, "simulation": simulation}
    selected = _auto_fits(tables, grains, exp_systematics) if auto else {}
    if auto:
        models = ("dry", "wet")
    etas = {"experiment": exp_eta, "simulation": sim_eta}
    boot: dict[str, Any] = {"bootstrap": bootstrap, "rng": seed} if bootstrap else {}
    ci95_from = ("total error budget" if auto else
                 f"bootstrap over profiles, B = {bootstrap}" if bootstrap else "fitter covariance")
    rows: list[dict[str, Any]] = []
    fits: dict[str, FitResult] = {}
    for model in models:
        pair = {ds: selected[ds][1][model] if auto else
                fit_profiles(t, model=model, grain_size=grains[ds], eta=etas[ds] if model == "wet" and etas[ds] else None,
                             **boot)
                for ds, t in tables.items()}
        fits.update({f"{ds}_{model}": f for ds, f in pair.items()})
        rows += _rows(model, pair, grains, ci95_from)
    if selected:
        sels = {ds: chosen.selection or {} for ds, (chosen, _) in selected.items()}
        rows.append({"model": "auto", "quantity": "verdict", **{ds: v.get("chosen") for ds, v in sels.items()},
                     "ci95_from": " | ".join(f"{ds}: {v.get('reasons')}" for ds, v in sels.items())})
    dev = pd.concat([normalised_deviation(tables[ds], fits.get(f"{ds}_dry") or fits[f"{ds}_{models[0]}"],
                                          grain_size=grains[ds]).assign(label=ds) for ds in tables],
                    ignore_index=True)[["label", "h", "mean", "std", "count"]]
    stages = (stage, ("outliers:simulation", False, "lattice profiles have no stray edges"))
    return Comparison(table=pd.DataFrame(rows), deviation=dev, fits=fits, budget=_budget(fits), stages=stages)
