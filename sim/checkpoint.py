"""Resumable runs of one sample: a chunked loop over ``sim.engine.advance`` with atomic checkpoints.

A checkpoint is a compressed ``.npz`` holding the whole :class:`sim.lattice.SimState`
(``SimState.to_arrays``), the parameters (JSON), the seed, the kernel, the particle counts at
which snapshots are wanted and the snapshots already taken. It is written atomically
(``sim._files.write_npz``), so a run killed at any moment leaves either the previous checkpoint
or the new one, never a broken file. Because the random numbers are a pure function of
(seed, step, site, purpose), a run resumed from a checkpoint is bit-identical to an
uninterrupted one.

Snapshots are taken right after the step in which the n-th particle is injected, like
``sim.engine.simulate`` (``advance(..., stop_at_injected=n)`` stops there).
"""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.errors import ConfigError, InputError
from sim._files import read_npz, write_npz
from sim.engine import SimResult, simulate
from sim.lattice import SimState, Snapshot
from sim.params import SimParams

__all__ = ["save_checkpoint", "load_checkpoint", "Checkpoint", "run_resumable"]

log = logging.getLogger(__name__)

_FORMAT = 1
_STATE_KEYS = ("cells", "flags", "step", "next_injection", "counters", "counter_names")


@dataclass
class Checkpoint:
    """What a checkpoint file holds.

    Attributes
    ----------
    state : SimState
        The whole state of the heap at the checkpoint (lattice ``cells``, ``flags`` uint8 (L, L),
        step, next injection, counters).
    params : SimParams
        The model the run was started with.
    seed : int
        Seed of this sample, ``0 <= seed < 2**64``.
    kernel : {"fast", "dense"}
        Kernel that wrote the checkpoint (a resumed run may use the other one).
    snapshot_at : tuple of int
        Particle counts at which the run keeps a snapshot, sorted, each in [1, N].
    snapshots : list of Snapshot
        The snapshots already taken, in the order of ``snapshot_at``.
    """

    state: SimState
    params: SimParams
    seed: int
    kernel: str
    snapshot_at: tuple[int, ...]
    snapshots: list[Snapshot] = field(default_factory=list)


def save_checkpoint(path: str | os.PathLike[str], ckpt: Checkpoint) -> Path:
    """Write *ckpt* to *path* (``.npz``) atomically and return the path.

    Parameters
    ----------
    path : path
        Target ``.npz``.
    ckpt : Checkpoint
        State, parameters, seed, kernel and snapshots.

    Returns
    -------
    Path
        *path*.
    """
    arrays: dict[str, np.ndarray] = dict(ckpt.state.to_arrays())
    arrays["format"] = np.array(_FORMAT, dtype=np.int64)
    arrays["params_json"] = np.array(json.dumps(ckpt.params.to_dict(), sort_keys=True))
    arrays["seed"] = np.array(ckpt.seed, dtype=np.uint64)
    arrays["kernel"] = np.array(ckpt.kernel)
    arrays["snapshot_at"] = np.asarray(ckpt.snapshot_at, dtype=np.int64)
    L = ckpt.state.L
    arrays["snap_n"] = np.array([s.n_injected for s in ckpt.snapshots], dtype=np.int64)
    arrays["snap_step"] = np.array([s.step for s in ckpt.snapshots], dtype=np.int64)
    arrays["snap_cells"] = np.array([s.cells for s in ckpt.snapshots], dtype=np.uint8).reshape(-1, L, L)
    arrays["snap_flags"] = np.array([s.flags for s in ckpt.snapshots], dtype=np.uint8).reshape(-1, L, L)
    return write_npz(path, arrays)


def load_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    InputError
        Missing, unreadable or foreign file.

    Parameters
    ----------
    path : path
        A file written by :func:`save_checkpoint`.

    Returns
    -------
    Checkpoint
    """
    p = Path(path)
    try:
        d = read_npz(p, what="checkpoint")
    except InputError as exc:
        if not p.exists():
            raise
        raise InputError(f"{exc}; run again without --resume (with --fresh) to start afresh") from exc
    missing = [k for k in (*_STATE_KEYS, "format", "params_json", "seed", "kernel", "snapshot_at") if k not in d]
    if missing:
        raise InputError(f"{p}: not a pileimg simulator checkpoint (missing {missing[0]!r})")
    if int(d["format"]) != _FORMAT:
        raise InputError(f"{p}: checkpoint format {int(d['format'])} is not supported (expected {_FORMAT})")
    try:
        state = SimState.from_arrays({k: d[k] for k in _STATE_KEYS})
        params = SimParams.from_dict(json.loads(str(d["params_json"])))
    except (ValueError, KeyError, TypeError) as exc:  # InputError and ConfigError are ValueErrors
        raise InputError(f"{p}: a damaged checkpoint ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__}); "
                         "run again without --resume (with --fresh) to start afresh") from exc
    snaps = [
        Snapshot(int(n), int(s), c.copy(), f.copy())
        for n, s, c, f in zip(d["snap_n"], d["snap_step"], d["snap_cells"], d["snap_flags"])
    ]
    return Checkpoint(
        state=state,
        params=params,
        seed=int(d["seed"]),
        kernel=str(d["kernel"]),
        snapshot_at=tuple(int(v) for v in d["snapshot_at"]),
        snapshots=snaps,
    )


def _check_compatible(ckpt: Checkpoint, params: SimParams, seed: int, snapshot_at: tuple[int, ...], path: Path) -> None:
    mine, theirs = params.to_dict(), ckpt.params.to_dict()
    for key in sorted(set(mine) | set(theirs)):
        if mine.get(key) != theirs.get(key):
            raise ConfigError(
                f"{path}: checkpoint was written with {key} = {theirs.get(key)!r}, this run has {mine.get(key)!r}; "
                "use the same parameters or another output directory"
            )
    if ckpt.seed != seed:
        raise ConfigError(f"{path}: checkpoint was written with seed {ckpt.seed}, this run has {seed}")
    if ckpt.snapshot_at != snapshot_at:
        raise ConfigError(
            f"{path}: checkpoint was written with snapshots at {list(ckpt.snapshot_at)}, this run asks for {list(snapshot_at)}"
        )


def _normalise_snapshots(snapshot_at: Sequence[int], n_particles: int) -> tuple[int, ...]:
    out = sorted({int(n) for n in snapshot_at})
    bad = [n for n in out if n < 1 or n > n_particles]
    if bad:
        raise InputError(f"snapshot particle counts must be in [1, {n_particles}], got {bad[0]}")
    return tuple(out)


def run_resumable(
    params: SimParams,
    *,
    seed: int,
    kernel: str = "fast",
    snapshot_at: Sequence[int] = (),
    checkpoint_path: str | os.PathLike[str] | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    chunk_steps: int = 65536,
    on_checkpoint: Callable[[SimState], None] | None = None,
    on_progress: Callable[[SimState], None] | None = None,
) -> SimResult:
    """Run one sample to completion (:func:`sim.engine.simulate`), checkpointing every ``checkpoint_every`` steps.

    Parameters
    ----------
    params : SimParams
        The model.
    seed : int
        Seed of this sample, ``0 <= seed < 2**64``.
    kernel : {"fast", "dense"}
        Kernel passed to ``sim.engine.advance`` (both give bit-identical lattices).
    snapshot_at : sequence of int
        Particle counts at which to keep a copy of the lattice (time series).
    checkpoint_path : path, optional
        Checkpoint file (``.npz``). Needed for ``checkpoint_every`` and ``resume``.
    checkpoint_every : int, optional
        Steps between checkpoints; a final checkpoint is written at the end.
    resume : bool
        Continue from ``checkpoint_path`` if it exists (its parameters, seed and snapshot list
        must equal these: else :class:`ConfigError`; the kernel may differ, both give the same
        lattices); without the file the run starts afresh.
    chunk_steps : int
        Steps per ``advance`` call when no checkpoint or snapshot is due sooner.
    on_checkpoint : callable, optional
        Called with the state after each checkpoint is written (e.g. tests).
    on_progress : callable, optional
        Called with the state after each ``advance`` call (e.g. a progress bar).

    Returns
    -------
    SimResult
        With ``resumed_from_step`` and ``n_checkpoints`` set.
    """
    t0 = time.perf_counter()
    snaps_wanted = _normalise_snapshots(snapshot_at, params.particles)
    path = Path(checkpoint_path) if checkpoint_path is not None else None
    if checkpoint_every is not None:
        if isinstance(checkpoint_every, bool) or int(checkpoint_every) < 1:
            raise InputError(f"checkpoint_every must be a positive number of steps, got {checkpoint_every!r}")
        if path is None:
            raise InputError("checkpoint_every needs a checkpoint_path")
    if resume and path is None:
        raise InputError("resume needs a checkpoint_path")
    if int(chunk_steps) < 1:
        raise InputError(f"chunk_steps must be >= 1, got {chunk_steps}")

    state: SimState | None = None
    snapshots: list[Snapshot] = []
    resumed_from: int | None = None
    if resume and path is not None and path.exists():
        ckpt = load_checkpoint(path)
        _check_compatible(ckpt, params, int(seed), snaps_wanted, path)
        state, snapshots, resumed_from = ckpt.state, list(ckpt.snapshots), ckpt.state.step
        log.info("resuming %s at step %d", path, resumed_from)
    if state is not None and state.L != params.L:
        raise InputError(f"state is {state.L} x {state.L}, params.L = {params.L}")

    def write_ckpt(st: SimState, taken: list[Snapshot]) -> None:
        assert path is not None
        save_checkpoint(path, Checkpoint(st, params, int(seed), kernel, snaps_wanted, taken))
        if on_checkpoint is not None:
            on_checkpoint(st)

    out = simulate(
        params, seed=seed, kernel=kernel, snapshot_at=snaps_wanted, callback=on_progress, chunk_steps=int(chunk_steps),
        state=state, snapshots=snapshots, checkpoint_every=None if checkpoint_every is None else int(checkpoint_every),
        on_checkpoint=write_ckpt if path is not None else None,
    )
    if path is not None and checkpoint_every is not None:
        write_ckpt(out.state, out.snapshots)  # the final state, so a --resume of a finished run does nothing
        out.n_checkpoints += 1
    out.resumed_from_step = resumed_from
    out.timings["total"] = time.perf_counter() - t0
    return out
