"""Driver of one sample: ``advance`` a state by n steps, or ``simulate`` a whole heap.

Both kernels ("fast": ``sim.kernels.fast_advance``; "dense": ``sim.reference.dense_step``)
give bit-identical states for the same seed; the step order is documented in
``sim.reference``. The state holds its own step counter and every random number is a function
of (seed, step, site, purpose), so a run split into chunks (or stopped and resumed from a
saved state) equals the uninterrupted run bit for bit.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from sim.errors import InputError
from sim import lattice as lat
from sim import reference
from sim.reference import Prepared
from sim.lattice import SimState, Snapshot
from sim.params import SimParams
from sim.rng import check_seed
from sim.rules import (
    REDISTRIBUTION_RULES,
    WET_BLOCKING_RULES,
    compile_table,
)

__all__ = ["Prepared", "prepare", "advance", "is_done", "simulate", "SimResult", "KERNELS"]

log = logging.getLogger(__name__)

KERNELS = ("fast", "dense")


@functools.lru_cache(maxsize=8)
def _geometry(L: int, side_walls: str) -> tuple[np.ndarray, ...]:
    from sim.kernels import geometry_codes

    nbr = lat.neighbour_table(L)
    refl = lat.reflection_table(L, side_walls)
    inbox = nbr >= 0
    safe = np.where(inbox, nbr, 0).astype(np.int32)
    geo, offs = geometry_codes(nbr, L)
    for a in (nbr, refl, inbox, safe, geo, offs):
        a.setflags(write=False)
    return nbr, refl, inbox, safe, geo, offs


@functools.lru_cache(maxsize=8)
def prepare(params: SimParams) -> Prepared:
    """Neighbour and reflection tables, the compiled collision table and resolved options.

    Parameters
    ----------
    params : SimParams
        The options (cached per distinct value).

    Returns
    -------
    Prepared
        Read-only tables for both kernels.
    """
    nbr, refl, inbox, safe, _geo, _offs = _geometry(params.L, params.side_walls)
    j, i = lat.source_site(params.L)
    j -= params.source_drop
    sites = np.arange(params.L * params.L, dtype=np.int64)
    sites.setflags(write=False)
    return Prepared(
        params=params,
        L=params.L,
        nbr=nbr,
        inbox=inbox,
        safe_nbr=safe,
        refl=refl,
        sites=sites,
        source=j * params.L + i,
        table=compile_table(params.collision_table, params.p),
        redist_rule=REDISTRIBUTION_RULES[params.redistribution],
        wet_rule=WET_BLOCKING_RULES[params.wet_blocking],
        g_up=params.g_up_value,
        eta_event=params.eta_event,
    )


@functools.lru_cache(maxsize=8)
def _kernel_inputs(params: SimParams) -> tuple:
    """The fast kernel's parameter and table tuples (``sim.kernels.KernelParams``, ``KernelTables``)."""
    from sim import kernels

    prep = prepare(params)
    _nbr, refl, _inbox, _safe, geo, offs = _geometry(params.L, params.side_walls)
    prm = kernels.KernelParams(
        L=prep.L,
        source=prep.source,
        n_particles=params.particles,
        inject_every=params.inject_every,
        p=float(params.p),
        g=float(params.g),
        eta=float(params.eta),
        eta_event=float(prep.eta_event),
        s_steer=float(params.s),
        g_up=float(prep.g_up),
        redist_rule=prep.redist_rule,
        wet_rule=prep.wet_rule,
        supported_join=bool(params.supported_rest_joins_heap),
        max_hops=params.max_hops,
    )
    t = prep.table
    tab = kernels.KernelTables(geo=geo, offs=offs, refl=refl, n_out=t.n_out, out_cell=t.out_cell,
                               out_extra=t.out_extra, cum=t.cum)
    return prm, tab


def _check_state(state: SimState, params: SimParams) -> None:
    if not isinstance(state, SimState):
        raise InputError(f"state must be a SimState, got {type(state).__name__}")
    if state.L != params.L:
        raise InputError(f"state is {state.L} x {state.L} but params.L = {params.L}")


def _check_kernel(kernel: str) -> None:
    if kernel not in KERNELS:
        raise InputError(f"kernel must be one of {KERNELS}, got {kernel!r}")


def is_done(state: SimState, params: SimParams) -> bool:
    """True when all particles are injected and the state can no longer change.

    Parameters
    ----------
    state : SimState
        The lattice (``state.L`` must equal ``params.L``).
    params : SimParams
        The options.

    Returns
    -------
    bool
    """
    _check_state(state, params)
    return reference.dense_is_done(
        state.cells.reshape(-1), state.flags.reshape(-1), state.counter("injected"), prepare(params)
    )


def _run_fast(
    state: SimState, prep: Prepared, n_steps: int, seed: int, stop_when_done: bool, stop_at_injected: int
) -> int:
    from sim import kernels

    params = prep.params
    scalars = np.array([state.step, state.next_injection, kernels.STATUS_OK], dtype=np.int64)
    prm, tab = _kernel_inputs(params)
    done = kernels.fast_advance(
        state.cells.reshape(-1),
        state.flags.reshape(-1),
        state.counters,
        scalars,
        int(n_steps),
        np.uint64(seed),
        prm,
        tab,
        bool(stop_when_done),
        int(stop_at_injected),
    )
    state.step = int(scalars[0])
    state.next_injection = int(scalars[1])
    if scalars[2] == kernels.STATUS_MAX_HOPS:
        raise InputError(f"redistribution needed more than max_hops = {params.max_hops} hops (the lattice is full)")
    return int(done)


def _run_dense(
    state: SimState, prep: Prepared, n_steps: int, seed: int, stop_when_done: bool, stop_at_injected: int
) -> int:
    c = state.cells.reshape(-1)
    f = state.flags.reshape(-1)
    for done in range(n_steps):
        if stop_when_done and reference.dense_is_done(c, f, state.counter("injected"), prep):
            return done
        reference.dense_step(state, prep, seed)
        if stop_at_injected > 0 and state.counter("injected") >= stop_at_injected:
            return done + 1
    return n_steps


def advance(
    state: SimState,
    params: SimParams,
    n_steps: int,
    *,
    seed: int,
    kernel: str = "fast",
    stop_when_done: bool = False,
    stop_at_injected: int = 0,
) -> int:
    """Advance *state* in place by *n_steps* steps.

    Parameters
    ----------
    state : SimState
        The lattice (L x L) and counters; its ``step`` keys the random numbers.
    params : SimParams
        The options (``params.L`` must equal ``state.L``).
    n_steps : int
        Steps to run (>= 0).
    seed : int
        Root seed, 0 <= seed < 2**64.
    kernel : {"fast", "dense"}
        Active-set numba kernel or the dense numpy reference; results are bit-identical.
    stop_when_done : bool
        Stop early, before a step, once ``is_done`` holds.
    stop_at_injected : int
        Stop right after the step in which the injected count reaches this value (0: never).

    Returns
    -------
    int
        The number of steps run.
    """
    _check_state(state, params)
    _check_kernel(kernel)
    seed = check_seed(seed)
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
        raise InputError(f"n_steps must be a non-negative integer, got {n_steps!r}")
    prep = prepare(params)
    runner = _run_fast if kernel == "fast" else _run_dense
    return runner(state, prep, int(n_steps), seed, stop_when_done, int(stop_at_injected))


@dataclass
class SimResult:
    """Outcome of one sample (:func:`simulate`, and :func:`sim.checkpoint.run_resumable`).

    Attributes
    ----------
    state : SimState
        The final state.
    params : SimParams
        The options of the run.
    seed : int
        The sample's root seed.
    kernel : str
        The kernel that ran the steps.
    completed : bool
        True if the run ended done (all injected, all at rest); False if it hit ``max_steps``.
    snapshots : list of Snapshot
        Lattices at the requested injected counts (in increasing order).
    timings : dict
        Wall-clock seconds: ``"kernel"`` (time inside ``advance``) and ``"total"``.
    resumed_from_step : int or None
        Step of the checkpoint the run resumed from; None for a fresh start.
    n_checkpoints : int
        Checkpoints written during the run.
    """

    state: SimState
    params: SimParams
    seed: int
    kernel: str
    completed: bool
    snapshots: list[Snapshot] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    resumed_from_step: int | None = None
    n_checkpoints: int = 0

    @property
    def counters(self) -> dict[str, int]:
        """Counters of the final state, plus ``steps``.

        Returns
        -------
        dict of str to int
        """
        return self.state.counters_dict()

    @property
    def wall_s(self) -> float:
        """Wall-clock time of the run (s), ``timings["total"]``.

        Returns
        -------
        float
        """
        return float(self.timings.get("total", 0.0))


def _positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InputError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def simulate(
    params: SimParams,
    *,
    seed: int,
    kernel: str = "fast",
    snapshot_at: Iterable[int] = (),
    callback: Callable[[SimState], None] | None = None,
    chunk_steps: int = 65536,
    state: SimState | None = None,
    snapshots: Sequence[Snapshot] = (),
    checkpoint_every: int | None = None,
    on_checkpoint: Callable[[SimState, list[Snapshot]], None] | None = None,
) -> SimResult:
    """Grow one heap: inject ``params.particles`` and run until everything is at rest.

    The one driver of a sample: :func:`sim.checkpoint.run_resumable` is this function with
    ``on_checkpoint`` writing a file.

    Parameters
    ----------
    params : SimParams
        The options.
    seed : int
        Root seed, 0 <= seed < 2**64.
    kernel : {"fast", "dense"}
        Which kernel runs the steps (same result).
    snapshot_at : iterable of int
        Injected-particle counts (1..N) at which to copy the lattice.
    callback : callable, optional
        ``callback(state)`` is called after each chunk of steps (progress).
    chunk_steps : int
        Steps per chunk between callbacks.
    state : SimState, optional
        Resume from this state (e.g. a checkpoint) instead of an empty box; snapshots whose
        count is already reached are not taken.
    snapshots : sequence of Snapshot
        Snapshots taken before *state* (a resumed run); the result's list starts with them.
    checkpoint_every : int, optional
        Call ``on_checkpoint`` every this many steps (counted from step 0).
    on_checkpoint : callable, optional
        ``on_checkpoint(state, snapshots)``, e.g. to save a checkpoint.

    Returns
    -------
    SimResult
        Bit-identical for every ``kernel``, ``chunk_steps`` and checkpoint schedule.
    """
    _check_kernel(kernel)
    seed = check_seed(seed)
    chunk = _positive_int(chunk_steps, "chunk_steps")
    every = None if checkpoint_every is None else _positive_int(checkpoint_every, "checkpoint_every")
    targets = sorted({int(n) for n in snapshot_at})
    for n in targets:
        if not 1 <= n <= params.particles:
            raise InputError(f"snapshot_at values must be in [1, {params.particles}], got {n}")
    t0 = time.perf_counter()
    if state is None:
        state = SimState.new(params.L)
    _check_state(state, params)
    pending = [n for n in targets if n > state.counter("injected")]
    taken = list(snapshots)
    kernel_s = 0.0
    n_ckpt = 0
    max_steps = params.max_steps_value
    next_ckpt = None if every is None else (state.step // every + 1) * every
    done = is_done(state, params)
    while not done and state.step < max_steps:
        n = min(chunk, max_steps - state.step)
        if next_ckpt is not None:
            n = min(n, next_ckpt - state.step)
        t1 = time.perf_counter()
        # advance stops right after the step that injects particle pending[0]
        advance(state, params, n, seed=seed, kernel=kernel, stop_when_done=True, stop_at_injected=pending[0] if pending else 0)
        kernel_s += time.perf_counter() - t1
        if pending and state.counter("injected") >= pending[0]:
            if state.counter("injected") != pending[0]:  # one injection per step at most: cannot happen
                raise RuntimeError(f"snapshot at {pending[0]} particles was stepped over")
            taken.append(Snapshot(pending.pop(0), state.step, state.cells.copy(), state.flags.copy()))
        if callback is not None:
            callback(state)
        done = is_done(state, params)
        if next_ckpt is not None and every is not None and state.step >= next_ckpt:
            if on_checkpoint is not None:
                on_checkpoint(state, taken)
            n_ckpt += 1
            next_ckpt += every
    if not done:
        log.warning("run stopped at the step cap %d before it settled (%d of %d injected)",
                    max_steps, state.counter("injected"), params.particles)
    return SimResult(
        state=state,
        params=params,
        seed=seed,
        kernel=kernel,
        completed=bool(done),
        snapshots=taken,
        timings={"kernel": kernel_s, "total": time.perf_counter() - t0},
        n_checkpoints=n_ckpt,
    )
