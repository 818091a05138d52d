"""Numba kernels of the simulator: the counter-based RNG twin and the fast active-set kernel.

The fast kernel applies exactly the step of ``sim.reference`` (whose docstring lists the
order of the sub-steps), but it visits only sites where something can change:

* ``M``: sites with moving particles (steering, collisions, plate, propagation);
* ``G``: rest particles that gravity could set into motion (a lower in-box neighbour without a
  rest particle, and not blocked by a lower heap neighbour); kept as a superset, re-checked;
* ``F``: non-heap rest particles (rule 11 candidates);
* ``X``: sites with extra rest particles this step, released in increasing site index.

Whenever a site's rest bit or flags change, ``_touch`` re-evaluates it and the two sites above
it (the only sites whose gravity condition reads it). Random numbers come from
``rng_uniform(seed, step, site, purpose)``, so the visiting order cannot change results; the
step's part of the hash (seed, step) is computed once per step. Cost per step is
``O(|M| + |G| + |F| + hops)``, not ``O(L^2)``; each call starts with one O(L^2) scan that builds the
lists from the state, so the state stays plain arrays.

``fast_advance`` is a loop over phase helpers (``_inject``, ``_gravity``, ``_steer_collide``,
``_free_collide``, ``_wet_contact``, ``_plate``, ``_release``, ``_supported``,
``_propagate``). They share three tuples: ``KernelParams`` (the resolved options), the
read-only ``KernelTables`` (geometry, collision table) and ``Work`` (the lists and their
sizes ``ns``); they are inlined into ``_run`` (``sim._jit.JIT_PHASE``). Neighbours are computed from a one-byte code per site (row parity and which
directions leave the box) and 12 offsets, not read from an (L*L, 6) table: that table does
not fit in the cache at L = 512, and the movers' neighbour look-ups were the kernel's main cost.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import jit

from sim._bits import (
    BLOCKED as _BLOCKED,
    BOTTOM as _BOTTOM,
    C_BLOCKED as _C_BLOCKED,
    C_FREESTOP as _C_FREESTOP,
    C_GRAVITY as _C_GRAVITY,
    C_HEAPCOLL as _C_HEAPCOLL,
    C_HOPS as _C_HOPS,
    C_INJECTED as _C_INJECTED,
    C_PLATESTOP as _C_PLATESTOP,
    C_REMOVED as _C_REMOVED,
    C_WAITS as _C_WAITS,
    HEAP as _HEAP,
    K_FREE as _K_FREE,
    K_HEAPCOLL as _K_HEAPCOLL,
    K_PLATE as _K_PLATE,
    P_BLOCK as _P_BLOCK,
    P_COLLIDE as _P_COLLIDE,
    P_EVENT as _P_EVENT,
    P_GRAVITY as _P_GRAVITY,
    P_PLATE as _P_PLATE,
    P_REDIST as _P_REDIST,
    P_STEER as _P_STEER,
    P_STICK as _P_STICK,
    R_BLIND_WALK as _R_BLIND_WALK,
    R_FREE_NOT_DOWN as _R_FREE_NOT_DOWN,
    R_FREE_NOT_UP as _R_FREE_NOT_UP,
    REST as _REST,
    STATUS_MAX_HOPS,
    STATUS_OK,
    W_COLLISION as _W_COLLISION,
    W_CONTACT as _W_CONTACT,
    W_CONTACT_MARK as _W_CONTACT_MARK,
    W_HOP as _W_HOP,
)
from sim._jit import JIT, JIT_INNER, JIT_PHASE

__all__ = [
    "rng_uniform",
    "fast_advance",
    "geometry_codes",
    "KernelParams",
    "KernelTables",
    "STATUS_OK",
    "STATUS_MAX_HOPS",
]

# index of the lowest set bit of a 6-bit mask
_LOWK = np.array([(m & -m).bit_length() - 1 if m else 0 for m in range(64)], dtype=np.int64)
# slots of Work.ns (list sizes)
_NM, _NG, _NF, _NX, _NP, _NC, _ND, _NN = range(8)


class KernelParams(NamedTuple):
    """The resolved options of one run, as the kernel reads them (see ``sim.params.SimParams``).

    Attributes
    ----------
    L : int
        Box size in sites (L x L).
    source : int
        Flat index ``row * L + column`` of the injection site.
    n_particles : int
        Number N of particles to inject.
    inject_every : int
        Steps between injections.
    p : float
        Dissipation probability (free collisions, bottom plate).
    g : float
        Gravity: a rest particle starts to fall with probability g/2 along each lower direction.
    eta : float
        Wet sand: probability of blocking on landing (docs/model.md rule 10).
    eta_event : float
        ``wet_kappa * eta``, the wet rule's event probability (0 for ``"landing"``).
    s_steer : float
        Free-flight steering probability per step of down-left/-right movers (``SimParams.s``).
    g_up : float
        Steering probability per step of upward movers into the mirrored downward direction.
    redist_rule : int
        Code of the redistribution target rule (``sim.rules.REDISTRIBUTION_RULES``).
    wet_rule : int
        Code of the wet-sand blocking rule (``sim.rules.WET_BLOCKING_RULES``).
    supported_join : bool
        Reconstructed rule 11 on: a supported non-heap rest particle joins the heap.
    max_hops : int
        Cap on the hops of one redistributed particle (status ``STATUS_MAX_HOPS`` when hit).
    """

    L: int
    source: int
    n_particles: int
    inject_every: int
    p: float
    g: float
    eta: float  # blocking on landing (docs/model.md rule 10)
    eta_event: float  # kappa * eta: the wet rule's event probability
    s_steer: float
    g_up: float
    redist_rule: int
    wet_rule: int
    supported_join: bool
    max_hops: int


class KernelTables(NamedTuple):
    """Read-only tables: geometry codes and offsets, wall reflections, the collision table.

    Attributes
    ----------
    geo : ndarray of uint8, shape (L*L,)
        Bit k set when the neighbour along k is outside the box, bit 6 on odd rows
        (:func:`geometry_codes`).
    offs : ndarray of int64, shape (12,)
        Flat-index offset of the neighbour along k, indexed ``parity * 6 + k``.
    refl : ndarray of int8, shape (6, L*L)
        New direction of a particle whose next site along k is outside the box, or ``REMOVE``
        (``sim.lattice.reflection_table``).
    n_out : ndarray of int64, shape (128,)
        Number of outcomes of each 7-bit site configuration (``sim.rules.CompiledTable``).
    out_cell : ndarray of uint8, shape (128, MAX_OUTCOMES)
        Site configuration after the collision.
    out_extra : ndarray of int64, shape (128, MAX_OUTCOMES)
        Extra rest particles beyond the one the rest bit holds.
    cum : ndarray of float64, shape (128, MAX_OUTCOMES)
        Cumulative outcome probabilities; outcome = first index with ``u < cum``.
    """

    geo: np.ndarray  # uint8 (L*L,): bit k = neighbour along k outside the box, bit 6 = odd row
    offs: np.ndarray  # int64 (12,): site offset of the neighbour along k, [parity * 6 + k]
    refl: np.ndarray  # int8 (6, L*L)
    n_out: np.ndarray
    out_cell: np.ndarray
    out_extra: np.ndarray
    cum: np.ndarray


class Work(NamedTuple):
    """Scratch lists of one ``fast_advance`` call (built from the state at its start)."""

    ns: np.ndarray  # int64 (8,): sizes of the lists, slots _NM ...
    mlist: np.ndarray
    mnext: np.ndarray
    mov_next: np.ndarray
    glist: np.ndarray
    in_g: np.ndarray
    flist: np.ndarray
    in_f: np.ndarray
    xlist: np.ndarray
    in_x: np.ndarray
    x_hc: np.ndarray
    x_free: np.ndarray
    x_plate: np.ndarray
    plist: np.ndarray  # movers in row 0 (plate candidates)
    clist: np.ndarray  # movers whose configuration the collision table may change
    dlist: np.ndarray  # movers whose propagation waits for a later sub-step
    dec_site: np.ndarray
    dec_k: np.ndarray
    kinds: np.ndarray
    free_nb: np.ndarray
    pref_nb: np.ndarray
    in_nb: np.ndarray


def geometry_codes(nbr: np.ndarray, L: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-site neighbour codes and the 12 offsets the fast kernel uses instead of ``nbr``.

    Parameters
    ----------
    nbr : int32 (6, L*L)
        ``sim.lattice.neighbour_table(L)``.
    L : int
        Box size.

    Returns
    -------
    geo : uint8 (L*L,)
        Bit k set when the neighbour along k is outside the box; bit 6 set on odd rows.
    offs : int64 (12,)
        ``nbr[k, s] - s`` for in-box neighbours, indexed ``parity * 6 + k``.
    """
    n = L * L
    sites = np.arange(n)
    parity = (sites // L) % 2
    geo = (parity << 6).astype(np.uint8)
    offs = np.zeros(12, dtype=np.int64)
    for k in range(6):
        out = nbr[k] < 0
        geo |= (out << k).astype(np.uint8)
        for par in (0, 1):
            sel = ~out & (parity == par)
            d = np.unique(nbr[k, sel].astype(np.int64) - sites[sel])
            if d.size > 1:
                raise ValueError("neighbour offsets depend on more than the row parity")
            if d.size:
                offs[par * 6 + k] = d[0]
    return geo, offs


@jit("uint64(uint64)", **JIT_INNER)
def _mix64(z):
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@jit("uint64(uint64, int64)", **JIT_INNER)
def _step_key(seed, step):
    h = _mix64(np.uint64(seed) ^ np.uint64(0x9E3779B97F4A7C15))
    return _mix64(h ^ (np.uint64(step) + np.uint64(0xD1B54A32D192ED03)))


@jit("float64(uint64, int64, int64)", **JIT_INNER)
def _uniform_keyed(key, site, purpose):
    h = _mix64(key ^ (np.uint64(site) + np.uint64(0x8CB92BA72F3D8DD7)))
    h = _mix64(h ^ (np.uint64(purpose) + np.uint64(0xF1357AEA2E62A9C5)))
    return np.float64(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@jit(**JIT)
def rng_uniform(seed, step, site, purpose):
    """Uniform double in [0, 1) for (seed, step, site, purpose); numba twin of ``sim.rng.uniform``.

    Parameters
    ----------
    seed : uint64
        Root seed.
    step : int64
        Step number.
    site : int64
        Flat site index.
    purpose : int64
        Purpose code (``sim._bits.P_*``, with any extra index above bit 8).

    Returns
    -------
    float64
    """
    return _uniform_keyed(_step_key(seed, step), site, purpose)


@jit(**JIT_INNER)
def _nb(s, k, tab):
    """Neighbour of site s along k, -1 outside the box."""
    code = tab.geo[s]
    if (code >> k) & 1:
        return -1
    return s + tab.offs[((code >> 6) & 1) * 6 + k]


@jit(**JIT_INNER)
def _lower(s, tab):
    """The two lower neighbours (k = 4, 5) of site s, -1 outside the box."""
    code = tab.geo[s]
    base = ((code >> 6) & 1) * 6
    q4 = -1 if code & 16 else s + tab.offs[base + 4]
    q5 = -1 if code & 32 else s + tab.offs[base + 5]
    return q4, q5


@jit("boolean(int64, uint8[::1], uint8[::1])", **JIT_INNER)
def _is_heap(q, c, f):
    return q >= 0 and (c[q] & _REST) != 0 and (f[q] & _HEAP) != 0


@jit(**JIT_INNER)
def _is_gravity_candidate(s, c, f, tab):
    """Could gravity move the rest particle at s (ignoring the exclusion on its own bits)?"""
    if (c[s] & _REST) == 0:
        return False
    q4, q5 = _lower(s, tab)
    free4 = q4 >= 0 and (c[q4] & _REST) == 0
    free5 = q5 >= 0 and (c[q5] & _REST) == 0
    if not (free4 or free5):
        return False
    if f[s] & _BLOCKED:
        if _is_heap(q4, c, f) or _is_heap(q5, c, f):
            return False
    return True


@jit("int64(int32[::1], int64, uint8[::1], int64)", **JIT_INNER)
def _add(lst, n, marker, s):
    if marker[s] == 0:
        marker[s] = 1
        lst[n] = s
        n += 1
    return n


@jit(**JIT_INNER)
def _touch(q, c, f, w, tab):
    """Re-evaluate the G and F lists after the rest bit or flags of q changed."""
    ns = w.ns
    if _is_gravity_candidate(q, c, f, tab):
        ns[_NG] = _add(w.glist, ns[_NG], w.in_g, q)
    for k in (1, 2):
        x = _nb(q, k, tab)
        if x >= 0 and _is_gravity_candidate(x, c, f, tab):
            ns[_NG] = _add(w.glist, ns[_NG], w.in_g, x)
    if (c[q] & _REST) != 0 and (f[q] & _HEAP) == 0:
        ns[_NF] = _add(w.flist, ns[_NF], w.in_f, q)


@jit(**JIT_INNER)
def _add_mover(c, s, w):
    """Put s in M unless it is there already (every site with a moving particle is in M)."""
    if (c[s] & 63) == 0:
        w.mlist[w.ns[_NM]] = s
        w.ns[_NM] += 1


@jit(**JIT_INNER)
def _add_extra(w, s):
    w.ns[_NX] = _add(w.xlist, w.ns[_NX], w.in_x, np.int64(s))


def _new_work(n: int) -> Work:
    return Work(
        ns=np.zeros(8, np.int64),
        mlist=np.empty(n, np.int32),
        mnext=np.empty(n, np.int32),
        mov_next=np.zeros(n, np.uint8),
        glist=np.empty(n, np.int32),
        in_g=np.zeros(n, np.uint8),
        flist=np.empty(n, np.int32),
        in_f=np.zeros(n, np.uint8),
        xlist=np.empty(n, np.int32),
        in_x=np.zeros(n, np.uint8),
        x_hc=np.zeros(n, np.uint8),
        x_free=np.zeros(n, np.uint8),
        x_plate=np.zeros(n, np.uint8),
        plist=np.empty(n, np.int32),
        clist=np.empty(n, np.int32),
        dlist=np.empty(n, np.int32),
        dec_site=np.empty(n, np.int32),
        dec_k=np.empty(n, np.int8),
        kinds=np.empty(16, np.int8),
        free_nb=np.empty(6, np.int32),
        pref_nb=np.empty(6, np.int32),
        in_nb=np.empty(6, np.int32),
    )


@jit(**JIT_INNER)
def _build_lists(c, f, w, tab):
    """Fill M, G and F from the state (one O(L^2) scan)."""
    ns = w.ns
    for s in range(c.size):
        if c[s] & 63:
            w.mlist[ns[_NM]] = s
            ns[_NM] += 1
        if _is_gravity_candidate(s, c, f, tab):
            ns[_NG] = _add(w.glist, ns[_NG], w.in_g, s)
        if (c[s] & _REST) != 0 and (f[s] & _HEAP) == 0:
            ns[_NF] = _add(w.flist, ns[_NF], w.in_f, s)


@jit(**JIT_INNER)
def _is_done(c, f, w, tab):
    """Nothing moves and no rest particle could be set into motion (all injected is checked by the caller)."""
    for idx in range(w.ns[_NM]):
        if c[w.mlist[idx]] & 63:
            return False
    for idx in range(w.ns[_NG]):
        if _is_gravity_candidate(np.int64(w.glist[idx]), c, f, tab):
            return False
    return True


@jit(**JIT_PHASE)
def _inject(c, f, counters, scalars, t, w, prm, tab):
    """1. Injection at the source, or a wait if it is occupied."""
    if counters[_C_INJECTED] < prm.n_particles and t >= scalars[1]:
        if c[prm.source] == 0:
            c[prm.source] = _REST
            f[prm.source] = 0
            counters[_C_INJECTED] += 1
            scalars[1] = t + prm.inject_every
            _touch(np.int64(prm.source), c, f, w, tab)
        else:
            counters[_C_WAITS] += 1


@jit(**JIT_PHASE)
def _gravity(c, f, counters, key, w, prm, tab):
    """2. Gravity on rest particles: decide on the snapshot, then apply."""
    g_half = 0.5 * prm.g
    nd = 0
    kept = 0
    glist = w.glist
    for idx in range(w.ns[_NG]):
        s = np.int64(glist[idx])
        if not _is_gravity_candidate(s, c, f, tab):
            w.in_g[s] = 0
            continue
        glist[kept] = s
        kept += 1
        u = _uniform_keyed(key, s, _P_GRAVITY)
        k = -1
        if u < g_half:
            k = 4
        elif u < prm.g:
            k = 5
        if k >= 0:
            q = _nb(s, k, tab)
            if q >= 0 and (c[q] & _REST) == 0 and ((c[s] >> k) & 1) == 0:
                w.dec_site[nd] = s
                w.dec_k[nd] = k
                nd += 1
    w.ns[_NG] = kept
    for d in range(nd):
        s = np.int64(w.dec_site[d])
        _add_mover(c, s, w)
        c[s] = (c[s] & ~_REST) | (1 << w.dec_k[d])
        f[s] = 0
    counters[_C_GRAVITY] += nd
    for d in range(nd):
        _touch(np.int64(w.dec_site[d]), c, f, w, tab)


@jit(**JIT_INNER)
def _move_out(s, code, cell, counters, w, tab, mn_n):
    """9. Propagation of the movers of site s into ``mov_next`` (8: walls); returns the size of ``mnext``.

    ``mov_next`` doubles as the membership marker of ``mnext``; *code* is ``tab.geo[s]``.
    """
    base = ((code >> 6) & 1) * 6
    mv = cell & 63
    if (mv & (mv - 1)) == 0 and (code & mv) == 0:  # one mover, not at a wall: no loop over k
        k = _LOWK[mv]
        q = s + tab.offs[base + k]
        if w.mov_next[q] == 0:
            w.mnext[mn_n] = q
            mn_n += 1
        w.mov_next[q] |= mv
        return mn_n
    for k in range(6):
        if (mv >> k) & 1:
            if (code >> k) & 1:
                r = tab.refl[k, s]
                if r < 0:
                    counters[_C_REMOVED] += 1
                    continue
                q = s
                bit = 1 << r
            else:
                q = s + tab.offs[base + k]
                bit = 1 << k
            if w.mov_next[q] == 0:
                w.mnext[mn_n] = q
                mn_n += 1
            w.mov_next[q] |= bit
    return mn_n


@jit(**JIT_INNER)
def _steer_general(cell, key, s, s_steer, g_up):
    """3. Steering of a free-flight site, directions in the order k = 1, 2, 4, 5, each at most once."""
    before = cell
    if before & 2 and (cell & 32) == 0 and _uniform_keyed(key, s, _P_STEER + 1) < g_up:
        cell = cell ^ 34  # 1 -> 5
    if before & 4 and (cell & 16) == 0 and _uniform_keyed(key, s, _P_STEER + 2) < g_up:
        cell = cell ^ 20  # 2 -> 4
    if before & 16 and (cell & 32) == 0 and _uniform_keyed(key, s, _P_STEER + 4) < s_steer:
        cell = cell ^ 48  # 4 -> 5
    if before & 32 and (cell & 16) == 0 and _uniform_keyed(key, s, _P_STEER + 5) < s_steer:
        cell = cell ^ 48  # 5 -> 4
    return cell


@jit(**JIT_PHASE)
def _steer_collide(c, f, counters, key, w, prm, tab):
    """3. Free-flight steering, 4. heap collisions and, where no later sub-step acts on the site, 9. propagation.

    One pass over M. Steering and heap collisions change no rest bit, so fusing them cannot
    change what steering reads. A site's movers can be propagated at once (into ``mov_next``;
    ``c`` is updated only in ``_propagate``) unless a later sub-step reads them: those sites
    go to ``dlist`` (deferred), and to ``clist`` (the collision table may change the
    configuration) or ``plist`` (movers in row 0). No sub-step reads another site's movers.
    """
    ns = w.ns
    n_c = 0
    n_p = 0
    n_d = 0
    mn_n = 0
    L = prm.L
    s_steer = prm.s_steer
    g_up = prm.g_up
    eta_event = prm.eta_event
    mark_target = prm.wet_rule == _W_COLLISION and eta_event > 0.0
    contact = (prm.wet_rule == _W_CONTACT or prm.wet_rule == _W_CONTACT_MARK) and eta_event > 0.0
    geo = tab.geo
    offs = tab.offs
    mlist = w.mlist
    for idx in range(ns[_NM]):
        s = np.int64(mlist[idx])
        cell = np.int64(c[s])
        if (cell & 63) == 0:
            continue
        # 3. steering, only in free flight (no rest particle on either lower neighbour)
        code = np.int64(geo[s])
        base = ((code >> 6) & 1) * 6
        rest4 = (code & 16) == 0 and (c[s + offs[base + 4]] & _REST) != 0
        rest5 = (code & 32) == 0 and (c[s + offs[base + 5]] & _REST) != 0
        if not (rest4 or rest5):
            if cell == 16 or cell == 32:  # the common case, one lone faller: a branch-free flip
                u = _uniform_keyed(key, s, _P_STEER + 4 + (cell >> 5))
                cell = cell ^ (48 * np.int64(u < s_steer))
            else:
                cell = _steer_general(cell, key, s, s_steer, g_up)
        # 4. heap collision: every mover stops and becomes an extra
        if (cell & _REST) != 0 and (f[s] & _HEAP) != 0:
            nh = 0
            for k in range(6):
                nh += (cell >> k) & 1
            c[s] = _REST
            w.x_hc[s] += nh
            counters[_C_HEAPCOLL] += nh
            _add_extra(w, s)
            if mark_target and (f[s] & _BLOCKED) == 0 and _uniform_keyed(key, s, _P_EVENT) < eta_event:
                f[s] |= _BLOCKED  # wet "collision": the heap particle that is hit gets blocked
                counters[_C_BLOCKED] += 1
                _touch(s, c, f, w, tab)
            continue
        deferred = False
        if tab.n_out[cell] > 1:
            w.clist[n_c] = s
            n_c += 1
            deferred = True
        if s < L:
            w.plist[n_p] = s
            n_p += 1
            deferred = True
        if contact and (cell & _REST) == 0 and (rest4 or rest5):
            deferred = True  # a "contact" candidate (re-checked by _wet_contact)
        if deferred:
            c[s] = cell
            w.dlist[n_d] = s
            n_d += 1
        else:
            mn_n = _move_out(s, code, cell, counters, w, tab, mn_n)
            c[s] = cell & _REST
    ns[_NC] = n_c
    ns[_NP] = n_p
    ns[_ND] = n_d
    ns[_NN] = mn_n


@jit(**JIT_PHASE)
def _free_collide(c, f, counters, key, w, tab):
    """5. Free collisions from the collision table (sites collected by ``_steer_collide``)."""
    for idx in range(w.ns[_NC]):
        s = np.int64(w.clist[idx])
        cell = np.int64(c[s])
        u = _uniform_keyed(key, s, _P_COLLIDE)
        j = 0
        while u >= tab.cum[cell, j]:
            j += 1
        newc = np.int64(tab.out_cell[cell, j])
        ex = np.int64(tab.out_extra[cell, j])
        counters[_C_FREESTOP] += ex + ((newc >> 6) & 1) - ((cell >> 6) & 1)
        c[s] = newc
        if ex > 0:
            w.x_free[s] += ex
            _add_extra(w, s)
        if (newc & _REST) != 0 and (cell & _REST) == 0:
            _touch(s, c, f, w, tab)


@jit(**JIT_PHASE)
def _wet_contact(c, f, counters, key, w, prm, tab):
    """5b. Wet rules acting on a mover above a heap particle (decide on the lattice, then apply).

    "contact": the mover with the lowest k sticks on its (rest-free) site, blocked.
    "contact-mark": the heap particles below the mover get blocked.
    """
    nd = 0
    eta_event = prm.eta_event
    for idx in range(w.ns[_ND]):  # the others have no "contact" candidate
        s = np.int64(w.dlist[idx])
        cell = np.int64(c[s])
        if (cell & 63) == 0 or (cell & _REST) != 0:
            continue
        q4, q5 = _lower(s, tab)
        heap4 = _is_heap(q4, c, f)
        heap5 = _is_heap(q5, c, f)
        if (heap4 or heap5) and _uniform_keyed(key, s, _P_STICK) < eta_event:
            w.dec_site[nd] = s
            nd += 1
    if prm.wet_rule == _W_CONTACT:
        for d in range(nd):
            s = np.int64(w.dec_site[d])
            cell = np.int64(c[s])
            low = cell & (-cell)  # the mover with the lowest k sticks
            c[s] = (cell & ~low) | _REST
            f[s] = _HEAP | _BLOCKED
        counters[_C_BLOCKED] += nd
        for d in range(nd):
            _touch(np.int64(w.dec_site[d]), c, f, w, tab)
    else:
        for d in range(nd):
            s = np.int64(w.dec_site[d])
            for k in (4, 5):
                q = _nb(s, k, tab)
                if _is_heap(q, c, f) and (f[q] & _BLOCKED) == 0:
                    f[q] |= _BLOCKED
                    counters[_C_BLOCKED] += 1
                    _touch(q, c, f, w, tab)


@jit(**JIT_PHASE)
def _plate(c, f, counters, key, w, prm, tab):
    """7. Bottom plate: a mover along k = 4, 5 in row 0 stops with probability p."""
    for idx in range(w.ns[_NP]):
        s = np.int64(w.plist[idx])
        for k in (4, 5):
            if (c[s] >> k) & 1:
                if _uniform_keyed(key, s, _P_PLATE + k - 4) < prm.p:
                    c[s] = c[s] & ~(1 << k)
                    counters[_C_PLATESTOP] += 1
                    if (c[s] & _REST) == 0:
                        c[s] = c[s] | _REST
                        f[s] = _HEAP | _BOTTOM
                        _touch(s, c, f, w, tab)
                    else:
                        w.x_plate[s] += 1
                        _add_extra(w, s)


@jit(**JIT_INNER)
def _walk(c, f, counters, key, origin, e, kind, w, prm, tab):
    """Release extra number e of site origin (docs/model.md rule 6, 10); False if max_hops was hit."""
    cur = origin
    hop = 0
    rule = prm.redist_rule
    while True:
        u = _uniform_keyed(key, origin, _P_REDIST + ((e + 16 * hop) << 8))
        n_in = 0
        n_free = 0
        n_pref = 0
        for k in range(6):
            q = _nb(cur, k, tab)
            if q < 0:
                continue
            w.in_nb[n_in] = q
            n_in += 1
            if (c[q] & _REST) == 0:
                w.free_nb[n_free] = q
                n_free += 1
                # preferred: not up (rule 1) or not down (rule 2)
                if (rule == _R_FREE_NOT_UP and k != 1 and k != 2) or (rule == _R_FREE_NOT_DOWN and k < 4):
                    w.pref_nb[n_pref] = q
                    n_pref += 1
        hop += 1
        if hop > prm.max_hops:
            return False
        q = -1
        if rule == _R_BLIND_WALK:  # blind walk: hop anywhere, stop where there is no rest particle
            nxt = w.in_nb[min(int(u * n_in), n_in - 1)]
            if (c[nxt] & _REST) == 0:
                q = nxt
        elif n_pref > 0:
            q = w.pref_nb[min(int(u * n_pref), n_pref - 1)]
        elif n_free > 0:
            q = w.free_nb[min(int(u * n_free), n_free - 1)]
        if q >= 0:
            fl = 0
            if kind != _K_FREE:
                fl = _HEAP
                if q < prm.L:
                    fl |= _BOTTOM
                if kind == _K_HEAPCOLL and prm.eta > 0.0:
                    if _uniform_keyed(key, origin, _P_BLOCK + (e << 8)) < prm.eta:
                        fl |= _BLOCKED
                        counters[_C_BLOCKED] += 1
                if kind == _K_HEAPCOLL and prm.wet_rule == _W_HOP and prm.eta_event > 0.0 and (fl & _BLOCKED) == 0:
                    for h in range(hop):  # wet "hop": each hop of the walk may block it
                        if _uniform_keyed(key, origin, _P_EVENT + ((1 + e + 16 * h) << 8)) < prm.eta_event:
                            fl |= _BLOCKED
                            counters[_C_BLOCKED] += 1
                            break
            c[q] = c[q] | _REST
            f[q] = fl
            _touch(q, c, f, w, tab)
            counters[_C_HOPS] += hop
            return True
        cur = w.in_nb[min(int(u * n_in), n_in - 1)]


@jit(**JIT_PHASE)
def _release(c, f, counters, key, w, prm, tab):
    """6. Redistribution of the extra rest particles, in increasing site index; False on max_hops."""
    xlist = w.xlist
    x_n = w.ns[_NX]
    for a in range(1, x_n):  # insertion sort: X is tiny
        v = xlist[a]
        b = a - 1
        while b >= 0 and xlist[b] > v:
            xlist[b + 1] = xlist[b]
            b -= 1
        xlist[b + 1] = v
    kinds = w.kinds
    for idx in range(x_n):
        origin = np.int64(xlist[idx])
        ne = 0
        for _ in range(w.x_hc[origin]):
            kinds[ne] = _K_HEAPCOLL
            ne += 1
        for _ in range(w.x_free[origin]):
            kinds[ne] = _K_FREE
            ne += 1
        for _ in range(w.x_plate[origin]):
            kinds[ne] = _K_PLATE
            ne += 1
        w.x_hc[origin] = 0
        w.x_free[origin] = 0
        w.x_plate[origin] = 0
        w.in_x[origin] = 0
        for e in range(ne):
            if not _walk(c, f, counters, key, origin, e, kinds[e], w, prm, tab):
                return False
    w.ns[_NX] = 0
    return True


@jit(**JIT_PHASE)
def _supported(c, f, w, tab, L):
    """11. Supported free rest particles join the heap."""
    kept = 0
    flist = w.flist
    for idx in range(w.ns[_NF]):
        s = np.int64(flist[idx])
        if (c[s] & _REST) == 0 or (f[s] & _HEAP) != 0:
            w.in_f[s] = 0
            continue
        q4, q5 = _lower(s, tab)
        sup4 = q4 < 0 or (c[q4] & _REST) != 0
        sup5 = q5 < 0 or (c[q5] & _REST) != 0
        if sup4 and sup5:
            f[s] = f[s] | _HEAP
            if s < L:
                f[s] = f[s] | _BOTTOM
            w.in_f[s] = 0
            _touch(s, c, f, w, tab)  # s is heap now: F unchanged
            continue
        flist[kept] = s
        kept += 1
    w.ns[_NF] = kept


@jit(**JIT_PHASE)
def _propagate(c, counters, w, tab):
    """9. Propagation of the deferred sites, then the movers land; M becomes their sites."""
    mn_n = w.ns[_NN]
    for idx in range(w.ns[_ND]):
        s = np.int64(w.dlist[idx])
        cell = np.int64(c[s])
        if cell & 63:
            mn_n = _move_out(s, np.int64(tab.geo[s]), cell, counters, w, tab, mn_n)
            c[s] = cell & _REST
    mov_next = w.mov_next
    mnext = w.mnext
    mlist = w.mlist
    for idx in range(mn_n):
        q = np.int64(mnext[idx])
        c[q] = c[q] | mov_next[q]
        mov_next[q] = 0
        mlist[idx] = q
    w.ns[_NM] = mn_n


@jit(**JIT)
def _run(c, f, counters, scalars, n_steps, seed, prm, tab, w, stop_when_done, stop_at_injected):
    _build_lists(c, f, w, tab)
    done_steps = 0
    while done_steps < n_steps:
        t = scalars[0]
        if stop_when_done and counters[_C_INJECTED] >= prm.n_particles and _is_done(c, f, w, tab):
            return done_steps
        key = _step_key(seed, t)
        _inject(c, f, counters, scalars, t, w, prm, tab)
        _gravity(c, f, counters, key, w, prm, tab)
        _steer_collide(c, f, counters, key, w, prm, tab)
        _free_collide(c, f, counters, key, w, tab)
        if (prm.wet_rule == _W_CONTACT or prm.wet_rule == _W_CONTACT_MARK) and prm.eta_event > 0.0:
            _wet_contact(c, f, counters, key, w, prm, tab)
        _plate(c, f, counters, key, w, prm, tab)
        if not _release(c, f, counters, key, w, prm, tab):
            scalars[2] = STATUS_MAX_HOPS
            return done_steps
        if prm.supported_join:
            _supported(c, f, w, tab, prm.L)
        _propagate(c, counters, w, tab)
        scalars[0] = t + 1
        done_steps += 1
        if stop_at_injected > 0 and counters[_C_INJECTED] >= stop_at_injected:
            return done_steps
    return done_steps


def fast_advance(
    c: np.ndarray,
    f: np.ndarray,
    counters: np.ndarray,
    scalars: np.ndarray,
    n_steps: int,
    seed: np.uint64,
    prm: KernelParams,
    tab: KernelTables,
    stop_when_done: bool,
    stop_at_injected: int,
) -> int:
    """Advance the flat state by up to ``n_steps`` steps in place (fast active-set kernel).

    Parameters
    ----------
    c, f : uint8 (L*L,)
        Cells and flags, flat (site = j*L + i); modified in place.
    counters : int64 (9,)
        Event counters (order of ``sim.lattice.COUNTERS``); modified in place.
    scalars : int64 (3,)
        [step, next_injection, status]; modified in place. status: 0 ok, -1 max_hops hit.
    n_steps : int
        Steps to run at most.
    seed : uint64
        Root seed.
    prm : KernelParams
        The resolved options.
    tab : KernelTables
        Geometry codes, reflections and the compiled collision table.
    stop_when_done : bool
        Stop before a step when all particles are injected and the state cannot change.
    stop_at_injected : int
        Stop after the step in which the injected count reaches this value (0: never).

    Returns
    -------
    int
        Steps run.
    """
    w = _new_work(c.size)
    return int(_run(c, f, counters, scalars, int(n_steps), np.uint64(seed), prm, tab, w,
                    bool(stop_when_done), int(stop_at_injected)))
