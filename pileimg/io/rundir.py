"""Loading the outputs of earlier runs (``run.json``, CSV tables, fit JSON, frame PNG) for reports.

Nothing is recomputed: a run directory is read as it is, and whatever files a
run did not write are simply absent from the loaded :class:`RunOutputs`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg.errors import InputError
from pileimg.io.tables import read_profiles, read_table
from pileimg.profiles import ProfileTable

__all__ = ["RunOutputs", "load_run_dir", "read_run_json", "validate_run_json", "validate_fit_json"]


@dataclass
class RunOutputs:
    """What one run directory holds. Absent files are ``None`` (or empty).

    Attributes
    ----------
    path : Path
        The run directory.
    run : dict
        Its validated ``run.json`` (``{}`` without one).
    profiles, profiles_aligned : ProfileTable or None
        ``profiles.csv`` (or ``.parquet``) and ``profiles_aligned.csv``.
    surface : DataFrame or None
        ``surface.csv``: frame, column, y_px (px).
    frame : ndarray or None
        ``frame.png``: grey (H, W) or RGB (H, W, 3) pixels.
    alignment, deviation, residuals : DataFrame or None
        ``alignment.csv``, ``deviation.csv`` (h, mean, std) and ``residuals.csv`` (h, residual).
    fits : dict of str to dict
        Validated ``fit*.json`` documents by file stem (``"fit"``, ``"fit_wet"``, ...).
    kinks : DataFrame or None
        ``kinks.csv`` of a simulation (h, rho).
    compare, compare_deviation : DataFrame or None
        ``compare.csv`` and ``compare_deviation.csv`` of a comparison.
    bench : dict of str to DataFrame
        ``bench_NAME.csv`` tables by NAME.
    """

    path: Path
    run: dict[str, Any] = field(default_factory=dict)
    profiles: ProfileTable | None = None
    profiles_aligned: ProfileTable | None = None
    surface: pd.DataFrame | None = None
    frame: np.ndarray | None = None
    alignment: pd.DataFrame | None = None
    deviation: pd.DataFrame | None = None
    residuals: pd.DataFrame | None = None
    fits: dict[str, dict[str, Any]] = field(default_factory=dict)
    kinks: pd.DataFrame | None = None
    compare: pd.DataFrame | None = None
    compare_deviation: pd.DataFrame | None = None
    bench: dict[str, pd.DataFrame] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        """``"simulation"``, ``"experiment"``, ``"comparison"``, ``"benchmark"`` or ``"run"``."""
        command = str(self.run.get("command", ""))
        if self.compare is not None or command == "compare":
            return "comparison"
        if self.bench and command in ("bench", ""):
            return "benchmark"
        if command == "simulate" or self.kinks is not None:
            return "simulation"
        if command in ("profiles", "analyze") or self.surface is not None:
            return "experiment"
        return "run"


# Columns a report needs of each table (a table without them is refused, naming the file).
_TABLE_COLUMNS: dict[str, tuple[str, ...]] = {
    "surface.csv": ("frame", "column", "y_px"),
    "deviation.csv": ("h", "mean", "std"),
    "kinks.csv": ("h", "rho"),
    "residuals.csv": ("h", "residual"),
    "compare_deviation.csv": ("label", "h", "mean", "std"),
}
# Columns a report plots when a table has them (simulate's blocked-site density).
_OPTIONAL_NUMERIC: dict[str, tuple[str, ...]] = {"kinks.csv": ("rho0",)}


def _csv(path: Path) -> pd.DataFrame | None:
    if not path.is_file():
        return None
    df = read_table(path)[0]
    need = _TABLE_COLUMNS.get(path.name, ())
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise InputError(f"{path}: missing column(s) {', '.join(missing)} (need {', '.join(need)})")
    for c in (*need, *(c for c in _OPTIONAL_NUMERIC.get(path.name, ()) if c in df.columns)):
        if c not in ("label",) and len(df) and not pd.api.types.is_numeric_dtype(df[c]):
            raise InputError(f"{path}: column {c!r} must be numeric")
    return df


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _where(path: Path, key: str) -> str:
    return f"{path}: key {key!r}"


def validate_run_json(doc: Any, path: str | os.PathLike[str] = "run.json") -> dict[str, Any]:
    """Check the shape of a ``run.json`` document (what a report reads of it) and return it.

    Parameters
    ----------
    doc : object
        The parsed JSON document.
    path : str or os.PathLike
        The file it came from, named in messages (default ``"run.json"``).

    Returns
    -------
    dict
        *doc* itself, once checked.

    Raises
    ------
    InputError
        Naming the file and the key: not an object, ``timings_s`` values that are not numbers,
        ``stages_run`` that is not a list of ``{"stage", "why"}`` objects, ...
    """
    p = Path(path)
    if not isinstance(doc, dict):
        raise InputError(f"{p}: expected a JSON object, got {type(doc).__name__}")
    for key in ("command", "version", "git_sha", "started", "finished", "platform"):
        if key in doc and doc[key] is not None and not isinstance(doc[key], str):
            raise InputError(f"{_where(p, key)} must be a string, got {type(doc[key]).__name__}")
    for key in ("parameters", "timings_s", "versions"):
        if key in doc and doc[key] is not None and not isinstance(doc[key], dict):
            raise InputError(f"{_where(p, key)} must be an object, got {type(doc[key]).__name__}")
    for name, v in (doc.get("timings_s") or {}).items():
        if not _is_number(v):
            raise InputError(f"{_where(p, 'timings_s.' + str(name))} must be a number of seconds, got {type(v).__name__}")
    for key in ("stages_run", "stages_skipped"):
        rows = doc.get(key)
        if rows is None:
            continue
        if not isinstance(rows, list):
            raise InputError(f"{_where(p, key)} must be a list of {{\"stage\", \"why\"}} objects, got {type(rows).__name__}")
        for i, r in enumerate(rows):
            if not isinstance(r, dict) or not all(isinstance(r.get(k, ""), str) for k in ("stage", "why")):
                raise InputError(f"{_where(p, f'{key}[{i}]')} must be an object with string 'stage' and 'why'")
    for key in ("h_m", "deviation_h_m", "seed"):
        v = doc.get(key)
        if v is not None and not _is_number(v):
            raise InputError(f"{_where(p, key)} must be a number, got {type(v).__name__}")
    _check_block(doc, p, "", {"budget": _IS_OBJECT, "selection": _IS_OBJECT})
    if isinstance(doc.get("budget"), dict):
        _check_block(doc["budget"], p, "budget.", {"systematics": _IS_OBJECT})
        _check_systematics(doc["budget"].get("systematics"), p, "budget.systematics.")
    _check_selection(doc.get("selection"), p, "selection.")
    return doc


# (test, what it must be) of the values a report or compare reads in the blocks of run.json and fit JSON
_Check = tuple[Callable[[Any], bool], str]
_IS_OBJECT: _Check = (lambda v: isinstance(v, dict), "an object")
_IS_STRING: _Check = (lambda v: isinstance(v, str), "a string")
_IS_NUMBER: _Check = (_is_number, "a number or null")
_IS_BOOL: _Check = (lambda v: isinstance(v, bool), "true or false")
_IS_NUMBERS: _Check = (lambda v: isinstance(v, list) and all(x is None or _is_number(x) for x in v), "a list of numbers")
_IS_STRINGS: _Check = (lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v), "a list of strings")
_IS_OBJECTS: _Check = (lambda v: isinstance(v, list) and all(isinstance(x, dict) for x in v), "a list of objects")
_IS_TABLE: _Check = (lambda v: isinstance(v, dict) and all(isinstance(t, dict) and all(_is_number(x) for x in t.values())
                                                         for t in v.values()), "an object of {parameter: number} objects")

_SELECTION = {"chosen": _IS_STRING, "criterion": _IS_STRING, "reasons": _IS_STRING, "evidence": _IS_OBJECT}
_SYSTEMATICS = {"base_sigma": _IS_NUMBER, "scale_rel": _IS_NUMBER, "hmin": _IS_NUMBER, "rms_limit": _IS_NUMBER,
                "hmin_alternatives": _IS_NUMBERS, "edge_method": _IS_TABLE, "base_note": _IS_STRING, "edge_note": _IS_STRING,
                "top_cuts": _IS_NUMBERS}
_PARAM_BUDGET = {"components": _IS_OBJECTS, "total_stderr": _IS_NUMBER, "covariance_stderr": _IS_NUMBER,
                 "dof_effective": _IS_NUMBER, "quantile": _IS_NUMBER, "largest": _IS_STRING, "at_bound": _IS_BOOL,
                 "covariance_ci95": _IS_NUMBERS}
_COMPONENT = {"name": _IS_STRING, "stderr": _IS_NUMBER, "dof": _IS_NUMBER, "method": _IS_STRING, "note": _IS_STRING,
              "included": _IS_BOOL}
_INFO = {"flags": _IS_STRINGS, "warnings": _IS_STRINGS, "budget": _IS_OBJECT}


def _kind(v: Any) -> str:
    if isinstance(v, list):
        return f"a list of {', '.join(sorted({_kind(x) for x in v}))}" if v else "an empty list"
    return "null" if v is None else type(v).__name__


def _check_block(doc: dict[str, Any], p: Path, prefix: str, spec: dict[str, _Check]) -> None:
    """Each key of *spec* that *doc* holds (not null) passes its test, else an error naming file and key."""
    for key, (ok, what) in spec.items():
        v = doc.get(key)
        if v is not None and not ok(v):
            raise InputError(f"{_where(p, prefix + key)} must be {what}, got {_kind(v)}")


def _check_selection(sel: Any, p: Path, prefix: str) -> None:
    if isinstance(sel, dict):
        _check_block(sel, p, prefix, _SELECTION)


def _check_systematics(sysm: Any, p: Path, prefix: str) -> None:
    if isinstance(sysm, dict):
        _check_block(sysm, p, prefix, _SYSTEMATICS)
        for key in ("base_sigma", "scale_rel"):
            v = sysm.get(key)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise InputError(f"{_where(p, prefix + key)} must be a finite number >= 0, got {v}")


def validate_fit_json(doc: Any, path: str | os.PathLike[str] = "fit.json") -> dict[str, Any]:
    """Check the shape of a fit JSON (``FitResult.summary()``, or ``{"by", "fits"}``) and return it.

    Parameters
    ----------
    doc : object
        The parsed JSON document.
    path : str or os.PathLike
        The file it came from, named in messages (default ``"fit.json"``).

    Returns
    -------
    dict
        *doc* itself, once checked.

    Raises
    ------
    InputError
        Naming the file and the key.
    """
    p = Path(path)
    if not isinstance(doc, dict):
        raise InputError(f"{p}: expected a JSON object, got {type(doc).__name__}")
    if "fits" in doc:
        fits = doc["fits"]
        if not isinstance(fits, dict):
            raise InputError(f"{_where(p, 'fits')} must be an object, got {type(fits).__name__}")
        for k, sub in fits.items():
            _check_fit(sub, p, f"fits.{k}.")
        return doc
    _check_fit(doc, p, "")
    return doc


def _check_fit(doc: Any, p: Path, prefix: str) -> None:
    if not isinstance(doc, dict):
        raise InputError(f"{_where(p, prefix.rstrip('.'))} must be an object, got {type(doc).__name__}")
    for key in ("model", "method"):
        if key in doc and doc[key] is not None and not isinstance(doc[key], str):
            raise InputError(f"{_where(p, prefix + key)} must be a string, got {type(doc[key]).__name__}")
    for key in ("n_points", "redchi", "aic", "bic", "runtime_s"):
        v = doc.get(key)
        if v is not None and not _is_number(v):
            raise InputError(f"{_where(p, prefix + key)} must be a number, got {type(v).__name__}")
    _check_block(doc, p, prefix, {"units": _IS_OBJECT, "info": _IS_OBJECT, "selection": _IS_OBJECT})
    _check_selection(doc.get("selection"), p, prefix + "selection.")
    info = doc.get("info")
    if isinstance(info, dict):
        _check_block(info, p, prefix + "info.", _INFO)
        if isinstance(info.get("budget"), dict):
            _check_block(info["budget"], p, prefix + "info.budget.", {"statistical": _IS_OBJECT, "systematics": _IS_OBJECT})
            stat = info["budget"].get("statistical")
            if isinstance(stat, dict):
                _check_block(stat, p, prefix + "info.budget.statistical.", {"method": _IS_STRING})
            _check_systematics(info["budget"].get("systematics"), p, prefix + "info.budget.systematics.")
    params = doc.get("params")
    if params is None:
        return
    if not isinstance(params, dict):
        raise InputError(f"{_where(p, prefix + 'params')} must be an object of parameters, got {type(params).__name__}")
    for name, par in params.items():
        key = f"{prefix}params.{name}"
        if _is_number(par):
            continue
        if not isinstance(par, dict):
            raise InputError(f"{_where(p, key)} must be an object with 'value', got {type(par).__name__}")
        for field_ in ("value", "stderr"):
            v = par.get(field_)
            if v is not None and not _is_number(v):
                raise InputError(f"{_where(p, key + '.' + field_)} must be a number or null, got {type(v).__name__}")
        ci = par.get("ci95")
        if ci is not None and not (isinstance(ci, list) and len(ci) == 2 and all(c is None or _is_number(c) for c in ci)):
            raise InputError(f"{_where(p, key + '.ci95')} must be [low, high] numbers")
        budget = par.get("budget")
        if budget is None:
            continue
        if not isinstance(budget, dict):
            raise InputError(f"{_where(p, key + '.budget')} must be an object (the error budget), got {_kind(budget)}")
        _check_block(budget, p, key + ".budget.", _PARAM_BUDGET)
        for i, comp in enumerate(budget.get("components") or []):
            _check_block(comp, p, f"{key}.budget.components[{i}].", _COMPONENT)


def _read_json_file(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from exc
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from exc


def read_run_json(directory: str | os.PathLike[str]) -> dict[str, Any]:
    """The validated ``run.json`` of a run directory (``{}`` when it has none).

    Parameters
    ----------
    directory : str or os.PathLike
        The run directory.

    Returns
    -------
    dict
        The document (:func:`validate_run_json`).

    Raises
    ------
    InputError
        ``run.json`` is not valid JSON or not of the expected shape.
    """
    path = Path(directory) / "run.json"
    if not path.is_file():
        return {}
    return validate_run_json(_read_json_file(path), path)


def load_run_dir(path: str | os.PathLike[str]) -> RunOutputs:
    """Read every known output file of a run directory.

    Parameters
    ----------
    path : str or os.PathLike
        The run directory.

    Returns
    -------
    RunOutputs
        Its outputs, each checked for the columns a report needs.

    Raises
    ------
    InputError
        *path* is not a directory or holds none of the known outputs.
    """
    d = Path(path)
    if not d.is_dir():
        raise InputError(f"{d}: not a run directory")
    out = RunOutputs(path=d)
    out.run = read_run_json(d)
    if (d / "profiles.csv").is_file():
        out.profiles = read_profiles(d / "profiles.csv")
    elif (d / "profiles.parquet").is_file():
        out.profiles = read_profiles(d / "profiles.parquet")
    if (d / "profiles_aligned.csv").is_file():
        out.profiles_aligned = read_profiles(d / "profiles_aligned.csv")
    out.surface = _csv(d / "surface.csv")
    out.alignment = _csv(d / "alignment.csv")
    out.deviation = _csv(d / "deviation.csv")
    out.residuals = _csv(d / "residuals.csv")
    out.kinks = _csv(d / "kinks.csv")
    out.compare = _csv(d / "compare.csv")
    out.compare_deviation = _csv(d / "compare_deviation.csv")
    for fit_path in sorted(d.glob("fit*.json")):
        out.fits[fit_path.stem] = validate_fit_json(_read_json_file(fit_path), fit_path)
    for bench_path in sorted(d.glob("bench_*.csv")):
        out.bench[bench_path.stem.removeprefix("bench_")] = read_table(bench_path)[0]
    frame_path = d / "frame.png"
    if frame_path.is_file():
        import cv2

        img = cv2.imread(str(frame_path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"{frame_path}: not a readable image")
        out.frame = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    known = [out.run, out.profiles, out.surface, out.fits, out.kinks, out.compare, out.bench]
    if not any(k is not None and (not hasattr(k, "__len__") or len(k)) for k in known):
        raise InputError(f"{d}: holds no pileimg outputs (run.json, profiles.csv, fit.json, ...)")
    return out
