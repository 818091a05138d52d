"""Experiment against simulation: the same fitter on both, side by side, in grain units.

Heights and distances are divided by the grain size ``l`` (cm for experiments,
1 lattice unit for the simulator), so that ``l_e / l``, ``r = l / l_e`` and
``δ(h)/l`` compare directly between centimetres and lattice units.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from pileimg.average import deviation_from_fit
from pileimg.errors import InputError
from pileimg.fit import FitResult, fit_profiles
from pileimg.profiles import ProfileTable

if TYPE_CHECKING:
    from pileimg.io.rundir import RunOutputs

__all__ = ["Comparison", "compare_tables", "compare_run_dirs", "find_parameter", "normalised_deviation"]

log = logging.getLogger(__name__)

_QUANTITIES = ("gamma", "theta_deg", "l_e_over_l", "r", "c_times_l", "c_prime")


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
    """

    table: pd.DataFrame
    deviation: pd.DataFrame
    fits: dict[str, FitResult]
    budget: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=["fit", "parameter", "component", "stderr"]))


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
    exp_systematics: Any = None,
) -> Comparison:
    """Fit both tables with the same fitter and tabulate the parameters in grain units.

    Parameters
    ----------
    experiment, simulation : ProfileTable
        Profiles in cm and in lattice units.
    exp_grain_size, sim_grain_size : float
        Grain size l in each table's length unit.
    exp_eta, sim_eta : float, optional
        Blocking probability, for c' of the wet model (known for simulations).
    models : tuple of {"dry", "wet", "auto"}
        ``("auto",)`` fits both models of each dataset with their error budgets
        (:func:`pileimg.fit.select.select_model`): the ci95 are the totals, a ``verdict`` row
        gives each dataset's choice, and :attr:`Comparison.budget` the components.
    bootstrap : int
        Resamples of whole profiles for the ci95 (0: the fitter's covariance, which assumes
        independent residuals and is too narrow when points along a profile are correlated).
    seed : int
        Seed of the bootstrap.
    exp_systematics : Systematics, optional
        The experiment's systematic uncertainties for ``auto`` (as ``analyze`` recorded them in
        ``run.json``; its recommended ``hmin`` is used too).
    """
    if exp_grain_size <= 0 or sim_grain_size <= 0:
        raise InputError("grain sizes must be positive")
    rows: list[dict[str, Any]] = []
    fits: dict[str, FitResult] = {}
    auto = tuple(models) == ("auto",)
    selected: dict[str, tuple[FitResult, dict[str, FitResult]]] = {}
    if auto:
        from pileimg.fit.select import select_model

        exp_kw: dict[str, Any] = {"grain_size": exp_grain_size}
        if exp_systematics is not None and exp_systematics.hmin is not None:
            exp_kw["hmin"] = exp_systematics.hmin
        selected["experiment"] = select_model(experiment, systematics=exp_systematics, **exp_kw)
        selected["simulation"] = select_model(simulation, grain_size=sim_grain_size)
        models = ("dry", "wet")
    for model in models:
        boot: dict[str, Any] = {"bootstrap": bootstrap, "rng": seed} if bootstrap else {}
        if auto:
            exp_fit, sim_fit = selected["experiment"][1][model], selected["simulation"][1][model]
        else:
            exp_fit = fit_profiles(experiment, model=model, grain_size=exp_grain_size, eta=exp_eta if model == "wet" and exp_eta else None, **boot)
            sim_fit = fit_profiles(simulation, model=model, grain_size=sim_grain_size, eta=sim_eta if model == "wet" and sim_eta else None, **boot)
        assert isinstance(exp_fit, FitResult) and isinstance(sim_fit, FitResult)
        fits[f"experiment_{model}"], fits[f"simulation_{model}"] = exp_fit, sim_fit
        for q in _QUANTITIES:
            if model == "dry" and q in ("c_times_l", "c_prime"):
                continue
            e = _quantity(exp_fit, q, exp_grain_size)
            s = _quantity(sim_fit, q, sim_grain_size)
            if all(math.isnan(v) for v in (*e, *s)):
                continue
            rows.append(
                {"model": model, "quantity": q, "experiment": e[0], "experiment_ci95_low": e[1], "experiment_ci95_high": e[2],
                 "simulation": s[0], "simulation_ci95_low": s[1], "simulation_ci95_high": s[2],
                 "ci95_from": "total error budget" if auto else (f"bootstrap over profiles, B = {bootstrap}" if bootstrap
                                                                  else "fitter covariance")}
            )
        rows.append(
            {"model": model, "quantity": "aic", "experiment": exp_fit.aic, "simulation": sim_fit.aic}
        )
    budget_rows = []
    for name, f in fits.items():
        for k, p in f.params.items():
            for c in (p.budget or {}).get("components", []):
                budget_rows.append({"fit": name, "parameter": k, "component": c["name"], "stderr": c["stderr"]})
    if selected:
        sels = {ds: chosen.selection or {} for ds, (chosen, _) in selected.items()}
        rows.append({"model": "auto", "quantity": "verdict", **{ds: v.get("chosen") for ds, v in sels.items()},
                     "ci95_from": " | ".join(f"{ds}: {v.get('reasons')}" for ds, v in sels.items())})
    dry_exp = fits.get("experiment_dry") or fits[f"experiment_{models[0]}"]
    dry_sim = fits.get("simulation_dry") or fits[f"simulation_{models[0]}"]
    dev = pd.concat(
        [
            normalised_deviation(experiment, dry_exp, grain_size=exp_grain_size).assign(label="experiment"),
            normalised_deviation(simulation, dry_sim, grain_size=sim_grain_size).assign(label="simulation"),
        ],
        ignore_index=True,
    )[["label", "h", "mean", "std", "count"]]
    return Comparison(table=pd.DataFrame(rows), deviation=dev, fits=fits,
                      budget=pd.DataFrame(budget_rows, columns=["fit", "parameter", "component", "stderr"]))


def find_parameter(run: Mapping[str, Any], *names: str) -> Any:
    """The first value found under any of *names*, searching a run.json document depth first."""
    stack: list[Any] = [run]
    while stack:
        node = stack.pop(0)
        if isinstance(node, Mapping):
            for name in names:
                if name in node and node[name] is not None and not isinstance(node[name], Mapping):
                    return node[name]
            stack.extend(v for v in node.values() if isinstance(v, (Mapping, list)))
        elif isinstance(node, list):
            stack.extend(v for v in node if isinstance(v, (Mapping, list)))
    return None


def compare_run_dirs(
    exp_dir: str | os.PathLike[str] | RunOutputs,
    sim_dir: str | os.PathLike[str] | RunOutputs,
    *,
    out_dir: str | os.PathLike[str],
    model: str = "both",
    exp_grain_size: float | None = None,
    bootstrap: int = 200,
    seed: int = 0,
) -> Path:
    """``pileimg compare``: fit the profiles of two run directories and write the comparison.

    Writes ``compare.csv``, ``compare_deviation.csv``, ``fit_<dataset>_<model>.json`` and
    ``run.json`` into *out_dir* and returns it. A directory may also be given loaded
    (:class:`~pileimg.io.rundir.RunOutputs`); its ``path`` is what ``run.json`` records.
    """
    from pileimg.io.atomic import write_json_atomic
    from pileimg.io.rundir import RunOutputs, load_run_dir
    from pileimg.io.tables import write_table
    from pileimg.provenance import RunRecord

    exp, sim = (d if isinstance(d, RunOutputs) else load_run_dir(d) for d in (exp_dir, sim_dir))
    for run, what in ((exp, "experiment"), (sim, "simulation")):
        if run.profiles is None or len(run.profiles) == 0:
            raise InputError(f"{run.path}: no profiles.csv; the {what} directory must come from 'pileimg analyze' or 'simulate'")
    l_exp = exp_grain_size if exp_grain_size is not None else find_parameter(exp.run, "grain_size_cm", "grain_size")
    if l_exp is None:
        raise InputError(f"{exp.path}: the experiment's grain size is unknown; give --exp-grain-size (cm) or set [material] grain_size_cm in the scene")
    exp_profiles = exp.profiles_aligned if exp.profiles_aligned is not None else exp.profiles
    if model not in ("both", "auto", "dry", "wet"):
        raise InputError(f"model must be auto, both, dry or wet; got {model!r}")
    models = ("dry", "wet") if model == "both" else (model,)
    record = RunRecord("compare", parameters={"exp_dir": str(exp.path), "sim_dir": str(sim.path), "models": list(models), "exp_grain_size_cm": float(l_exp),
                                                          "bootstrap": bootstrap}, seed=seed if bootstrap else None)
    sysm = None
    recorded = (exp.run.get("budget") or {}).get("systematics")
    if model == "auto" and isinstance(recorded, Mapping):
        from pileimg.fit.budget import Systematics

        fields = dict(recorded)
        if fields.get("hmin_alternatives") is not None:
            fields["hmin_alternatives"] = tuple(fields["hmin_alternatives"])
        try:
            sysm = Systematics(**fields)
        except TypeError as exc:
            log.warning("%s: run.json's budget systematics not understood (%s); none used", exp.path, exc)
    with record.timer.stage("fit"):
        cmp = compare_tables(
            exp_profiles,  # type: ignore[arg-type]
            sim.profiles,  # type: ignore[arg-type]
            exp_grain_size=float(l_exp),
            sim_eta=_float_or_none(find_parameter(sim.run, "eta")),
            models=models,
            bootstrap=bootstrap,
            seed=seed,
            exp_systematics=sysm,
        )
    out = Path(out_dir)
    write_table(cmp.table, out / "compare.csv", meta={"normalisation": "lengths in grain sizes l"})
    write_table(cmp.deviation, out / "compare_deviation.csv", meta={"units": {"h": "l", "mean": "l", "std": "l"}})
    if len(cmp.budget):
        write_table(cmp.budget, out / "compare_budget.csv", meta={"units": "each parameter's own"})
    for name, fit in cmp.fits.items():
        write_json_atomic(out / f"fit_{name}.json", fit.summary())
    record.ran("fit", f"models {', '.join(models)} on both datasets")
    record.write(out)
    log.info("comparison written to %s", out)
    return out


def _float_or_none(v: Any) -> float | None:
    try:
        return None if v is None else float(v)
    except (TypeError, ValueError):
        return None
