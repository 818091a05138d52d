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
O(|M| + |G| + |F| + hops), not O(L^2); each call starts with one O(L^2) scan that builds the
lists from the state, so the state stays plain arrays.
"""

from __future__ import annotations

import numpy as np
from numba import jit

from sim._jit import JIT

__all__ = ["rng_uniform", "fast_advance", "STATUS_OK", "STATUS_MAX_HOPS"]

STATUS_OK = 0
STATUS_MAX_HOPS = -1


@jit(**JIT)
def _mix64(z):
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@jit(**JIT)
def _step_key(seed, step):
    h = _mix64(np.uint64(seed) ^ np.uint64(0x9E3779B97F4A7C15))
    return _mix64(h ^ (np.uint64(step) + np.uint64(0xD1B54A32D192ED03)))


@jit(**JIT)
def _uniform_keyed(key, site, purpose):
    h = _mix64(key ^ (np.uint64(site) + np.uint64(0x8CB92BA72F3D8DD7)))
    h = _mix64(h ^ (np.uint64(purpose) + np.uint64(0xF1357AEA2E62A9C5)))
    return np.float64(h >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@jit(**JIT)
def rng_uniform(seed, step, site, purpose):
    """Uniform double in [0, 1) for (seed, step, site, purpose); numba twin of ``sim.rng.uniform``."""
    return _uniform_keyed(_step_key(seed, step), site, purpose)


# ---- bits and purposes (kept equal to sim.lattice / sim.rng; a test checks them) ----
_REST = 64
_HEAP = 1
_BLOCKED = 2
_BOTTOM = 4
_P_GRAVITY = 1
_P_STEER = 2
_P_COLLIDE = 8
_P_PLATE = 9
_P_REDIST = 16
_P_BLOCK = 17
_P_STICK = 18  # sim.rules.P_STICK
# counters
_C_INJECTED, _C_REMOVED, _C_WAITS, _C_HOPS, _C_HEAPCOLL, _C_FREESTOP, _C_PLATESTOP, _C_BLOCKED, _C_GRAVITY = range(9)
# kinds of extra rest particles
_K_HEAPCOLL, _K_FREE, _K_PLATE = 0, 1, 2


@jit(**JIT)
def _popcount6(b):
    n = 0
    for k in range(6):
        n += (b >> k) & 1
    return n


@jit(**JIT)
def _is_gravity_candidate(s, c, f, nbr):
    """Could gravity move the rest particle at s (ignoring the exclusion on its own bits)?"""
    if (c[s] & _REST) == 0:
        return False
    q4 = nbr[s, 4]
    q5 = nbr[s, 5]
    free4 = q4 >= 0 and (c[q4] & _REST) == 0
    free5 = q5 >= 0 and (c[q5] & _REST) == 0
    if not (free4 or free5):
        return False
    if f[s] & _BLOCKED:
        heap4 = q4 >= 0 and (c[q4] & _REST) != 0 and (f[q4] & _HEAP) != 0
        heap5 = q5 >= 0 and (c[q5] & _REST) != 0 and (f[q5] & _HEAP) != 0
        if heap4 or heap5:
            return False
    return True


@jit(**JIT)
def _add(lst, n, marker, s):
    if marker[s] == 0:
        marker[s] = 1
        lst[n] = s
        n += 1
    return n


@jit(**JIT)
def _touch(q, c, f, nbr, glist, g_n, in_g, flist, f_n, in_f):
    """Re-evaluate the lists after the rest bit or flags of q changed; returns (g_n, f_n)."""
    if _is_gravity_candidate(q, c, f, nbr):
        g_n = _add(glist, g_n, in_g, q)
    for k in (1, 2):
        x = nbr[q, k]
        if x >= 0 and _is_gravity_candidate(x, c, f, nbr):
            g_n = _add(glist, g_n, in_g, x)
    if (c[q] & _REST) != 0 and (f[q] & _HEAP) == 0:
        f_n = _add(flist, f_n, in_f, q)
    return g_n, f_n


@jit(**JIT)
def fast_advance(
    c,
    f,
    counters,
    scalars,
    n_steps,
    seed,
    nbr,
    refl,
    L,
    source,
    n_particles,
    inject_every,
    p,
    g,
    eta,
    s_steer,
    g_up,
    n_out,
    out_cell,
    out_extra,
    cum,
    redist_rule,
    wet_rule,
    supported_join,
    max_hops,
    stop_when_done,
    stop_at_injected,
):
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
    nbr : int32 (L*L, 6)
        Neighbour table, site-major (-1 outside); ``refl`` int8 (6, L*L) the wall reflection table.
    Other arguments are the resolved parameters and the compiled collision table.
    stop_when_done : bool
        Stop before a step when all particles are injected and the state cannot change.
    stop_at_injected : int
        Stop after the step in which the injected count reaches this value (0: never).

    Returns
    -------
    int
        Steps run.
    """
    n = L * L
    g_half = 0.5 * g
    # ---- build the lists from the state (one O(L^2) scan) ----
    mlist = np.empty(n, np.int32)
    in_m = np.zeros(n, np.uint8)
    mnext = np.empty(n, np.int32)
    in_mn = np.zeros(n, np.uint8)
    mov_next = np.zeros(n, np.uint8)
    glist = np.empty(n, np.int32)
    in_g = np.zeros(n, np.uint8)
    flist = np.empty(n, np.int32)
    in_f = np.zeros(n, np.uint8)
    xlist = np.empty(n, np.int32)
    in_x = np.zeros(n, np.uint8)
    x_hc = np.zeros(n, np.uint8)
    x_free = np.zeros(n, np.uint8)
    x_plate = np.zeros(n, np.uint8)
    dec_site = np.empty(n, np.int32)
    dec_k = np.empty(n, np.int8)
    kinds = np.empty(16, np.int8)
    free_nb = np.empty(6, np.int32)
    pref_nb = np.empty(6, np.int32)
    in_nb = np.empty(6, np.int32)
    m_n = 0
    g_n = 0
    f_n = 0
    for s in range(n):
        if c[s] & 63:
            m_n = _add(mlist, m_n, in_m, s)
        if _is_gravity_candidate(s, c, f, nbr):
            g_n = _add(glist, g_n, in_g, s)
        if (c[s] & _REST) != 0 and (f[s] & _HEAP) == 0:
            f_n = _add(flist, f_n, in_f, s)

    done_steps = 0
    while done_steps < n_steps:
        t = scalars[0]
        # ---- done? (all injected, nothing moving, no gravity candidate) ----
        if stop_when_done and counters[_C_INJECTED] >= n_particles:
            any_moving = False
            for idx in range(m_n):
                if c[mlist[idx]] & 63:
                    any_moving = True
                    break
            if not any_moving:
                any_cand = False
                for idx in range(g_n):
                    if _is_gravity_candidate(glist[idx], c, f, nbr):
                        any_cand = True
                        break
                if not any_cand:
                    return done_steps
        key = _step_key(seed, t)

        # ---- 1. injection ----
        if counters[_C_INJECTED] < n_particles and t >= scalars[1]:
            if c[source] == 0:
                c[source] = _REST
                f[source] = 0
                counters[_C_INJECTED] += 1
                scalars[1] = t + inject_every
                g_n, f_n = _touch(source, c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)
            else:
                counters[_C_WAITS] += 1

        # ---- 2. gravity on rest particles: decide on the snapshot, then apply ----
        nd = 0
        w = 0
        for idx in range(g_n):
            s = glist[idx]
            if not _is_gravity_candidate(s, c, f, nbr):
                in_g[s] = 0
                continue
            glist[w] = s
            w += 1
            u = _uniform_keyed(key, s, _P_GRAVITY)
            k = -1
            if u < g_half:
                k = 4
            elif u < g:
                k = 5
            if k >= 0:
                q = nbr[s, k]
                if q >= 0 and (c[q] & _REST) == 0 and ((c[s] >> k) & 1) == 0:
                    dec_site[nd] = s
                    dec_k[nd] = k
                    nd += 1
        g_n = w
        for d in range(nd):
            s = dec_site[d]
            c[s] = (c[s] & ~_REST) | (1 << dec_k[d])
            f[s] = 0
            m_n = _add(mlist, m_n, in_m, s)
        counters[_C_GRAVITY] += nd
        for d in range(nd):
            g_n, f_n = _touch(dec_site[d], c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)

        # ---- 3. free-flight steering ----
        for idx in range(m_n):
            s = mlist[idx]
            cell = np.int64(c[s])
            if (cell & 63) == 0:
                continue
            q4 = nbr[s, 4]
            q5 = nbr[s, 5]
            if (q4 >= 0 and (c[q4] & _REST) != 0) or (q5 >= 0 and (c[q5] & _REST) != 0):
                continue
            before = cell
            for k in (1, 2, 4, 5):
                if (before >> k) & 1:
                    if k == 1:
                        tgt, prob = 5, g_up
                    elif k == 2:
                        tgt, prob = 4, g_up
                    elif k == 4:
                        tgt, prob = 5, s_steer
                    else:
                        tgt, prob = 4, s_steer
                    if ((cell >> tgt) & 1) == 0 and _uniform_keyed(key, s, _P_STEER + k) < prob:
                        cell = (cell & ~(1 << k)) | (1 << tgt)
            c[s] = cell

        # ---- 4. heap collisions, 5. free collisions ----
        x_n = 0
        for idx in range(m_n):
            s = mlist[idx]
            cell = np.int64(c[s])
            if (cell & 63) == 0:
                continue
            if (cell & _REST) != 0 and (f[s] & _HEAP) != 0:
                nh = _popcount6(cell & 63)
                c[s] = _REST
                x_hc[s] += nh
                counters[_C_HEAPCOLL] += nh
                x_n = _add(xlist, x_n, in_x, s)
            elif n_out[cell] > 1:
                u = _uniform_keyed(key, s, _P_COLLIDE)
                j = 0
                while u >= cum[cell, j]:
                    j += 1
                newc = np.int64(out_cell[cell, j])
                ex = np.int64(out_extra[cell, j])
                stopped = ex + ((newc >> 6) & 1) - ((cell >> 6) & 1)
                counters[_C_FREESTOP] += stopped
                c[s] = newc
                if ex > 0:
                    x_free[s] += ex
                    x_n = _add(xlist, x_n, in_x, s)
                if (newc & _REST) != 0 and (cell & _REST) == 0:
                    g_n, f_n = _touch(s, c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)

        # ---- 10b. wet "contact" rule: a mover on a free site above a heap particle sticks (decide, then apply) ----
        if wet_rule == 1 and eta > 0.0:
            nd = 0
            for idx in range(m_n):
                s = mlist[idx]
                cell = np.int64(c[s])
                if (cell & 63) == 0 or (cell & _REST) != 0:
                    continue
                q4 = nbr[s, 4]
                q5 = nbr[s, 5]
                heap4 = q4 >= 0 and (c[q4] & _REST) != 0 and (f[q4] & _HEAP) != 0
                heap5 = q5 >= 0 and (c[q5] & _REST) != 0 and (f[q5] & _HEAP) != 0
                if (heap4 or heap5) and _uniform_keyed(key, s, _P_STICK) < eta:
                    dec_site[nd] = s
                    nd += 1
            for d in range(nd):
                s = dec_site[d]
                cell = np.int64(c[s])
                low = cell & (-cell)  # the mover with the lowest k sticks
                c[s] = (cell & ~low) | _REST
                f[s] = _HEAP | _BLOCKED
            counters[_C_BLOCKED] += nd
            for d in range(nd):
                g_n, f_n = _touch(dec_site[d], c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)

        # ---- 7. bottom plate: stop with p ----
        for idx in range(m_n):
            s = mlist[idx]
            if s >= L:
                continue
            for k in (4, 5):
                if (c[s] >> k) & 1:
                    if _uniform_keyed(key, s, _P_PLATE + k - 4) < p:
                        c[s] = c[s] & ~(1 << k)
                        counters[_C_PLATESTOP] += 1
                        if (c[s] & _REST) == 0:
                            c[s] = c[s] | _REST
                            f[s] = _HEAP | _BOTTOM
                            g_n, f_n = _touch(s, c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)
                        else:
                            x_plate[s] += 1
                            x_n = _add(xlist, x_n, in_x, s)

        # ---- 6. redistribution of extra rest particles, increasing site index (10: blocking) ----
        for a in range(1, x_n):  # insertion sort: X is tiny
            v = xlist[a]
            b = a - 1
            while b >= 0 and xlist[b] > v:
                xlist[b + 1] = xlist[b]
                b -= 1
            xlist[b + 1] = v
        for idx in range(x_n):
            origin = xlist[idx]
            ne = 0
            for _ in range(x_hc[origin]):
                kinds[ne] = _K_HEAPCOLL
                ne += 1
            for _ in range(x_free[origin]):
                kinds[ne] = _K_FREE
                ne += 1
            for _ in range(x_plate[origin]):
                kinds[ne] = _K_PLATE
                ne += 1
            x_hc[origin] = 0
            x_free[origin] = 0
            x_plate[origin] = 0
            in_x[origin] = 0
            for e in range(ne):
                cur = origin
                hop = 0
                while True:
                    u = _uniform_keyed(key, origin, _P_REDIST + ((e + 16 * hop) << 8))
                    n_in = 0
                    n_free = 0
                    n_pref = 0
                    for k in range(6):
                        q = nbr[cur, k]
                        if q < 0:
                            continue
                        in_nb[n_in] = q
                        n_in += 1
                        if (c[q] & _REST) == 0:
                            free_nb[n_free] = q
                            n_free += 1
                            # preferred: not up (rule 1) or not down (rule 2)
                            if (redist_rule == 1 and k != 1 and k != 2) or (redist_rule == 2 and k < 4):
                                pref_nb[n_pref] = q
                                n_pref += 1
                    hop += 1
                    if hop > max_hops:
                        scalars[2] = STATUS_MAX_HOPS
                        return done_steps
                    q = -1
                    if redist_rule == 3:  # blind walk: hop anywhere, stop where there is no rest particle
                        nxt = in_nb[min(int(u * n_in), n_in - 1)]
                        if (c[nxt] & _REST) == 0:
                            q = nxt
                    elif n_pref > 0:
                        q = pref_nb[min(int(u * n_pref), n_pref - 1)]
                    elif n_free > 0:
                        q = free_nb[min(int(u * n_free), n_free - 1)]
                    if q >= 0:
                        kind = kinds[e]
                        fl = 0
                        if kind != _K_FREE:
                            fl = _HEAP
                            if q < L:
                                fl |= _BOTTOM
                            if kind == _K_HEAPCOLL and eta > 0.0:
                                if _uniform_keyed(key, origin, _P_BLOCK + (e << 8)) < eta:
                                    fl |= _BLOCKED
                                    counters[_C_BLOCKED] += 1
                        c[q] = c[q] | _REST
                        f[q] = fl
                        g_n, f_n = _touch(q, c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)
                        break
                    cur = in_nb[min(int(u * n_in), n_in - 1)]
                counters[_C_HOPS] += hop

        # ---- 11. supported free rest particles join the heap ----
        if supported_join:
            w = 0
            for idx in range(f_n):
                s = flist[idx]
                if (c[s] & _REST) == 0 or (f[s] & _HEAP) != 0:
                    in_f[s] = 0
                    continue
                q4 = nbr[s, 4]
                q5 = nbr[s, 5]
                sup4 = q4 < 0 or (c[q4] & _REST) != 0
                sup5 = q5 < 0 or (c[q5] & _REST) != 0
                if sup4 and sup5:
                    f[s] = f[s] | _HEAP
                    if s < L:
                        f[s] = f[s] | _BOTTOM
                    in_f[s] = 0
                    g_n, _unused = _touch(s, c, f, nbr, glist, g_n, in_g, flist, f_n, in_f)  # s is heap now: F unchanged
                    continue
                flist[w] = s
                w += 1
            f_n = w

        # ---- 8. walls, 9. propagation ----
        mn_n = 0
        for idx in range(m_n):
            s = mlist[idx]
            in_m[s] = 0
            cell = np.int64(c[s])
            mv = cell & 63
            if mv == 0:
                continue
            for k in range(6):
                if (mv >> k) & 1:
                    q = nbr[s, k]
                    if q >= 0:
                        mov_next[q] |= 1 << k
                        mn_n = _add(mnext, mn_n, in_mn, q)
                    else:
                        r = refl[k, s]
                        if r < 0:
                            counters[_C_REMOVED] += 1
                        else:
                            mov_next[s] |= 1 << r
                            mn_n = _add(mnext, mn_n, in_mn, s)
            c[s] = cell & _REST
        for idx in range(mn_n):
            q = mnext[idx]
            c[q] = c[q] | mov_next[q]
            mov_next[q] = 0
            in_mn[q] = 0
            mlist[idx] = q
            in_m[q] = 1
        m_n = mn_n

        scalars[0] = t + 1
        done_steps += 1
        if stop_at_injected > 0 and counters[_C_INJECTED] >= stop_at_injected:
            return done_steps
    return done_steps
