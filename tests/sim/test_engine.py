"""The single-sample driver: resumable, chunk-invariant, snapshots, saved states, errors, heap shape."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import InputError
from sim import lattice as lat
from sim.engine import advance, is_done, simulate
from sim.lattice import SimState
from sim.params import SimParams

KERNELS = ("fast", "dense")
SMALL = SimParams(L=24, particles=60, inject_every=4, eta=0.01)


def _same(a: SimState, b: SimState) -> bool:
    return (
        a.step == b.step
        and a.next_injection == b.next_injection
        and np.array_equal(a.cells, b.cells)
        and np.array_equal(a.flags, b.flags)
        and np.array_equal(a.counters, b.counters)
    )


@pytest.mark.parametrize("kernel", KERNELS)
def test_100_then_100_steps_equal_200_steps(kernel):
    a = SimState.new(24)
    advance(a, SMALL, 100, seed=42, kernel=kernel)
    advance(a, SMALL, 100, seed=42, kernel=kernel)
    b = SimState.new(24)
    advance(b, SMALL, 200, seed=42, kernel=kernel)
    assert _same(a, b) and a.step == 200 and a.counter("injected") > 0


@settings(max_examples=10, deadline=None)
@given(cuts=st.lists(st.integers(0, 300), min_size=1, max_size=5), seed=st.integers(0, 2**64 - 1))
def test_any_split_of_a_run_gives_the_same_state(cuts, seed):
    whole = SimState.new(24)
    advance(whole, SMALL, 300, seed=seed)
    parts = SimState.new(24)
    done = 0
    for cut in sorted(cuts) + [300]:
        advance(parts, SMALL, cut - done, seed=seed)
        done = cut
    assert _same(whole, parts)


def test_simulate_ends_done_and_matches_the_chunked_loop_and_the_dense_kernel():
    r = simulate(SMALL, seed=7, chunk_steps=1000)
    assert r.completed and is_done(r.state, SMALL)
    assert r.state.counter("injected") == SMALL.particles
    assert r.state.n_moving() == 0 and r.state.n_rest() == SMALL.particles
    # the documented chunked loop
    s = SimState.new(SMALL.L)
    while not is_done(s, SMALL) and s.step < SMALL.max_steps_value:
        advance(s, SMALL, 77, seed=7, stop_when_done=True)
    assert _same(r.state, s)
    for chunk in (1, 333):
        assert _same(simulate(SMALL, seed=7, chunk_steps=chunk).state, r.state)
    assert _same(simulate(SMALL, seed=7, kernel="dense").state, r.state)
    # finished means finished: more steps change nothing but the step counter
    t = r.state.copy()
    advance(t, SMALL, 50, seed=7)
    assert np.array_equal(t.cells, r.state.cells) and np.array_equal(t.flags, r.state.flags)


def test_seeds_matter_and_repeat():
    a = simulate(SMALL, seed=1).state
    b = simulate(SMALL, seed=1).state
    c = simulate(SMALL, seed=2).state
    assert _same(a, b) and not np.array_equal(a.cells, c.cells)


def test_snapshots_at_injected_counts_and_callback():
    seen: list[int] = []
    r = simulate(SMALL, seed=3, snapshot_at=(30, 10, 60), chunk_steps=50, callback=lambda s: seen.append(s.step))
    assert [s.n_injected for s in r.snapshots] == [10, 30, 60]
    for snap in r.snapshots:
        # replaying to the snapshot's step reproduces it, and the n-th particle came in that step
        s = SimState.new(SMALL.L)
        advance(s, SMALL, snap.step - 1, seed=3)
        assert s.counter("injected") == snap.n_injected - 1
        advance(s, SMALL, 1, seed=3)
        assert s.counter("injected") == snap.n_injected
        assert np.array_equal(s.cells, snap.cells) and np.array_equal(s.flags, snap.flags)
    assert seen and seen == sorted(seen) and seen[-1] == r.state.step
    assert r.timings["kernel"] > 0 and r.timings["total"] >= r.timings["kernel"]


def test_saved_state_round_trips_and_resumes_bit_identically(tmp_path):
    whole = simulate(SMALL, seed=11).state
    part = SimState.new(SMALL.L)
    advance(part, SMALL, 123, seed=11)
    path = part.to_npz(tmp_path / "state.npz")
    back = SimState.from_npz(path)
    assert _same(back, part)
    assert _same(SimState.from_arrays(part.to_arrays()), part)
    resumed = simulate(SMALL, seed=11, state=back).state
    assert _same(resumed, whole)


def test_max_steps_stops_an_unfinished_run():
    params = SimParams(L=24, particles=60, inject_every=4, max_steps=100)
    r = simulate(params, seed=1)
    assert not r.completed and r.state.step == 100


def test_bad_arguments_raise_input_errors(tmp_path):
    s = SimState.new(24)
    with pytest.raises(InputError, match="kernel"):
        advance(s, SMALL, 1, seed=1, kernel="gpu")
    with pytest.raises(InputError, match="seed"):
        advance(s, SMALL, 1, seed=-3)
    with pytest.raises(InputError, match="n_steps"):
        advance(s, SMALL, -1, seed=1)
    with pytest.raises(InputError, match="params.L"):
        advance(SimState.new(32), SMALL, 1, seed=1)
    with pytest.raises(InputError, match="snapshot_at"):
        simulate(SMALL, seed=1, snapshot_at=(0,))
    with pytest.raises(InputError, match="no such file"):
        SimState.from_npz(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable simulator state"):
        SimState.from_npz(tmp_path / "junk.npz")


def test_default_options_grow_one_central_heap_near_60_degrees():
    """Smoke check of the shape at L = 128, 3000 particles (the paper's angle is 60°).

    The slope of the outermost heap site per row, fitted over the upper part (30-90% of the
    height, away from the curved tail), lies within a few degrees of 60° at this small size.
    """
    L = 128
    r = simulate(SimParams(L=L, particles=3000, inject_every=8), seed=2026)
    assert r.completed
    heap = r.state.heap_mask()
    x, y = lat.site_xy(L)
    x0 = lat.source_x(L)
    rows = [j for j in range(L) if heap[j].any()]
    top = max(rows)
    assert rows == list(range(top + 1))  # no holes in height: a single heap, not two corner heaps
    cols = np.flatnonzero(heap[top])
    assert abs(x[top, cols].mean() - x0) <= 2.0  # apex under the source
    h = np.array(rows) * np.sqrt(3) / 2
    right = np.array([x[j, heap[j]].max() - x0 for j in rows])
    left = np.array([x0 - x[j, heap[j]].min() for j in rows])
    sel = (h > 0.3 * h.max()) & (h < 0.9 * h.max())
    for side in (left, right):
        row_runs = np.array([np.count_nonzero(heap[j]) for j in rows])
        assert np.all(np.diff(row_runs) <= 0)  # no row is wider than the one below
        angle = np.degrees(np.arctan(-np.polyfit(side[sel], h[sel], 1)[0]))
        assert 54.0 < angle < 62.0
