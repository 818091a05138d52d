"""Loading the outputs of earlier runs (``run.json``, CSV tables, fit JSON, frame PNG) for reports.

Nothing is recomputed: a run directory is read as it is, and whatever files a
run did not write are simply absent from the loaded :class:`RunOutputs`.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg.errors import InputError
from pileimg.io.tables import read_profiles, read_table
from pileimg.profiles import ProfileTable

__all__ = ["RunOutputs", "load_run_dir"]


@dataclass
class RunOutputs:
    """What one run directory holds. Absent files are ``None`` (or empty)."""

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


def _csv(path: Path) -> pd.DataFrame | None:
    return read_table(path)[0] if path.is_file() else None


def load_run_dir(path: str | os.PathLike[str]) -> RunOutputs:
    """Read every known output file of a run directory.

    Raises
    ------
    InputError
        *path* is not a directory or holds none of the known outputs.
    """
    d = Path(path)
    if not d.is_dir():
        raise InputError(f"{d}: not a run directory")
    out = RunOutputs(path=d)
    run_json = d / "run.json"
    if run_json.is_file():
        try:
            out.run = json.loads(run_json.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{run_json}: not valid JSON ({exc})") from exc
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
        try:
            out.fits[fit_path.stem] = json.loads(fit_path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{fit_path}: not valid JSON ({exc})") from exc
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
