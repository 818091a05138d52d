"""The fast active-set kernel equals the dense reference bit for bit; both follow the rules.

Bit identity is checked every step (cells, flags, counters, step, injection schedule) on
random parameter sets, dry and wet, from an empty box and from random dense states that
exercise collisions, multiple extras, long redistribution walks and walls. Conservation
(on lattice = injected - removed) is asserted every step.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import InputError
from sim import lattice as lat
from sim.engine import advance, prepare
from sim.lattice import SimState
from sim.params import SimParams
from sim.rng import redistribution_purpose as rng_purpose
from sim.rng import uniform
from sim.rules import (
    COLLISION_TABLES,
    P_STICK,
    REDISTRIBUTION_RULES,
    WET_BLOCKING_RULES,
)

KERNELS = ("fast", "dense")
prob = st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0))


def _params(draw, L):
    return SimParams(
        L=L,
        particles=draw(st.integers(1, min(400, L * L // 2))),
        inject_every=draw(st.integers(1, 8)),
        p=draw(prob),
        g=draw(st.one_of(st.just(1.0), st.floats(0.05, 1.0))),
        eta=draw(st.one_of(st.just(0.0), st.floats(0.0, 1.0))),
        s=draw(prob),
        g_up=draw(st.one_of(st.none(), prob)),
        side_walls=draw(st.sampled_from(["reflect", "open"])),
        collision_table=draw(st.sampled_from(sorted(COLLISION_TABLES))),
        redistribution=draw(st.sampled_from(sorted(REDISTRIBUTION_RULES))),
        wet_blocking=draw(st.sampled_from(sorted(WET_BLOCKING_RULES))),
        wet_kappa=draw(st.one_of(st.just(1.0), st.floats(0.0, 1.0))),
        supported_rest_joins_heap=draw(st.booleans()),
    )


def _assert_same(a: SimState, b: SimState) -> None:
    assert a.step == b.step and a.next_injection == b.next_injection
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_array_equal(a.counters, b.counters)


def _assert_conserved(s: SimState) -> None:
    assert s.n_particles() == s.counter("injected") - s.counter("removed")
    # flags only on rest particles; sustained only in row 0
    assert not np.any(s.flags[(s.cells & lat.REST) == 0])
    assert not np.any(s.flags[1:] & lat.BOTTOM)
    heap0 = (s.flags[0] & lat.HEAP) != 0
    assert np.all(s.flags[0][heap0] & lat.BOTTOM)  # a heap particle on the plate is sustained by it
    assert np.all(s.flags[(s.flags & lat.BLOCKED) != 0] & lat.HEAP)  # only heap particles are blocked


def _run_both(params: SimParams, seed: int, n_steps: int, start: SimState | None = None, every: int = 1):
    a = start.copy() if start is not None else SimState.new(params.L)
    b = a.copy()
    for _ in range(0, n_steps, every):
        advance(a, params, every, seed=seed, kernel="fast")
        advance(b, params, every, seed=seed, kernel="dense")
        _assert_same(a, b)
        _assert_conserved(a)
    return a


def _random_state(rng: np.random.Generator, L: int, density: float, moving: float) -> SimState:
    st_ = SimState.new(L)
    rest = rng.random((L, L)) < density
    heap = rest & (rng.random((L, L)) < 0.7)
    blocked = heap & (rng.random((L, L)) < 0.3)
    st_.cells[rest] = lat.REST
    mov = (rng.random((L, L, 6)) < moving) * (1 << np.arange(6))
    st_.cells |= mov.sum(axis=2).astype(np.uint8)
    st_.flags[heap] = lat.HEAP
    st_.flags[blocked] |= lat.BLOCKED
    st_.flags[0][heap[0]] |= lat.BOTTOM
    st_.counters[lat.C_INJECTED] = st_.n_particles()
    return st_


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_fast_equals_dense_growing_from_empty(data):
    L = data.draw(st.sampled_from([16, 17, 24, 33, 40]))
    params = _params(data.draw, L)
    seed = data.draw(st.integers(0, 2**64 - 1))
    _run_both(params, seed, 300)


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_fast_equals_dense_from_random_dense_states(data):
    L = data.draw(st.sampled_from([16, 19, 32]))
    params = _params(data.draw, L)
    seed = data.draw(st.integers(0, 2**64 - 1))
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32)))
    density = data.draw(st.floats(0.0, 0.6))
    # at most ~0.75 L^2 particles, so that every extra rest particle finds a free site
    start = _random_state(rng, L, density, data.draw(st.floats(0.0, (0.75 - density) / 6)))
    # injection goes on while fewer than L*L // 2 particles came in (the random start counts as injected)
    params = SimParams(**{**params.to_dict(), "particles": L * L // 2})
    _run_both(params, seed, 40, start=start)


def test_fast_equals_dense_on_a_longer_wet_run():
    params = SimParams(L=48, particles=600, inject_every=3, eta=0.05, p=0.3, g=0.8)
    end = _run_both(params, seed=2**63 + 11, n_steps=2400, every=40)
    assert end.counter("blocked") > 0 and end.counter("hops") > end.counter("heap_collisions") // 2


# ---------------- the rules, on hand-made states, for both kernels ----------------


def _place(L: int, *items: tuple[int, int, int, int]) -> SimState:
    """State with (j, i, cell bits, flags) placed; injected set so that conservation holds."""
    s = SimState.new(L)
    for j, i, cell, flags in items:
        s.cells[j, i] = cell
        s.flags[j, i] = flags
    s.counters[lat.C_INJECTED] = s.n_particles()
    s.next_injection = 10**9  # no injection during these tests
    return s


def _params_no_inject(**kw) -> SimParams:
    return SimParams(**{"L": 16, "particles": 1, **kw})


@pytest.mark.parametrize("kernel", KERNELS)
def test_gravity_releases_a_rest_particle_along_the_drawn_direction(kernel):
    params = _params_no_inject(g=1.0, s=0.0, supported_rest_joins_heap=False)
    s = _place(16, (8, 7, lat.REST, 0))
    seed = 5
    advance(s, params, 1, seed=seed, kernel=kernel)
    u = uniform(seed, 0, 8 * 16 + 7, 1)
    k = 4 if u < 0.5 else 5
    j, i = lat.neighbour(8, 7, k, 16)
    assert s.cells[j, i] == 1 << k and s.n_particles() == 1 and s.counter("gravity_releases") == 1


@pytest.mark.parametrize("kernel", KERNELS)
def test_heap_particle_with_heap_below_does_not_move(kernel):
    params = _params_no_inject(g=1.0)
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    s = _place(16, *base, (1, 7, lat.REST, lat.HEAP))
    before = s.copy()
    advance(s, params, 50, seed=1, kernel=kernel)
    np.testing.assert_array_equal(s.cells, before.cells)
    np.testing.assert_array_equal(s.flags, before.flags)


@pytest.mark.parametrize("kernel", KERNELS)
def test_blocked_particle_holds_over_a_gap_unblocked_one_falls(kernel):
    params = _params_no_inject(g=1.0)
    # row 0: heap everywhere except column 8; row 1, column 8 (odd row: lower neighbours (0,8), (0,9))
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16) if i != 8]
    blocked = _place(16, *base, (1, 8, lat.REST, lat.HEAP | lat.BLOCKED))
    advance(blocked, params, 50, seed=2, kernel=kernel)
    assert blocked.cells[1, 8] == lat.REST and blocked.flags[1, 8] == lat.HEAP | lat.BLOCKED
    loose = _place(16, *base, (1, 8, lat.REST, lat.HEAP))
    advance(loose, params, 50, seed=2, kernel=kernel)
    assert loose.cells[1, 8] == 0 and loose.cells[0, 8] == lat.REST  # it fell into the gap
    assert loose.flags[0, 8] & lat.HEAP and loose.flags[0, 8] & lat.BOTTOM


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize(("s_prob", "max_dx"), [(0.0, None), (1.0, 0.5)])
def test_free_flight_straight_or_zig_zag(kernel, s_prob, max_dx):
    L = 32
    params = SimParams(L=L, particles=1, s=s_prob, g_up=0.0, p=1.0)
    s = _place(L, (31, 10, 1 << 5, 0))  # moving down-right from the top row
    x, _ = lat.site_xy(L)
    x0 = x[31, 10]
    for n in range(1, 31):
        advance(s, params, 1, seed=3, kernel=kernel)
        (j,), (i,) = np.nonzero(s.cells)
        assert j == 31 - n
        if max_dx is None:  # a straight 60° line: x grows by 1/2 per row
            assert x[j, i] - x0 == pytest.approx(0.5 * n)
        else:  # zig-zag: it falls vertically
            assert abs(x[j, i] - x0) <= max_dx


@pytest.mark.parametrize("kernel", KERNELS)
def test_plate_stops_with_p1_and_reflects_with_p0(kernel):
    stop = _place(16, (0, 5, 1 << 4, 0))
    advance(stop, _params_no_inject(p=1.0), 1, seed=1, kernel=kernel)
    assert stop.cells[0, 5] == lat.REST and stop.flags[0, 5] == lat.HEAP | lat.BOTTOM
    bounce = _place(16, (0, 5, 1 << 4, 0))
    advance(bounce, _params_no_inject(p=0.0, s=0.0, g_up=0.0), 1, seed=1, kernel=kernel)
    assert bounce.cells[0, 5] == 1 << 2  # specular: down-left -> up-left, stays this step


@pytest.mark.parametrize("kernel", KERNELS)
def test_side_walls_reflect_or_remove(kernel):
    refl = _place(16, (4, 15, 1 << 0, 0))  # even row, right edge, moving +x
    advance(refl, _params_no_inject(s=0.0, g_up=0.0), 2, seed=1, kernel=kernel)
    assert refl.cells[4, 14] == 1 << 3 and refl.counter("removed") == 0
    gone = _place(16, (4, 15, 1 << 0, 0))
    advance(gone, _params_no_inject(side_walls="open"), 1, seed=1, kernel=kernel)
    assert gone.n_particles() == 0 and gone.counter("removed") == 1


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("eta", [0.0, 1.0])
def test_heap_collision_joins_heap_on_a_free_neighbour(kernel, eta):
    params = _params_no_inject(eta=eta, g=1e-9)
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    # a particle moving -x sits on the heap site (0, 8): it stops and hops to a free neighbour (row 1)
    s = _place(16, *base, (0, 8, lat.REST | (1 << 3), lat.HEAP | lat.BOTTOM))
    advance(s, params, 1, seed=4, kernel=kernel)
    assert s.counter("heap_collisions") == 1 and s.counter("hops") == 1
    (i,) = np.nonzero(s.cells[1])
    assert i.size == 1 and abs(i[0] - 8 + 0.5) == 0.5  # one of the two upper neighbours of (0, 8)
    flags = s.flags[1, i[0]]
    assert flags & lat.HEAP and not flags & lat.BOTTOM
    assert bool(flags & lat.BLOCKED) == (eta == 1.0)


@pytest.mark.parametrize("kernel", KERNELS)
def test_head_on_pair_with_p1_makes_two_rest_particles(kernel):
    params = _params_no_inject(p=1.0, g=1e-9, supported_rest_joins_heap=False)
    s = _place(16, (8, 8, (1 << 0) | (1 << 3), 0))
    advance(s, params, 1, seed=9, kernel=kernel)
    assert s.n_rest() == 2 and s.n_moving() == 0 and s.counter("free_stops") == 2
    assert s.cells[8, 8] == lat.REST and not np.any(s.flags)


@pytest.mark.parametrize("kernel", KERNELS)
def test_supported_rest_particle_joins_heap(kernel):
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    on = _place(16, *base, (1, 6, lat.REST, 0))
    advance(on, _params_no_inject(), 1, seed=1, kernel=kernel)
    assert on.flags[1, 6] == lat.HEAP
    off = _place(16, *base, (1, 6, lat.REST, 0))
    advance(off, _params_no_inject(supported_rest_joins_heap=False), 1, seed=1, kernel=kernel)
    assert off.flags[1, 6] == 0 and off.cells[1, 6] == lat.REST


@pytest.mark.parametrize("kernel", KERNELS)
def test_injection_waits_while_the_source_is_occupied(kernel):
    params = SimParams(L=16, particles=5, inject_every=1, g=1e-9)
    s = SimState.new(16)
    advance(s, params, 4, seed=1, kernel=kernel)
    assert s.counter("injected") == 1 and s.counter("injection_waits") == 3
    j, i = lat.source_site(16)
    assert s.cells[j, i] == lat.REST


@pytest.mark.parametrize("kernel", KERNELS)
def test_full_lattice_hits_the_hop_cap_with_a_clear_error(kernel):
    L = 16
    s = SimState.new(L)
    s.cells[:] = lat.REST
    s.flags[:] = lat.HEAP
    s.flags[0] |= lat.BOTTOM
    s.cells[5, 5] |= 1 << 0
    s.counters[lat.C_INJECTED] = s.n_particles()
    s.next_injection = 10**9
    params = SimParams(L=L, particles=L * L // 2, max_hops=500)
    with pytest.raises(InputError, match="max_hops = 500"):
        advance(s, params, 1, seed=1, kernel=kernel)


def test_geometry_neighbours_are_at_unit_distance_and_directions_invert():
    L = 17
    nbr = prepare(SimParams(L=L, particles=1)).nbr
    x, y = (a.ravel() for a in lat.site_xy(L))
    for k in range(6):
        ok = nbr[k] >= 0
        dx, dy = x[nbr[k, ok]] - x[ok], y[nbr[k, ok]] - y[ok]
        np.testing.assert_allclose(dx, np.cos(np.pi / 3 * k), atol=1e-12)
        np.testing.assert_allclose(dy, np.sin(np.pi / 3 * k), atol=1e-12)
        back = nbr[(k + 3) % 6, nbr[k, ok]]
        np.testing.assert_array_equal(back, np.flatnonzero(ok))
    assert lat.source_site(L) == (16, 8) and lat.source_x(L) == 8.0


@pytest.mark.parametrize("walls", ["reflect", "open"])
@pytest.mark.parametrize("L", [16, 17])
def test_reflections_never_put_two_particles_on_one_bit(walls, L):
    # every site full of moving particles: propagation with reflections must keep them all
    params = SimParams(L=L, particles=1, side_walls=walls, collision_table="none", p=0.0)
    s = SimState.new(L)
    s.cells[:] = lat.MOVING_MASK
    s.counters[lat.C_INJECTED] = s.n_particles()
    s.next_injection = 10**9
    for kernel in KERNELS:
        t = s.copy()
        advance(t, params, 3, seed=1, kernel=kernel)
        _assert_conserved(t)
        if walls == "reflect":
            assert t.counter("removed") == 0


def test_result_does_not_depend_on_the_numba_thread_count():
    import numba

    params = SimParams(L=32, particles=200, inject_every=2, eta=0.02)
    states = []
    for threads in sorted({1, numba.config.NUMBA_NUM_THREADS}):
        numba.set_num_threads(threads)
        try:
            s = SimState.new(32)
            advance(s, params, 1500, seed=99)
            states.append(s)
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for s in states[1:]:
        _assert_same(s, states[0])
    _assert_same(states[0], _run_both(params, 99, 1500, every=500))


def test_reflection_table_is_specular_on_edges_and_backwards_at_clashing_corners():
    L = 16  # row 15 (top) is odd
    refl = lat.reflection_table(L, "reflect")
    site = lambda j, i: j * L + i  # noqa: E731
    assert refl[0, site(4, 15)] == 3  # even row, right wall: only +x leaves
    assert [refl[k, site(5, 15)] for k in (0, 1, 5)] == [3, 2, 4]  # odd row, right wall: flip x
    assert [refl[k, site(4, 0)] for k in (2, 3, 4)] == [1, 0, 5]  # even row, left wall
    assert [refl[k, site(15, 7)] for k in (1, 2)] == [5, 4]  # top wall: flip y
    assert [refl[k, site(0, 7)] for k in (4, 5)] == [2, 1]  # bottom plate: flip y (docs/model.md rule 7)
    assert [refl[k, site(15, 15)] for k in (0, 1, 2, 5)] == [3, 4, 5, 2]  # top-right corner: backwards
    opened = lat.reflection_table(L, "open")
    assert [opened[k, site(5, 15)] for k in (0, 1, 5)] == [lat.REMOVE] * 3
    assert [opened[k, site(0, 7)] for k in (4, 5)] == [2, 1]


# ---------------- redistribution rules (docs/model.md rule 6 and its named variants) ----------------


@pytest.mark.parametrize("rule", sorted(REDISTRIBUTION_RULES))
def test_fast_equals_dense_for_every_redistribution_rule(rule):
    L = 24
    rng_ = np.random.default_rng(REDISTRIBUTION_RULES[rule])
    start = _random_state(rng_, L, 0.55, 0.03)  # dense heap: long walks, several extras per site
    params = SimParams(L=L, particles=L * L // 2, inject_every=2, eta=0.3, p=0.4, redistribution=rule)
    end = _run_both(params, seed=77 + REDISTRIBUTION_RULES[rule], n_steps=60, start=start)
    assert end.counter("hops") > end.counter("heap_collisions") > 0


def _lone_heap_hit(rule: str, seed: int, kernel: str) -> tuple[int, int]:
    """A particle moving -x hits a lone heap particle at (5, 8): where does the extra land?"""
    s = _place(16, (5, 8, lat.REST | (1 << 3), lat.HEAP))
    advance(s, _params_no_inject(g=1e-9, redistribution=rule, supported_rest_joins_heap=False), 1, seed=seed,
            kernel=kernel)
    assert s.counter("heap_collisions") == 1 and s.n_rest() == 2 and s.n_moving() == 0
    (j, i), = [tuple(x) for x in np.argwhere(s.cells & lat.REST) if tuple(x) != (5, 8)]
    return int(j), int(i)


@pytest.mark.parametrize("kernel", KERNELS)
def test_free_not_down_never_sends_the_extra_below_while_another_free_neighbour_exists(kernel):
    rows = {rule: {_lone_heap_hit(rule, seed, kernel)[0] for seed in range(40)}
            for rule in ("uniform-free", "free-not-down", "free-not-up")}
    assert rows["free-not-down"] == {5, 6}
    assert rows["free-not-up"] == {4, 5}
    assert rows["uniform-free"] == {4, 5, 6}


@pytest.mark.parametrize("kernel", KERNELS)
def test_blind_walk_hops_to_the_drawn_neighbour_free_or_not(kernel):
    # row 0 full of heap; a particle moving -x sits on (0, 8): in-box neighbours (k order) 0, 1, 2, 3
    params = _params_no_inject(g=1e-9, redistribution="blind-walk")
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    first_free = walked = 0
    for seed in range(30):
        s = _place(16, *base, (0, 8, lat.REST | (1 << 3), lat.HEAP | lat.BOTTOM))
        advance(s, params, 1, seed=seed, kernel=kernel)
        u = uniform(seed, 0, 8, rng_purpose(0, 0))
        k = (0, 1, 2, 3)[int(u * 4)]
        if k in (1, 2):  # an upper neighbour is free: it lands there in one hop
            assert s.counter("hops") == 1 and s.cells[lat.neighbour(0, 8, k, 16)] == lat.REST
            first_free += 1
        else:  # a heap neighbour: it walks on from there
            assert s.counter("hops") > 1
            walked += 1
    assert first_free and walked


def test_an_isolated_kink_has_three_empty_neighbours_one_on_top_of_the_layer():
    """The paper's r = 1/3 geometry (the kink of benchmarks/sim_variants.py): K's empty neighbours."""
    L, x0, m = 24, 14, 6
    s = SimState.new(L)
    for j in range(L):  # right 60° facet, rows below m one site longer; K = end of row m - 1
        imax = x0 - (j + 1) // 2 + (1 if j < m else 0)
        if imax >= 0:
            s.cells[j, : imax + 1] = lat.REST
    k_site = (m - 1) * L + int(np.flatnonzero(s.cells[m - 1]).max())
    nbr = prepare(SimParams(L=L, particles=1)).nbr
    free = [k for k in range(6) if not s.cells.flat[nbr[k, k_site]] & lat.REST]
    assert free == [0, 1, 2]
    stable = [k for k in free if all(s.cells.flat[nbr[d, nbr[k, k_site]]] & lat.REST for d in (4, 5))]
    assert stable == [2]


# ---------------- wet blocking rules (docs/model.md rule 10 and the "contact" variant) ----------------


@pytest.mark.parametrize("rule", sorted(REDISTRIBUTION_RULES))
def test_fast_equals_dense_with_contact_blocking(rule):
    params = SimParams(L=32, particles=300, inject_every=2, eta=0.2, p=0.3, redistribution=rule,
                       wet_blocking="contact")
    end = _run_both(params, seed=2**40 + REDISTRIBUTION_RULES[rule], n_steps=800, every=20)
    assert end.counter("blocked") > 0


@pytest.mark.parametrize("kernel", KERNELS)
def test_contact_blocking_sticks_a_particle_sliding_on_the_heap(kernel):
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    # (1, 6) moves +x above the heap row; (5, 6) moves +x in free flight (nothing below it)
    items = (*base, (1, 6, 1 << 0, 0), (5, 6, 1 << 0, 0))
    for rule, eta, stuck in (("contact", 1.0, True), ("landing", 1.0, False), ("contact", 0.0, False)):
        s = _place(16, *items)
        advance(s, _params_no_inject(eta=eta, wet_blocking=rule, s=0.0, g_up=0.0), 1, seed=3, kernel=kernel)
        assert (s.cells[1, 6] == lat.REST and s.flags[1, 6] == lat.HEAP | lat.BLOCKED) == stuck
        assert s.counter("blocked") == int(stuck) and s.cells[5, 7] == 1 << 0  # free flight never sticks
        assert s.cells[1, 7] == (0 if stuck else 1 << 0)


@pytest.mark.parametrize("rule", ["collision", "contact-mark", "hop"])
def test_fast_equals_dense_with_event_blocking(rule):
    params = SimParams(L=32, particles=300, inject_every=2, eta=0.1, wet_kappa=2.5, p=0.3,
                       wet_blocking=rule)
    end = _run_both(params, seed=2**41 + WET_BLOCKING_RULES[rule], n_steps=800, every=20)
    assert end.counter("blocked") > 0


@pytest.mark.parametrize("kernel", KERNELS)
def test_collision_rule_blocks_the_heap_particle_that_is_hit(kernel):
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    for kappa, marked in ((1.0, True), (0.0, False)):
        # a particle moving -x sits on the heap site (0, 8): it stops; the hit particle is blocked
        s = _place(16, *base, (0, 8, lat.REST | (1 << 3), lat.HEAP | lat.BOTTOM))
        params = _params_no_inject(eta=1.0, wet_kappa=kappa, wet_blocking="collision", g=1e-9)
        advance(s, params, 1, seed=4, kernel=kernel)
        assert bool(s.flags[0, 8] & lat.BLOCKED) == marked
        assert s.counter("blocked") == int(marked) + 1  # + the extra, blocked on landing (eta = 1)


@pytest.mark.parametrize("kernel", KERNELS)
def test_contact_mark_blocks_the_heap_particles_under_a_slider(kernel):
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    # (1, 6) moves +x above the heap row: its lower neighbours (0, 6), (0, 7) get blocked
    items = (*base, (1, 6, 1 << 0, 0), (5, 6, 1 << 0, 0))
    for kappa, marked in ((1.0, True), (0.0, False)):
        s = _place(16, *items)
        params = _params_no_inject(eta=1.0, wet_kappa=kappa, wet_blocking="contact-mark", s=0.0, g_up=0.0)
        advance(s, params, 1, seed=3, kernel=kernel)
        blocked = {int(i) for i in np.flatnonzero(s.flags[0] & lat.BLOCKED)}
        assert blocked == ({6, 7} if marked else set())
        assert s.counter("blocked") == len(blocked) and s.cells[1, 7] == 1 << 0  # the slider moves on


@pytest.mark.parametrize("kernel", KERNELS)
def test_hop_rule_blocks_the_walking_particle(kernel):
    base = [(0, i, lat.REST, lat.HEAP | lat.BOTTOM) for i in range(16)]
    for kappa, blocked in ((1.0, True), (0.0, False)):
        s = _place(16, *base, (0, 8, lat.REST | (1 << 3), lat.HEAP | lat.BOTTOM))
        params = _params_no_inject(eta=1e-12, wet_kappa=kappa * 1e12, wet_blocking="hop", g=1e-9)
        advance(s, params, 1, seed=4, kernel=kernel)
        (i,) = np.nonzero(s.cells[1])
        assert bool(s.flags[1, i[0]] & lat.BLOCKED) == blocked and not s.flags[0, 8] & lat.BLOCKED
        assert s.counter("blocked") == int(blocked)


def test_wet_kappa_times_eta_must_be_a_probability():
    with pytest.raises(InputError, match="wet_kappa"):
        SimParams(L=16, particles=1, eta=0.5, wet_kappa=3.0, wet_blocking="contact")
    with pytest.raises(InputError, match="wet_kappa"):
        SimParams(L=16, particles=1, wet_kappa=-1.0)
    assert SimParams(L=16, particles=1, eta=0.5, wet_kappa=3.0).eta_event == 0.0  # "landing" has no event


def test_stick_purpose_differs_from_every_sim_rng_purpose():
    from sim import _bits, kernels, rng

    low_bytes = {rng.P_GRAVITY, rng.P_COLLIDE, rng.P_PLATE, rng.P_PLATE + 1, rng.P_REDIST, rng.P_BLOCK}
    low_bytes |= {rng.P_STEER + k for k in range(6)}
    assert P_STICK not in low_bytes and P_STICK < 256 and kernels._P_STICK == P_STICK
    assert _bits.P_EVENT not in low_bytes | {P_STICK} and _bits.P_EVENT < 256
