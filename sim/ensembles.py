"""Ensembles of independent heaps, run in parallel processes (joblib) or on a Dask cluster.

Sample ``k`` of an ensemble with root seed ``seed`` uses the seed
``sim.rng.seed_from_sequence(np.random.SeedSequence(seed).spawn(M)[k])``, so its result does
not depend on the backend, the number of workers or the order in which samples finish:
``run_ensemble(..., backend="sequential")``, ``"loky"`` and ``"dask"`` give identical results.

Dask: with ``backend="dask"`` the samples go through joblib's Dask backend, which needs a
``dask.distributed.Client`` (the current default client, or pass ``client=``). The workers must
be able to import ``sim``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from sim.errors import ConfigError, InputError
from sim.checkpoint import run_resumable
from sim.engine import SimResult
from sim.lattice import BLOCKED, HEAP, REST, SimState, Snapshot, source_x
from sim.measure import DEFAULT_H_OFFSET, LatticeSurface, kink_density, surface, surface_table
from sim.params import SimParams

__all__ = ["BACKENDS", "SampleResult", "EnsembleResult", "sample_seeds", "run_sample", "run_ensemble", "lattice_surface"]

log = logging.getLogger(__name__)

BACKENDS = ("sequential", "loky", "dask")


def lattice_surface(cells: np.ndarray, flags: np.ndarray, *, h_offset: float = DEFAULT_H_OFFSET) -> LatticeSurface:
    """:func:`sim.measure.surface` of a simulator lattice (``cells``, ``flags`` uint8 (L, L)).

    Heap particles are rest particles with the ``HEAP`` flag; blocked ones also carry ``BLOCKED``.

    Parameters
    ----------
    cells, flags : ndarray of uint8, shape (L, L)
        A simulator lattice.
    h_offset : float
        Height of row 0 above the plate (lattice units).

    Returns
    -------
    LatticeSurface
    """
    rest = (np.asarray(cells) & REST) != 0
    flags = np.asarray(flags)
    heap = rest & ((flags & HEAP) != 0)
    blocked = heap & ((flags & BLOCKED) != 0)
    return surface(heap, blocked, x_source=source_x(int(np.asarray(cells).shape[1])), h_offset=h_offset)


def sample_seeds(seed: int, n_samples: int) -> list[int]:
    """Seeds of the samples: ``SeedSequence(seed).spawn(n_samples)``, each as a 64-bit int.

    Parameters
    ----------
    seed : int
        Root seed (>= 0).
    n_samples : int
        Number of samples (>= 1).

    Returns
    -------
    list of int
        One seed per sample, in index order.
    """
    from sim.rng import seed_from_sequence

    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or int(seed) < 0:
        raise InputError(f"seed must be a non-negative integer, got {seed!r}")
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or int(n_samples) < 1:
        raise InputError(f"samples must be a positive integer, got {n_samples!r}")
    return [int(seed_from_sequence(c)) for c in np.random.SeedSequence(int(seed)).spawn(int(n_samples))]


@dataclass
class SampleResult:
    """One finished sample.

    Attributes
    ----------
    index : int
        Position in the ensemble (the profile table's ``sample`` is ``str(index)``).
    seed : int
        The sample's 64-bit seed.
    cells, flags : ndarray of uint8, shape (L, L)
        Final lattice.
    step : int
        Steps run.
    counters : dict of str to int
        ``SimState.counters_dict()`` (injection waits, wall losses as ``removed``, hops, steps, ...).
    completed : bool
        Whether the heap settled (``sim.engine.is_done``) before the step cap.
    snapshots : list of Snapshot
        Lattices at the requested particle counts.
    wall_s : float
        Wall-clock time of the sample (s), in the process that ran it.
    resumed_from_step : int or None
        Step of the checkpoint it resumed from.
    next_injection : int
        ``SimState.next_injection`` of the final state (with ``step``, ``counters``, ``cells``
        and ``flags`` the complete state).
    """

    index: int
    seed: int
    cells: np.ndarray
    flags: np.ndarray
    step: int
    counters: dict[str, int]
    completed: bool
    snapshots: list[Snapshot] = field(default_factory=list)
    wall_s: float = 0.0
    resumed_from_step: int | None = None
    next_injection: int = 0

    def surface(self, *, h_offset: float = DEFAULT_H_OFFSET) -> LatticeSurface:
        """LatticeSurface of the final lattice.

        Parameters
        ----------
        h_offset : float
            Height of row 0 above the plate (lattice units).

        Returns
        -------
        LatticeSurface
        """
        return lattice_surface(self.cells, self.flags, h_offset=h_offset)

    def n_particles(self) -> int:
        """Particles on the final lattice.

        Returns
        -------
        int
        """
        return SimState(self.cells, self.flags).n_particles()


def _from_outcome(index: int, seed: int, out: SimResult) -> SampleResult:
    st = out.state
    return SampleResult(
        index=index,
        seed=seed,
        cells=st.cells.copy(),
        flags=st.flags.copy(),
        step=st.step,
        counters=st.counters_dict(),
        completed=out.completed,
        snapshots=list(out.snapshots),
        wall_s=out.wall_s,
        resumed_from_step=out.resumed_from_step,
        next_injection=st.next_injection,
    )


def run_sample(
    params: SimParams,
    *,
    index: int,
    seed: int,
    kernel: str = "fast",
    snapshot_at: Sequence[int] = (),
    checkpoint_dir: str | Path | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    on_progress: Callable[[SimState], None] | None = None,
) -> SampleResult:
    """Run sample *index* with its own *seed* (see :func:`sample_seeds`).

    With ``checkpoint_dir`` the checkpoint file is ``checkpoint_dir/checkpoint_<index>.npz``;
    ``on_progress(state)`` is called after each chunk of steps.

    Parameters
    ----------
    params : SimParams
        The model.
    index : int
        Position of the sample in its ensemble.
    seed : int
        The sample's own seed.
    kernel : {"fast", "dense"}
        Same lattices either way.
    snapshot_at : sequence of int
        Particle counts at which to keep a lattice.
    checkpoint_dir : path, optional
        Folder of the sample's checkpoint.
    checkpoint_every : int, optional
        Steps between checkpoints.
    resume : bool
        Continue from the checkpoint if there is one.
    on_progress : callable, optional
        ``on_progress(state)`` after each chunk.

    Returns
    -------
    SampleResult
    """
    path = None if checkpoint_dir is None else Path(checkpoint_dir) / f"checkpoint_{index}.npz"
    out = run_resumable(
        params,
        seed=seed,
        kernel=kernel,
        snapshot_at=snapshot_at,
        checkpoint_path=path,
        checkpoint_every=checkpoint_every,
        resume=resume,
        on_progress=on_progress,
    )
    return _from_outcome(index, seed, out)


@dataclass
class EnsembleResult:
    """All samples of one ensemble, in index order.

    Attributes
    ----------
    params : SimParams
    seed : int
        Root seed.
    kernel : str
    samples : list of SampleResult
    backend : str
    wall_s : float
        Wall-clock time of the whole ensemble (s).
    """

    params: SimParams
    seed: int
    kernel: str
    samples: list[SampleResult]
    backend: str = "sequential"
    wall_s: float = 0.0

    def surfaces(self, *, h_offset: float = DEFAULT_H_OFFSET) -> list[LatticeSurface]:
        """Final surface of every sample.

        Parameters
        ----------
        h_offset : float
            Height of row 0 above the plate (lattice units).

        Returns
        -------
        list of LatticeSurface
            One per sample, in index order.
        """
        return [s.surface(h_offset=h_offset) for s in self.samples]

    def profiles(self, *, h_offset: float = DEFAULT_H_OFFSET, snapshots: bool = True) -> pd.DataFrame:
        """Right and left x(h) of every sample (lattice units), final and, optionally, at the snapshots.

        Parameters
        ----------
        h_offset : float
            Height of row 0 above the plate (lattice units).
        snapshots : bool
            Include the snapshots' profiles.

        Returns
        -------
        pandas.DataFrame
            :func:`sim.measure.surface_table`'s columns; ``time`` is the step count. ``attrs``
            records the particle count of each time under ``n_injected``
            (``{"<sample>/<step>": n}``), the parameters, seed and kernel.
        """
        items: list[tuple[str, float, LatticeSurface]] = []
        n_inj: dict[str, int] = {}
        for s in self.samples:
            if snapshots:
                for snap in s.snapshots:
                    items.append((str(s.index), float(snap.step), lattice_surface(snap.cells, snap.flags, h_offset=h_offset)))
                    n_inj[f"{s.index}/{snap.step}"] = snap.n_injected
            if not (snapshots and s.snapshots and s.snapshots[-1].step == s.step):
                items.append((str(s.index), float(s.step), s.surface(h_offset=h_offset)))
                n_inj[f"{s.index}/{s.step}"] = s.counters["injected"]
        meta = {"params": self.params.to_dict(), "seed": self.seed, "kernel": self.kernel, "n_injected": n_inj, "h_offset": h_offset}
        return surface_table(items, meta=meta)

    def final_profiles(self, *, h_offset: float = DEFAULT_H_OFFSET) -> pd.DataFrame:
        """Only the final profiles (one time per sample).

        Parameters
        ----------
        h_offset : float
            Height of row 0 above the plate (lattice units).

        Returns
        -------
        pandas.DataFrame
            As :meth:`profiles` with ``snapshots=False``.
        """
        return self.profiles(h_offset=h_offset, snapshots=False)

    def kinks(self, *, bin_width: float = 4.0, h_offset: float = DEFAULT_H_OFFSET, h_max: float | None = None) -> pd.DataFrame:
        """Kink density rho(h) and blocked density rho_0(h) of the final surfaces (see :func:`sim.measure.kink_density`).

        Parameters
        ----------
        bin_width : float
            Height bin (lattice units).
        h_offset : float
            Height of row 0 above the plate (lattice units).
        h_max : float, optional
            Ignore rows above this height.

        Returns
        -------
        pandas.DataFrame
            :func:`sim.measure.kink_density`'s columns.
        """
        return kink_density(self.surfaces(h_offset=h_offset), bin_width=bin_width, h_max=h_max)

    def counters(self) -> pd.DataFrame:
        """One row per sample: seed, counters, steps, particles on the lattice, completed, wall time.

        Returns
        -------
        pandas.DataFrame
            Columns ``sample``, ``seed``, the counters, ``on_lattice``, ``completed``, ``wall_s``.
        """
        rows = []
        for s in self.samples:
            rows.append(
                {"sample": s.index, "seed": str(s.seed), **s.counters, "on_lattice": s.n_particles(), "completed": s.completed, "wall_s": s.wall_s}
            )
        return pd.DataFrame(rows)

    def conservation_errors(self) -> list[str]:
        """Samples breaking injected = on the lattice + removed (empty when all conserve).

        Returns
        -------
        list of str
            One message per sample that breaks conservation.
        """
        bad = []
        for s in self.samples:
            on = s.n_particles()
            if on != s.counters["injected"] - s.counters["removed"]:
                bad.append(f"sample {s.index}: injected {s.counters['injected']} != on lattice {on} + removed {s.counters['removed']}")
        return bad


def _dask_client(client: Any) -> Any:
    if client is not None:
        return client
    try:
        from distributed import get_client
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ConfigError("backend 'dask' needs dask.distributed (pip install 'dask[distributed]')") from exc
    try:
        return get_client()
    except ValueError as exc:
        raise ConfigError("backend 'dask' needs a running dask.distributed Client (create one, or pass client=)") from exc


def run_ensemble(
    params: SimParams,
    *,
    n_samples: int,
    seed: int,
    kernel: str = "fast",
    backend: str = "loky",
    n_jobs: int = -1,
    snapshot_at: Sequence[int] = (),
    checkpoint_dir: str | Path | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    client: Any = None,
    loky_backend: Any = None,
    on_sample: Callable[[SampleResult], None] | None = None,
    on_progress: Callable[[int, SimState], None] | None = None,
) -> EnsembleResult:
    """Run ``n_samples`` independent heaps.

    Parameters
    ----------
    params : SimParams
        The model, the same for every sample.
    n_samples : int
        Number M of samples.
    seed : int
        Root seed; sample seeds come from ``SeedSequence(seed).spawn(M)``.
    kernel : {"fast", "dense"}
    backend : {"sequential", "loky", "dask"}
        ``"loky"``: joblib worker processes on this machine; ``"dask"``: joblib's Dask backend
        on a ``dask.distributed`` cluster; ``"sequential"``: in this process.
    n_jobs : int
        Worker processes for ``"loky"`` (joblib convention, -1 = all cores).
    snapshot_at : sequence of int
        Particle counts at which every sample keeps a lattice snapshot.
    checkpoint_dir : path, optional
        Directory of the per-sample checkpoints ``checkpoint_dir/checkpoint_<k>.npz`` (see
        :func:`sim.checkpoint.run_resumable`); None: no checkpoints.
    checkpoint_every : int, optional
        Steps between a sample's checkpoints; needs ``checkpoint_dir``.
    resume : bool
        Continue each sample from its checkpoint in ``checkpoint_dir`` where one exists.
    client : dask.distributed.Client, optional
        The cluster for ``"dask"`` (default: the current client).
    loky_backend : joblib backend, optional
        What ``"loky"`` runs on: a joblib backend name or instance (default ``"loky"``), e.g.
        one whose workers exit with their parent (``pileimg._parallel.loky_backend()``).
    on_sample : callable, optional
        Called with each :class:`SampleResult` as it arrives (in index order), e.g. a progress bar.
    on_progress : callable, optional
        ``on_progress(index, state)`` after each chunk of steps; sequential backend only (the
        other backends run samples in other processes and report per sample).

    Returns
    -------
    EnsembleResult
        Identical for every backend and worker count.

    Examples
    --------
    Two small dry heaps, one after the other in this process:

    >>> from sim.params import SimParams
    >>> ens = run_ensemble(SimParams(L=32, particles=60, inject_every=4), n_samples=2, seed=1, backend="sequential")
    >>> [s.completed for s in ens.samples], ens.conservation_errors()
    ([True, True], [])
    >>> [s.counters["injected"] for s in ens.samples]
    [60, 60]
    >>> final = ens.final_profiles()  # x(h) of both sides of every final heap, lattice units
    >>> list(final.columns), sorted(final["sample"].unique())
    (['sample', 'time', 'side', 'h', 'x'], ['0', '1'])
    """
    import joblib

    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if kernel not in ("fast", "dense"):
        raise InputError(f"kernel must be 'fast' or 'dense', got {kernel!r}")
    seeds = sample_seeds(seed, n_samples)
    t0 = time.perf_counter()
    kw = dict(kernel=kernel, snapshot_at=tuple(snapshot_at), checkpoint_dir=checkpoint_dir, checkpoint_every=checkpoint_every, resume=resume)
    tasks = [joblib.delayed(run_sample)(params, index=k, seed=sd, **kw) for k, sd in enumerate(seeds)]

    def collect(results: Iterable[SampleResult]) -> list[SampleResult]:
        out = []
        for r in results:
            if on_sample is not None:
                on_sample(r)
            out.append(r)
        return out

    if backend == "sequential":
        def progress(k: int) -> Callable[[SimState], None] | None:
            return None if on_progress is None else (lambda st: on_progress(k, st))

        samples = collect(run_sample(params, index=k, seed=sd, on_progress=progress(k), **kw) for k, sd in enumerate(seeds))  # type: ignore[arg-type]
    elif backend == "loky":
        with joblib.Parallel(n_jobs=n_jobs, backend="loky" if loky_backend is None else loky_backend, return_as="generator") as par:
            samples = collect(par(tasks))
    else:
        dask_client = _dask_client(client)
        with joblib.parallel_config(backend="dask", client=dask_client):
            with joblib.Parallel(return_as="generator") as par:
                samples = collect(par(tasks))
    return EnsembleResult(params, int(seed), kernel, samples, backend, time.perf_counter() - t0)
