"""``pileimg compare``: two run directories in, the comparison's run directory out.

The computation is :func:`pileimg.compare.compare_tables`; this module reads the two run
directories, takes what it needs from their ``run.json`` by explicit keys
(:data:`GRAIN_SIZE_KEY`, :data:`ETA_KEY`), and writes ``compare.csv``,
``compare_deviation.csv``, ``compare_budget.csv`` (``auto``), ``fit_<dataset>_<model>.json``
and ``run.json``.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pileimg.checks import NON_NEGATIVE, POSITIVE
from pileimg.compare import Comparison, compare_tables
from pileimg.errors import InputError
from pileimg.fit.uncertainty import Systematics
from pileimg.io.atomic import write_json_atomic
from pileimg.io.rundir import RunOutputs, load_run_dir
from pileimg.io.tables import write_table
from pileimg.provenance import RunRecord

__all__ = ["ETA_KEY", "GRAIN_SIZE_KEY", "MODELS", "compare_run_dirs", "find_parameter"]

log = logging.getLogger(__name__)

#: Grain size l (cm) in the run.json of a ``profiles`` or ``analyze`` run: the scene's
#: ``[material] grain_size_cm`` (:meth:`pileimg.scene.Scene.to_dict`).
GRAIN_SIZE_KEY = "parameters.scene.grain_size_cm"
#: Blocking probability η in the run.json of a ``simulate`` run (:meth:`sim.params.SimParams.to_dict`).
ETA_KEY = "parameters.eta"
#: The ``--model`` choices and the fits each makes.
MODELS: dict[str, tuple[str, ...]] = {"both": ("dry", "wet"), "auto": ("auto",), "dry": ("dry",), "wet": ("wet",)}


def find_parameter(run: Mapping[str, Any], key: str, *, source: str | os.PathLike[str], required: bool = True) -> float | None:
    """The number at the dotted *key* of a run.json document.

    Parameters
    ----------
    run : mapping
        The parsed ``run.json``.
    key : str
        Dotted path, e.g. :data:`GRAIN_SIZE_KEY` (``"parameters.scene.grain_size_cm"``).
    source : path
        The file *run* was read from, for the error message.
    required : bool
        Raise when the key is absent (else return None).

    Returns
    -------
    float or None
        The value; None when absent (or null) and not *required*.

    Raises
    ------
    InputError
        The key is absent (or null) and *required*, or its value is not a finite number;
        the message names the file and the key.
    """
    node: Any = run
    for part in key.split("."):
        node = node.get(part) if isinstance(node, Mapping) else None
    if node is None:
        if required:
            raise InputError(f"{source}: no {key}")
        return None
    try:
        value = float(node)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(node, bool) or not math.isfinite(value):
        raise InputError(f"{source}: {key} = {node!r} is not a finite number")
    return value


def _recorded_systematics(run: RunOutputs) -> Systematics | None:
    """The experiment's systematics as ``analyze`` recorded them in run.json (None if absent or not understood)."""
    recorded = (run.run.get("budget") or {}).get("systematics")
    if not isinstance(recorded, Mapping):
        return None
    try:
        return Systematics.from_dict(recorded)
    except TypeError as exc:
        log.warning("%s: run.json's budget systematics not understood (%s); none used", run.path, exc)
        return None


def _load(d: str | os.PathLike[str] | RunOutputs, what: str) -> RunOutputs:
    run = d if isinstance(d, RunOutputs) else load_run_dir(d)
    if run.profiles is None or len(run.profiles) == 0:
        raise InputError(f"{run.path}: no profiles.csv; the {what} directory must come from 'pileimg analyze' or 'simulate'")
    return run


def _check_roles(exp: RunOutputs, sim: RunOutputs) -> None:
    """Refuse an experiment and a simulation given the other way round; warn when one of them is of the other kind."""
    exp_cmd, sim_cmd = exp.run.get("command"), sim.run.get("command")
    if exp_cmd == "simulate" and sim_cmd in ("profiles", "analyze"):
        raise InputError(f"the run directories are swapped: {exp.path} holds a simulation and {sim.path} an experiment "
                         f"(their run.json say 'simulate' and {sim_cmd!r}); give the experiment's directory first")
    if exp_cmd == "simulate":
        log.warning("the experiment's directory %s holds a simulation (its run.json says 'simulate'); it is compared "
                    "as the experiment", exp.path)
    if sim_cmd in ("profiles", "analyze"):
        log.warning("the simulation's directory %s holds an experiment (its run.json says %r); it is compared as the "
                    "simulation", sim.path, sim_cmd)


def _sim_eta(sim: RunOutputs) -> float | None:
    """η of a simulation (required of a ``simulate`` run); None for a run of another command."""
    if sim.run.get("command") != "simulate":
        log.info("%s is not a 'simulate' run: no eta, so no c' for it", sim.path)
        return None
    return find_parameter(sim.run, ETA_KEY, source=Path(sim.path) / "run.json")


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

    Both fits take each run's ``profiles.csv`` (never ``profiles_aligned.csv``), as
    ``analyze`` and ``simulate`` do: see :mod:`pileimg.compare` for the one data flow.

    Parameters
    ----------
    exp_dir, sim_dir : path or RunOutputs
        The experiment's run directory (``analyze``/``profiles``) and the simulation's
        (``simulate``), or either loaded (:class:`~pileimg.io.rundir.RunOutputs`; its ``path``
        is what ``run.json`` records).
    out_dir : path
        Where ``compare.csv``, ``compare_deviation.csv``, ``compare_budget.csv`` (``auto``),
        ``fit_<dataset>_<model>.json`` and ``run.json`` go.
    model : {"both", "auto", "dry", "wet"}
        Which fits (see :func:`pileimg.compare.compare_tables`).
    exp_grain_size : float, optional
        Grain size of the experiment (cm); default the experiment's run.json :data:`GRAIN_SIZE_KEY`.
    bootstrap : int
        Resamples of whole profiles for the ci95 (0: the fitter's covariance).
    seed : int
        Seed of the bootstrap.

    Returns
    -------
    Path
        *out_dir*.

    Raises
    ------
    InputError
        A directory without profiles, the two directories swapped (an experiment's run.json
        in *sim_dir* and a simulation's in *exp_dir*), an unknown grain size, a simulation's
        run.json without :data:`ETA_KEY`, an unknown *model*, or a negative *bootstrap* or *seed*.
    """
    if model not in MODELS:
        raise InputError(f"model must be auto, both, dry or wet; got {model!r}")
    NON_NEGATIVE.check(bootstrap, "bootstrap")
    NON_NEGATIVE.check(seed, "seed")
    if exp_grain_size is not None:
        POSITIVE.check(exp_grain_size, "exp_grain_size")
    exp, sim = _load(exp_dir, "experiment"), _load(sim_dir, "simulation")
    _check_roles(exp, sim)
    if exp_grain_size is None:
        source = Path(exp.path) / "run.json"
        exp_grain_size = find_parameter(exp.run, GRAIN_SIZE_KEY, source=source, required=False)
        if exp_grain_size is None:
            raise InputError(f"{exp.path}: the experiment's grain size is unknown ({source} has no {GRAIN_SIZE_KEY}); "
                             "give the experiment's grain size (cm) or set [material] grain_size_cm in the scene")
    models = MODELS[model]
    record = RunRecord("compare", parameters={"exp_dir": str(exp.path), "sim_dir": str(sim.path), "models": list(models),
                                              "exp_grain_size_cm": float(exp_grain_size), "bootstrap": bootstrap},
                       seed=seed if bootstrap else None)
    with record.timer.stage("fit"):
        cmp = compare_tables(exp.profiles, sim.profiles,  # type: ignore[arg-type]  # _load checked both
                             exp_grain_size=float(exp_grain_size), sim_eta=_sim_eta(sim), models=models,
                             bootstrap=bootstrap, seed=seed,
                             exp_systematics=_recorded_systematics(exp) if model == "auto" else None)
    for stage, ran, why in cmp.stages:
        (record.ran if ran else record.skipped)(stage, why)
    out = Path(out_dir)
    _write(cmp, out)
    record.ran("fit", f"models {', '.join(models)} on both datasets, each as extracted (profiles.csv), "
                      "one h_m per profile")
    record.write(out)
    log.info("comparison written to %s", out)
    return out


def _write(cmp: Comparison, out: Path) -> None:
    """The comparison's tables and fits (each file atomically)."""
    write_table(cmp.table, out / "compare.csv", meta={"normalisation": "lengths in grain sizes l"})
    write_table(cmp.deviation, out / "compare_deviation.csv", meta={"units": {"h": "l", "mean": "l", "std": "l"}})
    if len(cmp.budget):
        write_table(cmp.budget, out / "compare_budget.csv", meta={"units": "each parameter's own"})
    for name, fit in cmp.fits.items():
        write_json_atomic(out / f"fit_{name}.json", fit.summary())
