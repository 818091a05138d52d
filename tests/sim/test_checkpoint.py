"""Checkpointed runs: atomic files, refusal of foreign checkpoints, bit-identical resumption."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import ConfigError, InputError
from sim.checkpoint import Checkpoint, load_checkpoint, run_resumable, save_checkpoint
from sim.lattice import SimState
from sim.params import SimParams

DRY = SimParams(L=24, particles=60, inject_every=4)
WET = SimParams(L=24, particles=60, inject_every=4, eta=0.3, p=0.7, side_walls="open")


class Interrupt(Exception):
    pass


def _same_state(a: SimState, b: SimState) -> None:
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.flags, b.flags)
    np.testing.assert_array_equal(a.counters, b.counters)
    assert a.step == b.step and a.next_injection == b.next_injection


@pytest.mark.parametrize("params", [DRY, WET], ids=["dry", "wet-open"])
def test_chunked_loop_equals_simulate(params: SimParams) -> None:
    from sim.engine import simulate

    snaps = (10, 30, 60)
    ref = simulate(params, seed=11, snapshot_at=snaps)
    out = run_resumable(params, seed=11, snapshot_at=snaps, chunk_steps=37)
    assert out.completed and ref.completed
    _same_state(out.state, ref.state)
    assert [s.n_injected for s in out.snapshots] == [s.n_injected for s in ref.snapshots] == list(snaps)
    for mine, theirs in zip(out.snapshots, ref.snapshots):
        assert mine.step == theirs.step
        np.testing.assert_array_equal(mine.cells, theirs.cells)
        np.testing.assert_array_equal(mine.flags, theirs.flags)
    # conservation in the final state
    assert out.state.n_particles() == out.state.counter("injected") - out.state.counter("removed")
    assert out.state.counter("injected") == params.particles


@settings(max_examples=6, deadline=None)
@given(every=st.integers(15, 70), stop_after=st.integers(1, 3), seed=st.integers(0, 2**64 - 1))
def test_interrupted_run_resumes_bit_identically(tmp_path_factory: pytest.TempPathFactory, every: int, stop_after: int, seed: int) -> None:
    path = tmp_path_factory.mktemp("ckpt") / "c.npz"  # runs take ~250 steps: the stop comes before the end
    snaps = (5, 25, 50)
    full = run_resumable(WET, seed=seed, snapshot_at=snaps)
    seen = []

    def boom(state: SimState) -> None:
        seen.append(state.step)
        if len(seen) == stop_after:
            raise Interrupt

    with pytest.raises(Interrupt):
        run_resumable(WET, seed=seed, snapshot_at=snaps, checkpoint_path=path, checkpoint_every=every, on_checkpoint=boom)
    assert load_checkpoint(path).state.step == seen[-1] == stop_after * every
    resumed = run_resumable(WET, seed=seed, snapshot_at=snaps, checkpoint_path=path, checkpoint_every=every, resume=True)
    assert resumed.resumed_from_step == stop_after * every
    _same_state(resumed.state, full.state)
    assert [(s.n_injected, s.step) for s in resumed.snapshots] == [(s.n_injected, s.step) for s in full.snapshots]
    for a, b in zip(resumed.snapshots, full.snapshots):
        np.testing.assert_array_equal(a.cells, b.cells)
        np.testing.assert_array_equal(a.flags, b.flags)
    # the final checkpoint holds the finished state: resuming again changes nothing
    again = run_resumable(WET, seed=seed, snapshot_at=snaps, checkpoint_path=path, checkpoint_every=every, resume=True)
    _same_state(again.state, full.state)
    assert not list(path.parent.glob("*.tmp"))


def test_checkpoint_round_trip(tmp_path) -> None:
    st_ = SimState.new(16)
    st_.cells[3, 4] = 64 | 1
    st_.flags[3, 4] = 3
    st_.step, st_.next_injection = 123, 128
    st_.counters[:] = np.arange(st_.counters.size)
    snap_cells = np.full((16, 16), 2, np.uint8)
    from sim.lattice import Snapshot

    ck = Checkpoint(st_, SimParams(L=16, particles=10), 2**64 - 5, "dense", (4, 8), [Snapshot(4, 20, snap_cells, snap_cells)])
    back = load_checkpoint(save_checkpoint(tmp_path / "c.npz", ck))
    _same_state(back.state, st_)
    assert back.params == ck.params and back.seed == 2**64 - 5 and back.kernel == "dense"
    assert back.snapshot_at == (4, 8)
    assert back.snapshots[0].n_injected == 4 and back.snapshots[0].step == 20
    np.testing.assert_array_equal(back.snapshots[0].cells, snap_cells)


def test_resume_refuses_a_foreign_checkpoint(tmp_path) -> None:
    path = tmp_path / "c.npz"
    run_resumable(DRY, seed=1, checkpoint_path=path, checkpoint_every=50)
    with pytest.raises(ConfigError, match="p = 0.5"):
        run_resumable(SimParams(L=24, particles=60, inject_every=4, p=0.6), seed=1, checkpoint_path=path, resume=True)
    with pytest.raises(ConfigError, match="seed"):
        run_resumable(DRY, seed=2, checkpoint_path=path, resume=True)
    with pytest.raises(ConfigError, match="snapshots"):
        run_resumable(DRY, seed=1, snapshot_at=(3,), checkpoint_path=path, resume=True)


def test_bad_files_and_options(tmp_path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="not a readable checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(InputError, match=r"no such file \(expected a checkpoint\)"):
        load_checkpoint(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(InputError, match="not a pileimg simulator checkpoint"):
        load_checkpoint(tmp_path / "other.npz")
    with pytest.raises(InputError, match="checkpoint_path"):
        run_resumable(DRY, seed=1, checkpoint_every=10)
    with pytest.raises(InputError, match="positive"):
        run_resumable(DRY, seed=1, checkpoint_every=0, checkpoint_path=tmp_path / "x.npz")
    with pytest.raises(InputError, match="snapshot"):
        run_resumable(DRY, seed=1, snapshot_at=(61,))


@settings(max_examples=8, deadline=None)
@given(
    p=st.floats(0.0, 1.0),
    g=st.floats(0.05, 1.0),
    eta=st.floats(0.0, 1.0),
    s=st.floats(0.0, 1.0),
    walls=st.sampled_from(["reflect", "open"]),
    chunk=st.integers(1, 200),
    seed=st.integers(0, 2**64 - 1),
)
def test_any_chunking_equals_simulate_and_conserves(p: float, g: float, eta: float, s: float, walls: str, chunk: int, seed: int) -> None:
    from sim.engine import simulate

    params = SimParams(L=16, particles=30, inject_every=3, p=p, g=g, eta=eta, s=s, side_walls=walls, max_steps=3000)
    ref = simulate(params, seed=seed, snapshot_at=(7, 20))
    out = run_resumable(params, seed=seed, snapshot_at=(7, 20), chunk_steps=chunk)
    _same_state(out.state, ref.state)
    assert out.completed == ref.completed
    assert [(a.n_injected, a.step) for a in out.snapshots] == [(b.n_injected, b.step) for b in ref.snapshots]
    st_ = out.state
    assert st_.n_particles() == st_.counter("injected") - st_.counter("removed")


@pytest.mark.parametrize("keep", [0.5, 0.9, 0.0])
def test_truncated_checkpoint_names_the_file_and_a_way_out(tmp_path, keep: float) -> None:
    params = SimParams(L=16, particles=20, inject_every=4)
    path = tmp_path / "ck.npz"
    save_checkpoint(path, Checkpoint(SimState.new(16), params, 1, "fast", ()))
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    with pytest.raises(InputError, match=r"ck\.npz.*without --resume"):
        load_checkpoint(path)

