"""Collect the error-against-run-time tables of the benchmark scripts (``pileimg bench``).

The scripts live in the source tree's ``benchmarks/`` folder; each defines
``run(quick: bool = False) -> dict[str, pandas.DataFrame]``. Here each is run
with ``quick=True`` and its tables are written as CSV and PNG plots (error against
run time; a table names its error column in ``DataFrame.attrs["error_column"]``, else
the plot takes the first ``*err*`` column). ``intervals`` is the cost of each interval
method (covariance, bootstrap, total budget) against its coverage, on the first scenes
of the calibration study.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import ModuleType

import pandas as pd

from pileimg import plots
from pileimg.errors import InputError
from pileimg.io.atomic import write_bytes_atomic
from pileimg.io.tables import write_table
from pileimg.provenance import RunRecord

__all__ = ["BENCHMARKS", "benchmarks_dir", "load_benchmark", "run_benchmarks"]

log = logging.getLogger(__name__)

#: Benchmark name -> script file in ``benchmarks/``.
BENCHMARKS: dict[str, str] = {
    "fit": "fit_work_precision.py",
    "image": "image_bench.py",
    "intervals": "interval_cost.py",
    "sim": "sim_bench.py",
}


def benchmarks_dir() -> Path:
    """The ``benchmarks/`` folder of the source tree this package was installed from.

    Returns
    -------
    Path
        ``$PILEIMG_BENCHMARKS`` if set, else ``benchmarks/`` beside the ``pileimg`` package.

    Raises
    ------
    InputError
        The folder does not exist (an install without the source checkout).
    """
    env = os.environ.get("PILEIMG_BENCHMARKS")
    here = Path(env) if env else Path(__file__).resolve().parents[2] / "benchmarks"
    if not here.is_dir():
        raise InputError(f"benchmark scripts not found at {here}: 'pileimg bench' needs the source checkout (pip install -e .)")
    return here


def load_benchmark(name: str) -> ModuleType:
    """Import one benchmark script as a module.

    Parameters
    ----------
    name : str
        A key of :data:`BENCHMARKS`.

    Returns
    -------
    module
        The script, imported; it has ``run(quick=...)``.

    Raises
    ------
    InputError
        An unknown name, or a missing or unloadable script, or one without ``run``.
    """
    if name not in BENCHMARKS:
        raise InputError(f"unknown benchmark {name!r}; choose from {', '.join(BENCHMARKS)}")
    path = benchmarks_dir() / BENCHMARKS[name]
    if not path.is_file():
        raise InputError(f"benchmark script {path} is missing")
    spec = importlib.util.spec_from_file_location(f"pileimg_bench_{name}", path)
    if spec is None or spec.loader is None:
        raise InputError(f"cannot load benchmark script {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not callable(getattr(module, "run", None)):
        raise InputError(f"benchmark script {path} defines no run(quick=...) function")
    return module


def run_benchmarks(
    out_dir: str | os.PathLike[str],
    *,
    only: Sequence[str] | None = None,
    quick: bool = True,
    on_start: Callable[[str], None] | None = None,
) -> list[Path]:
    """Run benchmark scripts, write ``bench_<table>.csv`` and ``bench_<table>.png``, and ``run.json``.

    Parameters
    ----------
    out_dir : path
        Output directory.
    only : sequence of str, optional
        Names from :data:`BENCHMARKS` (default: all).
    quick : bool
        Run each script at its few-minutes size.
    on_start : callable, optional
        Called with each benchmark's name as it starts (progress display).

    Returns
    -------
    list of Path
        The files written.
    """
    out = Path(out_dir)
    names = list(only) if only else list(BENCHMARKS)
    record = RunRecord("bench", parameters={"benchmarks": names, "quick": quick})
    written: list[Path] = []
    for name in names:
        if on_start is not None:
            on_start(name)
        module = load_benchmark(name)
        t0 = time.perf_counter()
        with record.timer.stage(name):
            tables: dict[str, pd.DataFrame] = module.run(quick=quick)
        log.info("benchmark %s: %.1f s", name, time.perf_counter() - t0)
        record.ran(name, f"{BENCHMARKS[name]} run(quick={quick})")
        for table_name, table in tables.items():
            stem = f"bench_{name}_{table_name}"
            written.append(write_table(table, out / f"{stem}.csv"))
            if {"method", "time_s"} <= set(table.columns):
                try:
                    ax = plots.plot_work_precision(table, error_column=table.attrs.get("error_column"))
                    written.append(write_bytes_atomic(out / f"{stem}.png", plots.figure_png(ax)))
                except ValueError as exc:
                    log.info("no plot for %s: %s", stem, exc)
    written.append(record.write(out))
    return written
