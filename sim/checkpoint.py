"""Resumable runs of one sample: a chunked loop over ``sim.engine.advance`` with atomic checkpoints.

A checkpoint is a compressed ``.npz`` holding the whole :class:`sim.lattice.SimState`
(``SimState.to_arrays``), the parameters (JSON), the seed, the kernel, the particle counts at
which snapshots are wanted and the snapshots already taken. It is written atomically
(``pileimg.io.atomic``), so a run killed at any moment leaves either the previous checkpoint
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

from pileimg.errors import ConfigError, InputError
from pileimg.io.files import load_npz, save_npz
from sim.lattice import SimState
from sim.params import SimParams

__all__ = ["Snapshot", "RunOutcome", "save_checkpoint", "load_checkpoint", "Checkpoint", "run_resumable"]

log = logging.getLogger(__name__)

_FORMAT = 1
_STATE_KEYS = ("cells", "flags", "step", "next_injection", "counters", "counter_names")


@dataclass(frozen=True)
class Snapshot:
    """The lattice right after the step in which particle ``n_injected`` was injected.

    Attributes
    ----------
    n_injected : int
        Particles injected so far.
    step : int
        Steps done.
    cells, flags : ndarray of uint8, shape (L, L)
        Copies of the lattice arrays.
    """

    n_injected: int
    step: int
    cells: np.ndarray
    flags: np.ndarray


@dataclass
class Checkpoint:
    """What a checkpoint file holds."""

    state: SimState
    params: SimParams
    seed: int
    kernel: str
    snapshot_at: tuple[int, ...]
    snapshots: list[Snapshot] = field(default_factory=list)


@dataclass
class RunOutcome:
    """Result of :func:`run_resumable`.

    Attributes
    ----------
    state : SimState
        The final state.
    completed : bool
        Whether the run reached ``sim.engine.is_done`` (False: stopped by ``max_steps``).
    snapshots : list of Snapshot
        In increasing particle count.
    resumed_from_step : int or None
        Step of the checkpoint the run resumed from, None for a fresh start.
    n_checkpoints : int
        Checkpoints written by this call.
    wall_s : float
        Wall-clock time of this call (s).
    """

    state: SimState
    completed: bool
    snapshots: list[Snapshot]
    resumed_from_step: int | None
    n_checkpoints: int
    wall_s: float


def save_checkpoint(path: str | os.PathLike[str], ckpt: Checkpoint) -> Path:
    """Write *ckpt* to *path* (``.npz``) atomically and return the path."""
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
    return save_npz(path, arrays)


def load_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    InputError
        Missing, unreadable or foreign file.
    """
    p = Path(path)
    try:
        d = load_npz(p, what="checkpoint")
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
) -> RunOutcome:
    """Run one sample to completion, checkpointing every ``checkpoint_every`` steps.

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
    RunOutcome
    """
    from sim.engine import advance, is_done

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
    if state is None:
        state = SimState.new(params.L)
    if state.L != params.L:
        raise InputError(f"state is {state.L} x {state.L}, params.L = {params.L}")

    max_steps = params.max_steps_value
    n_ckpt = 0
    next_ckpt = None if checkpoint_every is None else (state.step // checkpoint_every + 1) * checkpoint_every
    pending = [n for n in snaps_wanted if n > (snapshots[-1].n_injected if snapshots else 0)]

    def write_ckpt() -> None:
        nonlocal n_ckpt
        assert path is not None
        save_checkpoint(path, Checkpoint(state, params, int(seed), kernel, snaps_wanted, snapshots))
        n_ckpt += 1
        if on_checkpoint is not None:
            on_checkpoint(state)

    done = is_done(state, params)
    while not done and state.step < max_steps:
        limit = min(int(chunk_steps), max_steps - state.step)
        if next_ckpt is not None:
            limit = min(limit, next_ckpt - state.step)
        # advance stops right after the step that injects particle pending[0]
        advance(state, params, limit, seed=seed, kernel=kernel, stop_when_done=True, stop_at_injected=pending[0] if pending else 0)
        if on_progress is not None:
            on_progress(state)
        if pending and state.counter("injected") >= pending[0]:
            if state.counter("injected") != pending[0]:  # one injection per step at most: cannot happen
                raise RuntimeError(f"snapshot at {pending[0]} particles was stepped over")
            snapshots.append(Snapshot(pending[0], state.step, state.cells.copy(), state.flags.copy()))
            pending.pop(0)
        done = is_done(state, params)
        if next_ckpt is not None and state.step >= next_ckpt:
            write_ckpt()
            next_ckpt += int(checkpoint_every)  # type: ignore[arg-type]
    if path is not None and checkpoint_every is not None:
        write_ckpt()  # the final state, so a --resume of a finished run does nothing
    if not done:
        log.warning("run stopped at the step cap %d before it settled (%d of %d injected)", max_steps, state.counter("injected"), params.particles)
    return RunOutcome(state, bool(done), snapshots, resumed_from, n_ckpt, time.perf_counter() - t0)
