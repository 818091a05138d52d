"""pileimg._parallel.map_arrays_ordered: arrays through shared memory to worker processes, results in order."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from pileimg._parallel import map_arrays_ordered, resolve_workers, stop_workers
from pileimg.errors import InputError


def _sums(arrays: list[np.ndarray], metas: list[int], scale: float) -> list[tuple[int, float, int]]:
    """A worker function: each array's sum times *scale*, with its meta and the worker's pid."""
    return [(m, float(a.sum()) * scale, os.getpid()) for a, m in zip(arrays, metas)]


def _fails_on(arrays: list[np.ndarray], metas: list[int], bad: int) -> list[int]:
    if bad in metas:
        raise InputError(f"item {bad} is bad")
    return list(metas)


def _shm_blocks() -> set[str]:
    d = Path("/dev/shm")
    return {p.name for p in d.iterdir() if p.name.startswith("psm_")} if d.is_dir() else set()  # SharedMemory's names


@pytest.mark.parametrize("chunk,in_flight", [(1, 1), (3, None), (7, 2), (50, None)])
def test_results_come_in_input_order_with_their_pixels(chunk: int, in_flight: int | None) -> None:
    rng = np.random.default_rng(0)
    # arrays of several shapes, none larger than the first (a field of an odd-height frame is smaller)
    arrays = [rng.integers(0, 255, (9, 8) if k % 3 else (8, 8), dtype=np.uint8) for k in range(23)]
    arrays[0] = rng.integers(0, 255, (9, 8), dtype=np.uint8)
    before = _shm_blocks()
    got = list(map_arrays_ordered(_sums, ((a, k) for k, a in enumerate(arrays)), workers=2, chunk=chunk,
                                  args=(0.5,), in_flight=in_flight))
    assert [m for m, _, _ in got] == list(range(23))
    for (m, img, (m2, total, _)), a in zip(got, arrays):
        assert m == m2 and total == float(a.sum()) * 0.5
        np.testing.assert_array_equal(img, a)  # a copy, out of the shared block
    assert len({pid for *_, (_, _, pid) in got}) >= 1 and all(pid != os.getpid() for *_, (_, _, pid) in got)
    assert _shm_blocks() <= before  # the block is gone


def test_an_error_in_a_worker_is_raised_in_order_and_the_block_released() -> None:
    before = _shm_blocks()
    seen = []
    with pytest.raises(InputError, match="item 9 is bad"):
        for _meta, _, res in map_arrays_ordered(_fails_on, ((np.zeros(4), k) for k in range(20)), workers=2,
                                               chunk=2, args=(9,)):
            seen.append(res)
    assert seen == list(range(8))  # every result before the failing chunk came
    assert _shm_blocks() <= before


def test_a_consumer_that_stops_early_releases_the_block() -> None:
    before = _shm_blocks()
    gen = map_arrays_ordered(_sums, ((np.ones(10), k) for k in range(100)), workers=2, chunk=4, args=(1.0,))
    assert next(gen)[0] == 0
    gen.close()
    assert _shm_blocks() <= before


def test_larger_arrays_than_the_first_are_refused() -> None:
    items = [(np.zeros(4), 0), (np.zeros(5), 1)]
    with pytest.raises(InputError, match="larger than the first"):
        list(map_arrays_ordered(_sums, items, workers=2, chunk=1, args=(1.0,)))


def test_nothing_to_do_and_bad_arguments() -> None:
    assert list(map_arrays_ordered(_sums, [], workers=2, args=(1.0,))) == []
    with pytest.raises(InputError, match="chunk >= 1"):
        list(map_arrays_ordered(_sums, [(np.zeros(1), 0)], workers=2, chunk=0, args=(1.0,)))


def test_resolve_workers() -> None:
    assert resolve_workers(1, 10_000) == 1
    assert resolve_workers(None, 100) == 1  # too short to be worth starting processes
    assert resolve_workers(None, 10_000) >= 1 and resolve_workers(None, None) >= 1
    assert resolve_workers(8, 3) == 3  # no more workers than frames
    assert resolve_workers(3, None) == 3


def _slow_sums(arrays: list[np.ndarray], metas: list[int], scale: float) -> list[tuple[int, float, int]]:
    import time

    time.sleep(0.02)  # slow enough that the caller finds the worker busy
    return _sums(arrays, metas, scale)


def test_the_caller_works_on_chunks_while_the_workers_are_busy() -> None:
    arrays = [np.full((4, 4), k, dtype=np.uint8) for k in range(40)]
    got = list(map_arrays_ordered(_slow_sums, ((a, k) for k, a in enumerate(arrays)), workers=1, chunk=2,
                                  args=(1.0,), local=True))
    assert [m for m, _, _ in got] == list(range(40))
    assert all(r[1] == 16.0 * k for k, (_, _, r) in enumerate(got))
    pids = {r[2] for _, _, r in got}
    assert os.getpid() in pids and len(pids) == 2  # this process and the worker both took chunks
    for (_, img, _), a in zip(got, arrays):
        np.testing.assert_array_equal(img, a)


def _slow_fails_on(arrays: list[np.ndarray], metas: list[int], bad: int) -> list[int]:
    import time

    time.sleep(0.02)
    return _fails_on(arrays, metas, bad)


def test_an_error_in_this_process_comes_in_its_turn_too() -> None:
    seen = []
    with pytest.raises(InputError, match="item 13 is bad"):
        for _, _, res in map_arrays_ordered(_slow_fails_on, ((np.zeros(2), k) for k in range(30)), workers=1, chunk=1,
                                            args=(13,), local=True):
            seen.append(res)
    assert seen == list(range(13))


def test_stop_workers_ends_the_processes_and_a_later_call_starts_new_ones() -> None:
    items = [(np.full(4, k, dtype=float), k) for k in range(6)]
    first = {pid for *_, (_, _, pid) in map_arrays_ordered(_sums, items, workers=1, chunk=1, args=(1.0,))}
    (pid,) = first
    os.kill(pid, 0)  # alive
    stop_workers()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # gone (and reaped) now, not at interpreter exit
    stop_workers()  # nothing left to stop: no error
    again = list(map_arrays_ordered(_sums, items, workers=1, chunk=1, args=(2.0,)))
    assert [total for *_, (_, total, _) in again] == [2.0 * 4 * k for k in range(6)]
    assert {p for *_, (_, _, p) in again}.isdisjoint(first)
    stop_workers()
