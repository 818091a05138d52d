"""An ensemble run written to an output directory (what ``pileimg simulate`` produces).

Writes ``profiles.csv`` / ``.parquet``, ``kinks.csv``, ``counters.csv``,
``lattice_<k>.npz`` and ``run.json`` (see :func:`simulate_to_dir`). All files go
through :mod:`pileimg.io`, atomically. The computing side is ``sim`` (which imports
nothing from ``pileimg``); :func:`profile_table` turns its plain profile frames into
``pileimg`` profile tables.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg.average import deviation_from_fit
from pileimg.errors import ConfigError, InputError
from pileimg.fit import fit_profiles
from pileimg.io.atomic import write_json_atomic
from pileimg.io.files import save_npz
from pileimg.io.tables import write_profiles, write_table
from pileimg._parallel import cap_jobs, check_memory, loky_backend
from pileimg.profiles import ProfileTable, validate_profile_frame
from pileimg.provenance import RunRecord
from sim.ensembles import EnsembleResult, SampleResult, run_ensemble
from sim.errors import ConfigError as SimConfigError
from sim.errors import SimError
from sim.lattice import COUNTERS, SimState
from sim.params import SimParams

__all__ = ["simulate_to_dir", "SimulationOptions", "write_lattice", "profile_table", "plan_resources", "estimate_memory",
           "BYTES_PER_SITE_RUNNING", "BYTES_PER_WORKER"]

log = logging.getLogger(__name__)


#: Working memory of one running sample per lattice site (bytes): the neighbour and reflection
#: tables (30 B) and the fast kernel's active-set lists (about 35 B) plus copies; measured as
#: 88 B/site from the peak RSS of L = 512 and L = 2048 runs (resource.getrusage), rounded up.
BYTES_PER_SITE_RUNNING = 110
#: Base memory of a worker (interpreter, numpy, numba, compiled kernels), bytes.
BYTES_PER_WORKER = 400 * 1024**2


def _check_counts(samples: int, jobs: int) -> None:
    """The one check of the sample and worker counts (both entry points call it)."""
    if samples < 1:
        raise InputError(f"samples must be >= 1, got {samples}")
    if jobs == 0 or jobs < -1:
        raise InputError(f"jobs must be a positive number or -1 (all cores), got {jobs}")


def estimate_memory(L: int, *, samples: int, jobs: int, snapshots: int) -> int:
    """Bytes a simulate run needs at its peak.

    Parameters
    ----------
    L : int
        Lattice size (sites per side).
    samples, jobs, snapshots : int
        Samples, samples running at once, snapshots per sample.

    Returns
    -------
    int
        ``jobs`` running samples plus every finished sample's lattice and snapshots (2 bytes per
        site each, held twice while written) plus the per-process base.
    """
    sites = int(L) * int(L)
    running = jobs * (sites * BYTES_PER_SITE_RUNNING + BYTES_PER_WORKER)
    kept = samples * (1 + snapshots) * sites * 2 * 2
    return running + kept


def plan_resources(params: SimParams, *, samples: int, jobs: int, backend: str, snapshots: int,
                   max_memory: int | None = None) -> tuple[str, int]:
    """The backend and worker count a run will use, checked against the memory it needs.

    Parameters
    ----------
    params : SimParams
        The model (its lattice size sets the memory).
    samples : int
        Samples to run, >= 1.
    jobs : int
        Workers asked for (-1: all cores); capped at the cores and the samples.
    backend : {"auto", "sequential", "loky", "dask"}
        ``"auto"``: sequential for one job or one sample, else loky.
    snapshots : int
        Snapshots kept per sample.
    max_memory : int, optional
        Bytes the run may use (default: what the machine has available).

    Returns
    -------
    backend : str
        The backend to use.
    jobs : int
        Workers (1 for ``"sequential"``).

    Raises
    ------
    InputError
        Bad *samples* or *jobs*, or more memory needed than allowed (one line naming both).
    """
    _check_counts(samples, jobs)
    asked = jobs
    if backend == "auto":
        backend = "sequential" if jobs == 1 or samples == 1 else "loky"
    if backend in ("loky", "sequential"):
        jobs, note = cap_jobs(asked, samples)
        if note and asked > 1:
            log.warning("jobs = %d: %s", asked, note)
        if backend == "loky" and jobs == 1:
            backend = "sequential"
    at_once = 1 if backend == "sequential" else jobs if backend == "loky" else 1
    need = estimate_memory(params.L, samples=samples, jobs=at_once, snapshots=snapshots)
    check_memory(need, what=f"a simulation of size L = {params.L} with {samples} sample(s), {at_once} at once", limit=max_memory)
    return backend, jobs


def write_lattice(path: str | os.PathLike[str], sample: SampleResult, params: SimParams) -> Path:
    """Write one sample's final lattice, seed, parameters and snapshots as ``.npz`` (atomically).

    ``sim.lattice.SimState.from_npz`` reads the state back.

    Parameters
    ----------
    path : path
        Target ``.npz``.
    sample : SampleResult
        The finished sample.
    params : SimParams
        Its model (stored as JSON).

    Returns
    -------
    Path
        *path*.
    """
    counters = np.array([sample.counters[k] for k in COUNTERS], dtype=np.int64)
    arrays = SimState(sample.cells, sample.flags, sample.step, sample.next_injection, counters).to_arrays()
    L = params.L
    arrays.update(
        sample=np.array(sample.index, dtype=np.int64),
        seed=np.array(sample.seed, dtype=np.uint64),
        params_json=np.array(json.dumps(params.to_dict(), sort_keys=True)),
        snap_n=np.array([s.n_injected for s in sample.snapshots], dtype=np.int64),
        snap_step=np.array([s.step for s in sample.snapshots], dtype=np.int64),
        snap_cells=np.array([s.cells for s in sample.snapshots], dtype=np.uint8).reshape(-1, L, L),
        snap_flags=np.array([s.flags for s in sample.snapshots], dtype=np.uint8).reshape(-1, L, L),
    )
    return save_npz(path, arrays)


def profile_table(frame: pd.DataFrame) -> ProfileTable:
    """A ``pileimg`` profile table of a simulator profile frame (``sim.measure.surface_table``).

    Parameters
    ----------
    frame : pandas.DataFrame
        Columns ``sample``, ``time``, ``side``, ``h``, ``x`` (lattice units); its ``attrs``
        (units, origins, parameters) become the table's metadata.

    Returns
    -------
    ProfileTable
    """
    return ProfileTable(validate_profile_frame(frame, where="simulated profiles"), dict(frame.attrs))


def _fit_final_profiles(ens: EnsembleResult, out: Path, record: Any, *, bin_width: float, seed: int) -> None:
    """Eq. (3) with γ = √3 on the final profiles (the paper's Fig. 3): fit.json, residuals.csv, deviation.csv.

    The ci95 come from resampling whole profiles: points along one profile are correlated, so
    the fitter's covariance (independent residuals) would be several times too narrow.
    """
    final = profile_table(ens.final_profiles())
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            boot: dict[str, Any] = {"bootstrap": 200, "rng": seed} if final.n_profiles >= 4 else {}
            fit = fit_profiles(final, model="dry", gamma=math.sqrt(3.0), units="lattice", **boot)
    except InputError as exc:
        record.skipped("fit", f"dry fit of the final profiles impossible: {exc}")
        return
    assert not isinstance(fit, dict)
    deviation = _with_between_sample_interval(deviation_from_fit(final, fit, bin_width=bin_width),
                                              deviation_from_fit(final, fit, bin_width=bin_width, by="sample"))
    write_json_atomic(out / "fit.json", fit.summary())
    write_table(fit.residual_table(), out / "residuals.csv", meta={"units": {"h": "lattice", "residual": "lattice"}})
    write_table(deviation, out / "deviation.csv", meta={"units": {"h": "lattice", "mean": "lattice", "std": "lattice"}})
    record.ran("fit", f"eq. (3) with gamma = sqrt(3) on {len(fit.groups)} final profiles, ci95 by {fit.method}"
               f"{' (' + '; '.join(str(w.message) for w in caught) + ')' if caught else ''}")
    record.ran("average", f"delta(h) with each profile's fitted h_m, bins of {bin_width:g} lattice units")
    if ens.params.eta <= 0:
        record.skipped("fit_wet", "eta = 0: dry sand, eq. (6) not fitted")
        return
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            wet = fit_profiles(final, model="wet", gamma=math.sqrt(3.0), eta=ens.params.eta, units="lattice", **boot)
    except InputError as exc:
        record.skipped("fit_wet", f"eq. (6) fit of the final profiles impossible: {exc}")
        return
    assert not isinstance(wet, dict)
    write_json_atomic(out / "fit_wet.json", wet.summary())
    record.ran("fit_wet", f"eq. (6) with gamma = sqrt(3), eta = {ens.params.eta:g} on {len(wet.groups)} final profiles, ci95 by {wet.method}"
               f"{' (' + '; '.join(str(w.message) for w in caught) + ')' if caught else ''}")


def _with_between_sample_interval(deviation: pd.DataFrame, by_sample: pd.DataFrame) -> pd.DataFrame:
    """*deviation* with ``ci95_samples`` (half-width of the 95 % Student interval of the bin's mean
    between samples, each sample's two sides averaged) and ``n_samples``; NaN below two samples."""
    from scipy import stats

    per = by_sample.loc[by_sample["count"] > 0]
    g = per.groupby("h")["mean"]
    n = g.count()
    sd = g.std(ddof=1)
    half = pd.Series(np.nan, index=n.index)
    ok = n >= 2
    half[ok] = stats.t.ppf(0.975, n[ok] - 1) * sd[ok] / np.sqrt(n[ok])
    key = deviation["h"].round(9)
    out = deviation.copy()
    out["ci95_samples"] = key.map(dict(zip(half.index.to_numpy().round(9), half.to_numpy()))).astype(float)
    out["n_samples"] = key.map(dict(zip(n.index.to_numpy().round(9), n.to_numpy()))).fillna(0).astype(int)
    return out


@contextlib.contextmanager
def _as_pileimg_errors() -> Iterator[None]:
    """Re-raise the simulator's errors as ``pileimg`` errors (same message), for the layers above.

    ``sim`` has its own exception types; the output-directory staging and the commands treat
    a ``PileimgError`` as a refusal (the stage is cleaned up, exit status 2).
    """
    try:
        yield
    except SimConfigError as exc:
        raise ConfigError(str(exc)) from exc
    except SimError as exc:
        raise InputError(str(exc)) from exc

@dataclass(frozen=True)
class SimulationOptions:
    """How an ensemble is run and written (everything but the model), checked on construction.

    Attributes
    ----------
    samples, seed : int
        Number of samples (>= 1) and root seed in [0, 2**64) (``SeedSequence(seed).spawn(samples)``).
    kernel : {"fast", "dense"}
        Same lattices either way.
    backend : {"auto", "sequential", "loky", "dask"}
        ``"auto"``: sequential for one job or one sample, else loky processes.
    n_jobs : int
        Worker processes (joblib convention: -1 = all cores).
    snapshot_at : tuple of int
        Particle counts at which profiles are also recorded.
    kink_bin : float
        Height bin of ``kinks.csv`` (lattice units, > 0).
    checkpoint_every : int or None
        Checkpoint each sample every this many steps into ``out_dir/checkpoints``.
    resume : bool
        Continue from those checkpoints.
    preset : str or None
        Name of the :mod:`sim.presets` preset the model came from (recorded in ``run.json``).

    Raises
    ------
    InputError
        The first option out of range, named as on the command line.
    """

    samples: int
    seed: int
    kernel: str = "fast"
    backend: str = "auto"
    n_jobs: int = -1
    snapshot_at: tuple[int, ...] = ()
    kink_bin: float = 4.0
    checkpoint_every: int | None = None
    resume: bool = False
    preset: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "snapshot_at", tuple(int(n) for n in self.snapshot_at))
        _check_counts(self.samples, self.n_jobs)
        if not 0 <= self.seed < 2**64:
            raise InputError(f"seed must be in [0, 2**64), got {self.seed}")
        if not self.kink_bin > 0:
            raise InputError(f"kink_bin must be > 0, got {self.kink_bin}")
        if self.checkpoint_every is not None and self.checkpoint_every < 1:
            raise InputError(f"checkpoint_every must be >= 1 step, got {self.checkpoint_every}")

    def check_snapshots(self, params: SimParams) -> None:
        """Refuse snapshot counts outside ``[1, params.particles]``.

        Parameters
        ----------
        params : SimParams
            The model the snapshots belong to.

        Raises
        ------
        InputError
            The first bad count.
        """
        bad = [n for n in self.snapshot_at if not 1 <= n <= params.particles]
        if bad:
            raise InputError(f"snapshot_at (the particle counts of the snapshots) must be in [1, {params.particles}], got {bad[0]}")

    def record(self, backend: str) -> dict[str, Any]:
        """The options as ``run.json`` records them, with the backend actually used.

        Parameters
        ----------
        backend : str
            The resolved backend.

        Returns
        -------
        dict of str to Any
        """
        d = dataclasses.asdict(self)
        d.update(backend=backend, jobs=d.pop("n_jobs"), snapshots=list(d.pop("snapshot_at")))
        return d


@dataclass(frozen=True)
class _Hooks:
    """What the caller plugs into a run: a Dask client and the progress callbacks."""

    client: Any = None
    on_sample: Callable[[SampleResult], None] | None = None
    on_progress: Callable[[int, SimState], None] | None = None


def simulate_to_dir(
    params: SimParams,
    out_dir: str | os.PathLike[str],
    *,
    samples: int,
    seed: int,
    kernel: str = "fast",
    backend: str = "auto",
    n_jobs: int = -1,
    snapshot_at: Sequence[int] = (),
    kink_bin: float = 4.0,
    checkpoint_every: int | None = None,
    resume: bool = False,
    preset: str | None = None,
    client: Any = None,
    on_sample: Callable[[SampleResult], None] | None = None,
    on_progress: Callable[[int, SimState], None] | None = None,
) -> EnsembleResult:
    """Run an ensemble (:func:`sim.ensembles.run_ensemble`) and write its outputs into *out_dir*.

    Parameters
    ----------
    params : SimParams
        The model.
    out_dir : path
        Output directory (created).
    samples, seed : int
        Number of samples and root seed (``SeedSequence(seed).spawn(samples)``).
    kernel : {"fast", "dense"}
    backend : {"auto", "sequential", "loky", "dask"}
        ``"auto"``: sequential for one job or one sample, else loky processes.
    n_jobs : int
        Worker processes (joblib convention).
    snapshot_at : sequence of int
        Particle counts at which profiles are also recorded.
    kink_bin : float
        Height bin of ``kinks.csv`` (lattice units).
    checkpoint_every : int, optional
        Checkpoint each sample every this many steps into ``out_dir/checkpoints``.
    resume : bool
        Continue from those checkpoints.
    preset : str, optional
        Name of the :mod:`sim.presets` preset *params* came from; ``run.json`` records it and
        its definition.
    client : dask.distributed.Client, optional
        For ``backend="dask"``.
    on_sample : callable, optional
        Called with each finished sample (progress display).
    on_progress : callable, optional
        ``on_progress(index, state)`` after each chunk of steps (sequential backend only).

    Returns
    -------
    EnsembleResult
        The samples, as :func:`sim.ensembles.run_ensemble` returns them.

    Raises
    ------
    InputError
        Bad options (reported before anything runs).
    """
    with _as_pileimg_errors():
        options = SimulationOptions(
            samples=samples, seed=seed, kernel=kernel, backend=backend, n_jobs=n_jobs, snapshot_at=tuple(snapshot_at),
            kink_bin=kink_bin, checkpoint_every=checkpoint_every, resume=resume, preset=preset)
        return _simulate_to_dir(params, Path(out_dir), options, _Hooks(client, on_sample, on_progress))


def _run_record(params: SimParams, *, seed: int, options: dict[str, Any]) -> RunRecord:
    """The ``run.json`` record of a simulation: the model, the run's options and the conventions."""
    return RunRecord(
        command="simulate",
        parameters={
            **params.to_dict(),
            "g_up_value": params.g_up_value,
            "max_steps_value": params.max_steps_value,
            **options,
            "h_origin": "plate; row j at h = (j + 1) * sqrt(3)/2",
            "x_origin": "source column (row L-1, column L//2)",
        },
        seed=seed,
    )


def _measure_and_write(ens: EnsembleResult, out: Path, record: RunRecord, params: SimParams, *,
                       kink_bin: float) -> pd.DataFrame:
    """Profiles, kink densities, counters and lattices of the ensemble, written into *out*; the counters."""
    with record.timer.stage("measure"):
        table = profile_table(ens.profiles())
        try:
            kinks = ens.kinks(bin_width=kink_bin)
        except SimError as exc:  # a heap too small to have two adjacent surface rows
            kinks = None
            record.skipped("kinks", str(exc))
        counters = ens.counters()
    with record.timer.stage("write"):
        write_profiles(table, out / "profiles.csv")
        write_profiles(table, out / "profiles.parquet")
        if kinks is not None:
            write_table(kinks, out / "kinks.csv", meta={"units": {"h": "lattice", "rho": "1/lattice", "rho0": "1/lattice"}, "bin_width": kink_bin})
            record.ran("kinks", f"rho(h), rho0(h) in bins of {kink_bin} lattice units")
        write_table(counters, out / "counters.csv")
        for s in ens.samples:
            write_lattice(out / f"lattice_{s.index}.npz", s, params)
    return counters


def _record_samples(ens: EnsembleResult, counters: pd.DataFrame, record: RunRecord) -> None:
    """Seeds, counters, completion and timings of every sample into ``run.json``'s extra block."""
    totals = {k: int(counters[k].sum()) for k in (*COUNTERS, "steps")}
    record.extra.update(
        {
            "numba_version": metadata.version("numba"),
            "sample_seeds": [str(s.seed) for s in ens.samples],
            "counters": {"total": totals, "per_sample": [{"sample": s.index, **s.counters} for s in ens.samples]},
            "completed": [s.completed for s in ens.samples],
            "sample_wall_s": [s.wall_s for s in ens.samples],
            "resumed_from_step": [s.resumed_from_step for s in ens.samples],
            "cpu_s_total": float(sum(s.wall_s for s in ens.samples)),
            "conservation": "injected == on lattice + removed for every sample",
        }
    )


def _preset_record(name: str | None, params: SimParams) -> dict[str, Any]:
    """The preset's definition for ``run.json``; a run whose model differs from its preset is refused."""
    if name is None:
        return {}
    from sim.presets import get_preset

    preset = get_preset(name)
    if preset.params != params:
        changed = sorted(k for k, v in params.to_dict().items() if preset.params.to_dict()[k] != v)
        raise InputError(f"preset {name}: the model differs from the preset in {', '.join(changed)}; "
                         "run it without the preset's name")
    return {"preset_definition": preset.to_dict()}


def _simulate_to_dir(params: SimParams, out: Path, opts: SimulationOptions, hooks: _Hooks) -> EnsembleResult:
    opts.check_snapshots(params)
    backend = opts.backend
    if backend == "auto":
        backend = "sequential" if opts.n_jobs == 1 or opts.samples == 1 else "loky"
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out / "checkpoints" if (opts.checkpoint_every is not None or opts.resume) else None
    if opts.resume and not (ckpt_dir is not None and ckpt_dir.is_dir()):
        log.warning("resume: no checkpoints in %s; starting afresh", out / "checkpoints")
    record = _run_record(params, seed=opts.seed, options={**opts.record(backend), **_preset_record(opts.preset, params)})

    def each(sample: SampleResult) -> None:
        log.info("sample %d done: %d steps, %.2f s", sample.index, sample.step, sample.wall_s)
        if hooks.on_sample is not None:
            hooks.on_sample(sample)

    with record.timer.stage("simulate"):
        ens = run_ensemble(
            params, n_samples=opts.samples, seed=opts.seed, kernel=opts.kernel, backend=backend, n_jobs=opts.n_jobs,
            snapshot_at=opts.snapshot_at, checkpoint_dir=ckpt_dir, checkpoint_every=opts.checkpoint_every,
            resume=opts.resume, client=hooks.client, loky_backend=loky_backend(), on_sample=each,
            on_progress=hooks.on_progress,
        )
    record.ran("simulate", f"{opts.samples} sample(s), {backend} backend, {opts.kernel} kernel"
               + (f", preset {opts.preset}" if opts.preset else ""))
    if opts.resume:
        resumed = [s.index for s in ens.samples if s.resumed_from_step is not None]
        record.ran("resume", f"samples {resumed} resumed from checkpoints" if resumed else "no checkpoint found; ran afresh")
    else:
        record.skipped("resume", "not asked for")
    counters = _measure_and_write(ens, out, record, params, kink_bin=opts.kink_bin)
    with record.timer.stage("fit"):
        _fit_final_profiles(ens, out, record, bin_width=opts.kink_bin, seed=opts.seed)
    errors = ens.conservation_errors()
    if errors:
        raise RuntimeError("conservation broken: " + "; ".join(errors))
    _record_samples(ens, counters, record)
    record.write(out)
    if not all(s.completed for s in ens.samples):
        log.warning("some samples hit the step cap before the heap settled: see run.json 'completed'")
    log.info("wrote %s", out)
    return ens
