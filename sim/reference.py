"""The dense reference kernel: every site, every step, in plain numpy, mirroring docs/model.md.

One time step t (``state.step``) is the following sequence of sub-steps. Each sub-step acts
on all sites at once and sees the lattice as the previous sub-step left it (this is how the
synchronous update is made exact); the numbers in brackets are the rule numbers of
docs/model.md. Every random number is ``u(seed, t, site, purpose)`` from ``sim.rng``, so no
visiting order matters except where the spec fixes one (redistribution, in increasing site
index).

1. [1] Injection. If all N are not yet injected and ``t >= next_injection``: if the source
   site (top row, column L // 2) holds no particle at all, a non-heap rest particle is put
   there and ``next_injection = t + inject_every``; otherwise the injection waits one step
   (counter ``injection_waits``) and is tried again at t + 1.
2. [2, 10] Gravity on rest particles, decided on the lattice as it is now and then applied:
   with u = u(P_GRAVITY), direction k = 4 if u < g/2, k = 5 if g/2 <= u < g, none otherwise.
   The particle starts to move along k if the neighbour along k is inside the box and holds
   no rest particle, and its own bit k is free (exclusion). A blocked particle may move only
   if neither lower neighbour holds a heap particle. A particle set into motion loses all
   flags (no longer heap, blocked or sustained).
3. [3] Free-flight steering. A moving particle whose two lower neighbours hold no rest
   particle (outside the box counts as empty) is steered; at one site the directions are
   taken in the order k = 1, 2, 4, 5, each particle at most once: 1 -> 5 and 2 -> 4 with
   probability g_up, 4 -> 5 and 5 -> 4 with probability s (u(P_STEER + k) < prob), only if the
   target bit is free at that moment.
4. [4] Heap collisions. At a site holding a heap particle every moving particle stops and
   becomes an extra rest particle of kind "heap collision".
5. [5] Free collisions, at the other sites: the 7-bit configuration is looked up in the
   compiled collision table (``sim.rules``); with u(P_COLLIDE) the outcome is the first whose
   cumulative probability exceeds u. Particles that stop beyond the one rest bit become extra
   rest particles of kind "free".
   4b. [10, option ``wet_blocking="collision"``] Each site where sub-step 4 stopped movers:
   its heap particle, if not blocked, becomes blocked if u(``P_EVENT``) < kappa * eta.
   5b. [10, options ``wet_blocking="contact"``, ``"contact-mark"``] A site without a rest
   particle that holds moving particles and has a heap particle as a lower neighbour (decided
   on the lattice as it is now) draws u(``P_STICK``) < kappa * eta. "contact": its mover with
   the lowest k stops there and joins the heap, blocked. "contact-mark": its lower heap
   neighbours (k = 4, 5) become blocked. Counter ``blocked`` counts newly blocked particles.
6. [7] Bottom plate. A particle in row 0 moving along k = 4 or 5 (in this order) is stopped
   with probability p (u(P_PLATE + k - 4) < p): it becomes the site's rest particle, a heap
   particle sustained by the bottom, or, if the site already has one, an extra of kind "plate".
   Otherwise it is reflected in sub-step 9.
7. [6, 10] Redistribution. Sites with extra rest particles are processed in increasing site
   index; at a site the extras leave one at a time (heap-collision ones first, then free,
   then plate; e = 0, 1, ... their index). Hop h of extra e uses u(origin site,
   ``redistribution_purpose(e, h)``): from the current site the particle goes to a neighbour
   chosen as ``candidates[int(u * n)]`` among the in-box neighbours (k order) that hold no rest
   particle (rule "free-not-up": those with k not in {1, 2} if any; "free-not-down": those with
   k not in {4, 5} if any); it lands there. If there is none it hops to ``inbox[int(u * n)]``
   and repeats. Rule "blind-walk": it always hops to ``inbox[int(u * n)]`` and lands there if
   that site holds no rest particle, else repeats from there. The lattice is updated as each
   particle lands. A heap-collision or plate extra lands as a heap particle (sustained if it
   lands in row 0); a heap-collision extra is blocked if u(origin, ``block_purpose(e)``) < eta.
   Option ``wet_blocking="hop"``: a heap-collision extra not blocked so is blocked if
   u(origin, P_EVENT + ((1 + e + 16 h) << 8)) < kappa * eta for one of its hops h = 0 .. hops - 1.
   A free extra lands as a non-heap rest particle. More than ``max_hops`` hops -> error.
8. [11] Supported free rest particles (option ``supported_rest_joins_heap``). A non-heap rest
   particle whose two lower neighbours each hold a rest particle or lie outside the box (plate
   or side wall) joins the heap (sustained if in row 0).
9. [8, 9] Walls and propagation. Every moving particle moves to its neighbour along k. One
   whose neighbour is outside the box stays on its site with the direction given by
   ``sim.lattice.reflection_table`` (specular; backwards at corners), or is removed by an open
   side wall (counter ``removed``). Then ``step = t + 1``.

The run is *done* when all N particles are injected, nothing moves and no rest particle could
be set into motion by gravity: the state can no longer change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.errors import InputError
from sim import lattice as lat
from sim import rng
from sim._bits import (
    K_FREE,
    K_HEAPCOLL,
    K_PLATE,
    P_EVENT,
    P_STICK,
    R_BLIND_WALK,
    R_FREE_NOT_DOWN,
    R_FREE_NOT_UP,
    W_COLLISION,
    W_CONTACT,
    W_CONTACT_MARK,
    W_HOP,
)
from sim.params import SimParams
from sim.rules import CompiledTable

__all__ = ["Prepared", "dense_step", "dense_is_done", "release_extra"]

# preferred directions of the redistribution rules (codes of sim.rules.REDISTRIBUTION_RULES)
_PREFERRED = {R_FREE_NOT_UP: (0, 3, 4, 5), R_FREE_NOT_DOWN: (0, 1, 2, 3)}
# lowest set bit of a 6-bit mover mask (the mover that sticks under wet_blocking="contact")
_LOWBIT = np.array([m & -m for m in range(64)], dtype=np.uint8)


def _bit(c: np.ndarray, k: int) -> np.ndarray:
    return ((c >> k) & 1).astype(bool)


@dataclass(frozen=True)
class Prepared:
    """Tables derived from the parameters, shared by both kernels (read-only arrays; built by ``sim.engine.prepare``).

    Sites are flat indices ``row * L + column`` (row 0 on the plate); k = 0..5 are the six
    lattice directions.

    Attributes
    ----------
    params : SimParams
        The options these tables were built from.
    L : int
        Box size in sites (L x L).
    nbr : ndarray of int32, shape (6, L*L)
        Flat index of the neighbour along k, -1 outside the box (``sim.lattice.neighbour_table``).
    inbox : ndarray of bool, shape (6, L*L)
        True where the neighbour along k is inside the box.
    safe_nbr : ndarray of int32, shape (6, L*L)
        ``nbr`` with 0 outside the box, for indexing; masked by ``inbox``.
    refl : ndarray of int8, shape (6, L*L)
        New direction of a particle whose next site along k is outside the box, or ``REMOVE``
        (``sim.lattice.reflection_table``).
    sites : ndarray of int64, shape (L*L,)
        ``arange(L*L)``.
    source : int
        Flat index of the injection site (top row, column ``L // 2``, ``source_drop`` rows lower).
    table : CompiledTable
        The free-collision table compiled for dissipation p (``sim.rules.compile_table``).
    redist_rule : int
        Code of the redistribution target rule (``sim.rules.REDISTRIBUTION_RULES``).
    wet_rule : int
        Code of the wet-sand blocking rule (``sim.rules.WET_BLOCKING_RULES``).
    g_up : float
        Steering probability per step of upward movers (``SimParams.g_up_value``).
    eta_event : float
        The wet rule's event probability ``wet_kappa * eta`` (0 for ``"landing"``).
    """

    params: SimParams
    L: int
    nbr: np.ndarray  # int32 (6, L*L), -1 outside
    inbox: np.ndarray  # bool (6, L*L)
    safe_nbr: np.ndarray  # int32 (6, L*L), outside -> 0 (masked by inbox)
    refl: np.ndarray  # int8 (6, L*L)
    sites: np.ndarray  # int64 (L*L,)
    source: int
    table: CompiledTable
    redist_rule: int
    wet_rule: int
    g_up: float
    eta_event: float  # wet_kappa * eta, the wet rule's event probability


def _lower(prep: Prepared, values: np.ndarray, k: int) -> np.ndarray:
    """values at the neighbour along k (k = 4, 5), False where that neighbour is outside."""
    return prep.inbox[k] & values[prep.safe_nbr[k]]


def dense_is_done(c: np.ndarray, f: np.ndarray, injected: int, prep: Prepared) -> bool:
    """True when all particles are injected and the flat state (c, f) can no longer change.

    Parameters
    ----------
    c, f : ndarray of uint8, shape (L*L,)
        Flat cells and flags.
    injected : int
        Particles injected so far.
    prep : Prepared
        Tables of the run.

    Returns
    -------
    bool
    """
    if injected < prep.params.particles or np.any(c & lat.MOVING_MASK):
        return False
    return not np.any(_gravity_may_move(c, f, prep))


def _gravity_may_move(c: np.ndarray, f: np.ndarray, prep: Prepared) -> np.ndarray:
    rest = (c & lat.REST) != 0
    heap = rest & ((f & lat.HEAP) != 0)
    blocked = rest & ((f & lat.BLOCKED) != 0)
    free_below = (prep.inbox[4] & ~rest[prep.safe_nbr[4]]) | (prep.inbox[5] & ~rest[prep.safe_nbr[5]])
    heap_below = _lower(prep, heap, 4) | _lower(prep, heap, 5)
    return rest & free_below & ~(blocked & heap_below)


def release_extra(
    c: np.ndarray, f: np.ndarray, origin: int, e: int, kind: int, t: int, seed: int, prep: Prepared
) -> tuple[int, bool]:
    """Release the extra rest particle number *e* of site *origin* (sub-step 7).

    Returns (hops, blocked): the number of hops the walk took and whether it landed blocked.

    Parameters
    ----------
    c, f : ndarray of uint8, shape (L*L,)
        Flat cells and flags, changed in place.
    origin : int
        Flat index of the site holding the extra particle.
    e : int
        Number of the extra at that site (keys its random numbers).
    kind : int
        What made the extra (heap collision, free collision, plate).
    t : int
        Step number.
    seed : int
        Root seed.
    prep : Prepared
        Tables of the run.

    Returns
    -------
    hops : int
    blocked : bool
    """
    params = prep.params
    nbr = prep.nbr
    cur = origin
    hop = 0
    while True:
        u = rng.uniform(seed, t, origin, rng.redistribution_purpose(e, hop))
        inbox = [int(nbr[k, cur]) for k in range(6) if nbr[k, cur] >= 0]
        free = [int(nbr[k, cur]) for k in range(6) if nbr[k, cur] >= 0 and not c[nbr[k, cur]] & lat.REST]
        if prep.redist_rule in _PREFERRED:
            pref = [int(nbr[k, cur]) for k in _PREFERRED[prep.redist_rule] if nbr[k, cur] >= 0 and not c[nbr[k, cur]] & lat.REST]
            if pref:
                free = pref
        hop += 1
        if hop > params.max_hops:
            raise InputError(
                f"redistribution needed more than max_hops = {params.max_hops} hops (the lattice is full)"
            )
        nxt = inbox[min(int(u * len(inbox)), len(inbox) - 1)]
        if prep.redist_rule == R_BLIND_WALK:  # hop anywhere; stop only if that site has no rest particle
            free = [nxt] if not c[nxt] & lat.REST else []
        if free:
            q = free[min(int(u * len(free)), len(free) - 1)] if prep.redist_rule != R_BLIND_WALK else nxt
            flags = 0
            if kind != K_FREE:
                flags = lat.HEAP | (lat.BOTTOM if q < prep.L else 0)
                if kind == K_HEAPCOLL and params.eta > 0.0:
                    if rng.uniform(seed, t, origin, rng.block_purpose(e)) < params.eta:
                        flags |= lat.BLOCKED
                if kind == K_HEAPCOLL and prep.wet_rule == W_HOP and prep.eta_event > 0.0 and not flags & lat.BLOCKED:
                    if any(rng.uniform(seed, t, origin, P_EVENT + ((1 + e + 16 * h) << 8)) < prep.eta_event for h in range(hop)):
                        flags |= lat.BLOCKED
            c[q] |= lat.REST
            f[q] = flags
            return hop, bool(flags & lat.BLOCKED)
        cur = nxt


def dense_step(state: lat.SimState, prep: Prepared, seed: int) -> None:
    """Advance *state* by one step with the dense reference (in place).

    Parameters
    ----------
    state : SimState
        Changed in place (cells, flags, counters, step).
    prep : Prepared
        Tables of the run.
    seed : int
        Root seed.

    Returns
    -------
    None
    """
    params = prep.params
    L = prep.L
    c = state.cells.reshape(-1)  # views: writing c writes state.cells
    f = state.flags.reshape(-1)
    cnt = state.counters
    t = state.step
    sites = prep.sites

    # 1. injection
    if cnt[lat.C_INJECTED] < params.particles and t >= state.next_injection:
        if c[prep.source] == 0:
            c[prep.source] = lat.REST
            f[prep.source] = 0
            cnt[lat.C_INJECTED] += 1
            state.next_injection = t + params.inject_every
        else:
            cnt[lat.C_WAITS] += 1

    # 2. gravity on rest particles (decide on the snapshot, then apply)
    may = _gravity_may_move(c, f, prep)
    rest = (c & lat.REST) != 0
    u = np.ones(c.shape)
    u[may] = rng.uniform_array(seed, t, sites[may], rng.P_GRAVITY)
    g_half = 0.5 * params.g
    go = {
        4: may & (u < g_half) & _lower(prep, ~rest, 4) & ~_bit(c, 4),
        5: may & (u >= g_half) & (u < params.g) & _lower(prep, ~rest, 5) & ~_bit(c, 5),
    }
    for k, sel in go.items():
        c[sel] = (c[sel] & ~np.uint8(lat.REST)) | np.uint8(1 << k)
        f[sel] = 0
        cnt[lat.C_GRAVITY] += int(sel.sum())

    # 3. free-flight steering
    rest = (c & lat.REST) != 0
    free_flight = ~_lower(prep, rest, 4) & ~_lower(prep, rest, 5)
    before = c.copy()
    for k, target, prob in ((1, 5, prep.g_up), (2, 4, prep.g_up), (4, 5, params.s), (5, 4, params.s)):
        cand = free_flight & _bit(before, k)
        u = np.ones(c.shape)
        u[cand] = rng.uniform_array(seed, t, sites[cand], rng.P_STEER + k)
        turn = cand & (u < prob) & ~_bit(c, target)
        c[turn] = (c[turn] & ~np.uint8(1 << k)) | np.uint8(1 << target)

    # 4. heap collisions
    rest = (c & lat.REST) != 0
    heap = rest & ((f & lat.HEAP) != 0)
    moving = c & lat.MOVING_MASK
    n_heapcoll = np.zeros(c.shape, np.int64)
    hit = heap & (moving != 0)
    n_heapcoll[hit] = lat.popcount7[moving[hit]]
    c[hit] = lat.REST
    cnt[lat.C_HEAPCOLL] += int(n_heapcoll.sum())
    if prep.wet_rule == W_COLLISION and prep.eta_event > 0.0:  # the heap particle that is hit gets blocked
        cand = hit & ((f & lat.BLOCKED) == 0)
        u = np.ones(c.shape)
        u[cand] = rng.uniform_array(seed, t, sites[cand], P_EVENT)
        mark = cand & (u < prep.eta_event)
        f[mark] |= np.uint8(lat.BLOCKED)
        cnt[lat.C_BLOCKED] += int(mark.sum())

    # 5. free collisions at sites without a heap particle
    table = prep.table
    n_free = np.zeros(c.shape, np.int64)
    cand = ~heap & (table.n_out[c] > 1)
    if cand.any():
        cell = c[cand].astype(np.int64)
        u = rng.uniform_array(seed, t, sites[cand], rng.P_COLLIDE)
        j = (u[:, None] >= table.cum[cell]).sum(axis=1)
        new = table.out_cell[cell, j]
        extra = table.out_extra[cell, j]
        cnt[lat.C_FREESTOP] += int((extra + (new >> 6) - (cell >> 6)).sum())
        c[cand] = new
        n_free[cand] = extra

    # 5b. wet "contact" rules: a mover on a free site above a heap particle sticks, blocked,
    # or ("contact-mark") blocks the heap particles below it
    if prep.wet_rule in (W_CONTACT, W_CONTACT_MARK) and prep.eta_event > 0.0:
        rest = (c & lat.REST) != 0
        heap = rest & ((f & lat.HEAP) != 0)
        cand = ((c & lat.MOVING_MASK) != 0) & ~rest & (_lower(prep, heap, 4) | _lower(prep, heap, 5))
        u = np.ones(c.shape)
        u[cand] = rng.uniform_array(seed, t, sites[cand], P_STICK)
        stick = cand & (u < prep.eta_event)
        if prep.wet_rule == W_CONTACT:
            c[stick] = (c[stick] & ~_LOWBIT[c[stick] & lat.MOVING_MASK]) | np.uint8(lat.REST)
            f[stick] = lat.HEAP | lat.BLOCKED
            cnt[lat.C_BLOCKED] += int(stick.sum())
        else:
            mark = np.zeros(c.shape, bool)
            for k in (4, 5):
                below = prep.nbr[k, stick]
                mark[below[below >= 0]] = True
            mark &= heap & ((f & lat.BLOCKED) == 0)
            f[mark] |= np.uint8(lat.BLOCKED)
            cnt[lat.C_BLOCKED] += int(mark.sum())

    # 6. bottom plate: stop with probability p (reflection happens in propagation)
    n_plate = np.zeros(c.shape, np.int64)
    row0 = sites < L
    for k in (4, 5):
        has = row0 & _bit(c, k)
        u = np.ones(c.shape)
        u[has] = rng.uniform_array(seed, t, sites[has], rng.P_PLATE + k - 4)
        stop = has & (u < params.p)
        c[stop] &= ~np.uint8(1 << k)
        empty = stop & ((c & lat.REST) == 0)
        c[empty] |= np.uint8(lat.REST)
        f[empty] = lat.HEAP | lat.BOTTOM
        n_plate[stop & ~empty] += 1
        cnt[lat.C_PLATESTOP] += int(stop.sum())

    # 7. redistribution, in increasing site index
    for origin in np.flatnonzero(n_heapcoll + n_free + n_plate):
        kinds = (
            [K_HEAPCOLL] * int(n_heapcoll[origin])
            + [K_FREE] * int(n_free[origin])
            + [K_PLATE] * int(n_plate[origin])
        )
        for e, kind in enumerate(kinds):
            hops, blocked = release_extra(c, f, int(origin), e, kind, t, seed, prep)
            cnt[lat.C_HOPS] += hops
            cnt[lat.C_BLOCKED] += int(blocked)

    # 8. supported free rest particles join the heap
    if params.supported_rest_joins_heap:
        rest = (c & lat.REST) != 0
        nonheap = rest & ((f & lat.HEAP) == 0)
        sup4 = ~prep.inbox[4] | rest[prep.safe_nbr[4]]
        sup5 = ~prep.inbox[5] | rest[prep.safe_nbr[5]]
        join = nonheap & sup4 & sup5
        f[join] |= np.uint8(lat.HEAP)
        f[join & row0] |= np.uint8(lat.BOTTOM)

    # 9. walls and propagation
    new = c & np.uint8(lat.REST)
    for k in range(6):
        has = _bit(c, k)
        inside = has & prep.inbox[k]
        new[prep.nbr[k, inside]] |= np.uint8(1 << k)
        out = np.flatnonzero(has & ~prep.inbox[k])
        r = prep.refl[k, out]
        cnt[lat.C_REMOVED] += int(np.count_nonzero(r < 0))
        keep = r >= 0
        np.bitwise_or.at(new, out[keep], (np.uint8(1) << r[keep].astype(np.uint8)))
    c[:] = new
    state.step = t + 1
