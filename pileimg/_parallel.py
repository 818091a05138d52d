"""Where parallel work runs: joblib's process pool on this machine, or a Dask cluster.

Both the simulator's ensembles and batches of videos go through joblib; with
``backend="dask"`` they run on a ``dask.distributed`` cluster through joblib's
Dask backend. :func:`dask_cluster` opens (and closes) the client a command needs.

The frames of one video go through :func:`map_arrays_ordered`: the parent process reads
them one at a time and copies each into a slot of one shared-memory block, and worker
processes compute on chunks of slots in place; the results come back in input order.
Pickling the frames instead would cost about as much as decoding them. The workers are
loky's (they exit with this process and do not re-run ``__main__``), started ahead of the
work (:func:`start_workers`), since each spends seconds importing OpenCV and SciPy.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import pickle
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from pileimg.errors import InputError

log = logging.getLogger(__name__)

__all__ = ["BACKENDS", "available_cores", "available_memory", "check_memory", "parse_bytes", "cap_jobs", "die_with_parent",
           "loky_backend", "dask_cluster", "map_arrays_ordered", "resolve_workers", "start_workers",
           "stop_workers",
           "shared_memory_available", "WORKER_BYTES"]

#: Parallel back-ends of batches and ensembles.
BACKENDS = ("sequential", "loky", "dask")


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells it).

    Returns
    -------
    int
        At least 1.
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (``MemAvailable``, and the cgroup limit), or None.

    Returns
    -------
    int or None
        Bytes, or None where the OS does not tell.
    """
    avail: list[int] = []
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    avail.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        with open("/sys/fs/cgroup/memory.max", encoding="ascii") as fh:
            limit = fh.read().strip()
        with open("/sys/fs/cgroup/memory.current", encoding="ascii") as fh:
            used = int(fh.read().strip())
        if limit != "max":
            avail.append(int(limit) - used)
    except (OSError, ValueError):
        pass
    return max(0, min(avail)) if avail else None


_UNITS = {"": 1, "b": 1, "k": 1024, "kb": 1024, "m": 1024**2, "mb": 1024**2, "g": 1024**3, "gb": 1024**3,
          "t": 1024**4, "tb": 1024**4}


def parse_bytes(text: str) -> int:
    """``"8G"``, ``"500M"``, ``"123456"`` -> bytes (binary units).

    Parameters
    ----------
    text : str
        A number with an optional unit ``K``, ``M``, ``G``, ``T`` (``B``, ``iB`` suffixes allowed).

    Returns
    -------
    int
        Bytes (``1K = 1024``).

    Raises
    ------
    InputError
        Not a positive size.
    """
    t = str(text).strip().lower().replace(" ", "").removesuffix("ib").removesuffix("i")
    num = t.rstrip("kmgtb")
    unit = t[len(num):]
    try:
        value = float(num)
    except ValueError:
        raise InputError(f"expected a memory size such as 8G or 500M, got {text!r}") from None
    if unit not in _UNITS or not value > 0 or value != value:
        raise InputError(f"expected a memory size such as 8G or 500M, got {text!r}")
    return int(value * _UNITS[unit])


def _human(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if n < 1024 or unit == "TiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.1f} TiB"


def check_memory(need: int, *, what: str, limit: int | None = None, option: str = "--max-memory") -> None:
    """Refuse work that needs more memory than is available (or than *limit*), before allocating it.

    Parameters
    ----------
    need : int
        Estimated bytes the work needs.
    what : str
        The work, named in the message.
    limit : int, optional
        A user-given ceiling (bytes) that replaces the available memory.
    option : str
        The command-line option named in the message.

    Raises
    ------
    InputError
        ``<what> needs about X, but only Y is available``.
    """
    avail = available_memory()
    if limit is not None and need > limit:
        raise InputError(f"{what} needs about {_human(need)} of memory, more than {option} {_human(limit)}")
    if avail is not None and need > avail and limit is None:
        raise InputError(f"{what} needs about {_human(need)} of memory, but only {_human(avail)} is available; "
                         f"make it smaller (or set {option} if you know better)")


def cap_jobs(jobs: int, tasks: int, *, cores: int | None = None) -> tuple[int, str]:
    """Worker processes worth starting: ``min(jobs, tasks, cores)`` (``jobs = -1``: all cores).

    Parameters
    ----------
    jobs : int
        Workers asked for (``-1``: one per core).
    tasks : int
        Independent tasks to run.
    cores : int, optional
        Cores to count with (default :func:`available_cores`).

    Returns
    -------
    n : int
        At least 1.
    note : str
        Why *jobs* was lowered ("" when it was not).
    """
    cores = available_cores() if cores is None else max(1, int(cores))
    want = cores if jobs < 0 else max(1, int(jobs))
    n = max(1, min(want, max(1, int(tasks)), cores))
    if n >= want or jobs < 0:
        return n, ""
    why = []
    if n == tasks:
        why.append(f"{tasks} task(s)")
    if n == cores:
        why.append(f"{cores} core(s)")
    return n, f"capped to {n} worker(s) ({' and '.join(why)})"


def die_with_parent() -> None:
    """Make this (worker) process exit when its parent dies, even by kill -9 (Linux; elsewhere nothing).

    Used as the initializer of joblib's loky workers (:func:`loky_backend`), so that a killed
    command leaves no workers running and writing.
    """
    import ctypes
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    parent = os.getppid()
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the parent died before the prctl took effect
        os._exit(1)


def loky_backend() -> Any:
    """joblib's loky backend whose workers exit with their parent (:func:`die_with_parent`).

    Returns
    -------
    joblib.parallel.LokyBackend
        For ``joblib.parallel_backend`` or ``Parallel(backend=...)``.
    """
    from joblib.parallel import LokyBackend

    return LokyBackend(initializer=die_with_parent)


@contextlib.contextmanager
def dask_cluster(address: str | None = None, *, n_workers: int = -1) -> Iterator[Any]:
    """A ``dask.distributed.Client``: connected to *address*, or on a local cluster of worker processes.

    Parameters
    ----------
    address : str, optional
        Scheduler address (``tcp://host:8786``). Without it a ``LocalCluster`` is started and
        shut down on exit.
    n_workers : int
        Local workers (``-1``: one per core).

    Yields
    ------
    distributed.Client
        The connected client; closed (with the local cluster) on exit.

    Raises
    ------
    InputError
        dask.distributed is not installed, or the scheduler cannot be reached.
    """
    try:
        from distributed import Client, LocalCluster
    except ImportError as exc:
        raise InputError("the dask backend needs dask.distributed (pip install 'pileimg[dask]')") from exc
    if address:
        try:
            client = Client(address, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise InputError(f"dask scheduler {address}: cannot connect ({type(exc).__name__})") from exc
        try:
            yield client
        finally:
            client.close()
        return
    n = (os.cpu_count() or 1) if n_workers < 1 else n_workers
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        cluster.close()


_SHM_OK: list[bool] = []


def shared_memory_available() -> bool:
    """Whether this system lets a process create shared memory (``/dev/shm``); checked once.

    Returns
    -------
    bool
        False where creating a block fails (a container without ``/dev/shm``, say).
    """
    if not _SHM_OK:
        try:
            block = shared_memory.SharedMemory(create=True, size=64)
        except OSError:
            _SHM_OK.append(False)
        else:
            block.close()
            block.unlink()
            _SHM_OK.append(True)
    return _SHM_OK[0]


#: Memory a worker process of the extraction takes (its libraries and its frames; PSS measured
#: 190 MB by ``benchmarks/video_scaling.py``): no more workers than the available memory holds.
WORKER_BYTES = 400 * 2**20


def resolve_workers(workers: int | None, n_items: int | None, *, min_items: int = 150) -> int:
    """Processes for one input's frames: one per core for a long input, one for a short one.

    Parameters
    ----------
    workers : int or None
        Asked for: ``None`` (or ``-1``) chooses, ``1`` is sequential (in this process).
    n_items : int or None
        Frames (fields) to process; None when unknown (then a long input is assumed).
    min_items : int
        Below this many frames the choice is sequential: starting workers (a second or two of
        imports each) costs about what they save.

    Returns
    -------
    int
        At least 1 (1: run in this process). A choice is capped by the available memory
        (:data:`WORKER_BYTES` a process).
    """
    if workers is not None and workers >= 1:
        n = int(min(workers, max(1, n_items))) if n_items is not None else int(workers)
    elif n_items is not None and n_items < min_items:
        return 1
    else:
        n = available_cores()
        avail = available_memory()
        if avail is not None:
            n = max(1, min(n, avail // WORKER_BYTES))
    if n > 1 and not shared_memory_available():
        log.warning("no shared memory on this system (/dev/shm): frames are extracted in one process")
        return 1
    return n


@dataclass(frozen=True)
class _Slot:
    """Where one array lies in the shared block: byte offset, shape and dtype."""

    offset: int
    shape: tuple[int, ...]
    dtype: str


# the worker's view of the latest shared block: (name, SharedMemory, the arguments stored in it)
_ATTACHED: dict[str, Any] = {}


def _attach(name: str, args_size: int) -> tuple[shared_memory.SharedMemory, tuple[Any, ...]]:
    """The shared block *name* in a worker (the previous one closed) and the arguments stored at its start."""
    if _ATTACHED.get("name") == name:
        return _ATTACHED["shm"], _ATTACHED["args"]
    old = _ATTACHED.pop("shm", None)
    if old is not None:
        old.close()
    try:
        shm = shared_memory.SharedMemory(name=name, track=False)  # type: ignore[call-arg]  # Python >= 3.13
    except TypeError:
        # Python < 3.13 registers the block again, with the resource tracker the workers share with
        # their parent: a second registration of the parent's, which its unlink ends.
        shm = shared_memory.SharedMemory(name=name)
    buf = shm.buf
    assert buf is not None
    args = pickle.loads(buf[:args_size])
    _ATTACHED.update(name=name, shm=shm, args=args)
    return shm, args


def _run_chunk(fn: Callable[..., list[Any]], name: str, args_size: int, slots: Sequence[_Slot],
               metas: Sequence[Any]) -> list[Any]:
    """In a worker: ``fn(arrays, metas, *args)`` on views of the chunk's slots (no copies)."""
    shm, args = _attach(name, args_size)
    arrays = [np.ndarray(s.shape, dtype=np.dtype(s.dtype), buffer=shm.buf, offset=s.offset) for s in slots]
    try:
        return fn(arrays, list(metas), *args)
    finally:
        del arrays  # the block may be closed only when no view of it remains


# the pool of map_arrays_ordered, kept for the next call (its own: joblib's Parallel owns loky's
# reusable executor and expects its own settings on it)
_POOL: dict[str, Any] = {}


def _executor(workers: int, preload: Sequence[str] = ()) -> Any:
    """A loky process pool of *workers* processes, each having imported *preload* (reused between calls).

    loky, not ``multiprocessing``: its workers do not run the caller's ``__main__`` again (a
    script without an ``if __name__ == "__main__"`` guard works), and they exit with this
    process (:func:`die_with_parent`). Idle workers stay 5 minutes.
    """
    from joblib.externals.loky import ProcessPoolExecutor

    key = (int(workers), tuple(preload))
    pool = _POOL.get("pool")
    if pool is not None and _POOL.get("key") == key and getattr(getattr(pool, "_flags", None), "broken", None) is None \
            and not getattr(getattr(pool, "_flags", None), "shutdown", False):
        return pool
    if pool is not None:
        pool.shutdown(wait=False)
    pool = ProcessPoolExecutor(max_workers=workers, timeout=300, initializer=_init_worker,
                               initargs=(tuple(preload),))
    _POOL.update(pool=pool, key=key)
    return pool


def _init_worker(preload: tuple[str, ...]) -> None:
    import importlib
    import sys

    die_with_parent()
    for name in preload:
        importlib.import_module(name)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:  # the workers take the cores: OpenCV's own thread pool would only compete
        cv2.setNumThreads(1)


def _ready() -> int:
    return os.getpid()


def start_workers(workers: int, preload: Sequence[str] = ()) -> None:
    """Start the worker processes of :func:`map_arrays_ordered` ahead of the work (returns at once).

    Their start (each importing *preload*: seconds for OpenCV and SciPy) then overlaps what this
    process does meanwhile.

    Parameters
    ----------
    workers : int
        Worker processes.
    preload : sequence of str
        Modules the workers import as they start (those of the function they will run).
    """
    if workers >= 1:
        pool = _executor(workers, preload)
        for _ in range(workers):
            pool.submit(_ready)


def stop_workers() -> None:
    """End the worker processes of :func:`map_arrays_ordered` now (a later call starts new ones).

    For a command that is done with them: idle workers would otherwise be joined at interpreter
    exit, each first tearing down its own imports (about half a second).
    """
    pool = _POOL.pop("pool", None)
    _POOL.pop("key", None)
    if pool is not None:
        pool.shutdown(wait=True, kill_workers=True)


@dataclass
class _Chunk:
    """A chunk in flight: its future, slots (or, computed here, its own arrays) and metas."""

    future: Any
    ids: list[int]
    slots: list[_Slot]
    metas: list[Any]
    arrays: list[np.ndarray] | None = None


def map_arrays_ordered(
    fn: Callable[..., list[Any]],
    items: Iterable[tuple[np.ndarray, Any]],
    *,
    workers: int,
    chunk: int = 4,
    args: tuple[Any, ...] = (),
    in_flight: int | None = None,
    preload: Sequence[str] = (),
    copy_back: bool = True,
    local: bool = False,
) -> Iterator[tuple[Any, np.ndarray | None, Any]]:
    """``fn`` over chunks of arrays in worker processes, through shared memory; results in input order.

    Parameters
    ----------
    fn : callable
        ``fn(arrays, metas, *args) -> list`` with one result per array; a module-level function
        (workers import it by name). It gets read-only views of the shared block: it must not
        keep them beyond its return nor put them into its results.
    items : iterable of (ndarray, meta)
        The arrays (any shape and dtype; none larger than the first) and what goes with each
        (picklable). Consumed lazily: at most ``in_flight`` chunks are held.
    workers : int
        Worker processes (joblib's loky executor, reused between calls; they exit with this process).
    chunk : int
        Arrays per task.
    args : tuple
        Further arguments of *fn*, pickled once into the shared block (not once per task).
    in_flight : int, optional
        Chunks at the workers and not yet collected (default ``2 * workers + 1``): bounds the
        shared block; with *local*, chunks computed here wait for their turn too (as many again
        at most).
    preload : sequence of str
        Modules the workers import as they start (:func:`start_workers`).
    copy_back : bool
        Yield each item's array (else None: saves a copy per item).
    local : bool
        This process computes a chunk itself whenever the workers have ``in_flight`` chunks
        queued (rather than wait for them): with ``workers = cores - 1`` no core idles.

    Yields
    ------
    (meta, array, result)
        In the order of *items*; *array* is a copy of the item's array out of the shared block,
        or the item's own array where this process computed it (None without *copy_back*).

    Notes
    -----
    The memory held is ``in_flight * chunk`` slots of the first array's size, whatever the
    number of items. An exception in *fn* is raised here, from the chunk's turn in the order.
    """
    from concurrent.futures import Future

    if chunk < 1 or workers < 1:
        raise InputError(f"map_arrays_ordered: need chunk >= 1 and workers >= 1, got {chunk}, {workers}")
    window = in_flight if in_flight is not None else 2 * workers + 1
    it = iter(items)
    first = next(it, None)
    if first is None:
        return
    slot_bytes = max(1, first[0].nbytes)
    n_slots = window * chunk
    blob = pickle.dumps(args, protocol=pickle.HIGHEST_PROTOCOL)
    head = -(-len(blob) // 64) * 64  # slots aligned to 64 bytes
    shm = shared_memory.SharedMemory(create=True, size=head + n_slots * slot_bytes)
    executor = _executor(workers, preload)
    pending: deque[_Chunk] = deque()
    free = list(range(n_slots - 1, -1, -1))
    try:
        buf = shm.buf
        assert buf is not None
        buf[: len(blob)] = blob

        def collect() -> Iterator[tuple[Any, np.ndarray | None, Any]]:
            c = pending.popleft()
            results = c.future.result()
            if c.arrays is not None:  # computed here
                for a, meta, res in zip(c.arrays, c.metas, results):
                    yield meta, (a if copy_back else None), res
                return
            for s, meta, res in zip(c.slots, c.metas, results):
                if not copy_back:
                    yield meta, None, res
                    continue
                view = np.ndarray(s.shape, dtype=np.dtype(s.dtype), buffer=shm.buf, offset=s.offset)
                pixels = view.copy()
                del view
                yield meta, pixels, res
            free.extend(c.ids)

        def run_here(batch: list[tuple[np.ndarray, Any]]) -> None:
            arrays = [np.ascontiguousarray(a) for a, _ in batch]
            metas = [m for _, m in batch]
            done: Future[list[Any]] = Future()
            try:
                done.set_result(fn(arrays, list(metas), *args))
            except Exception as exc:  # raised in its turn, as a worker's would be
                done.set_exception(exc)
            pending.append(_Chunk(done, [], [], metas, arrays))

        def at_workers() -> int:  # chunks sent to the workers and not yet done
            return sum(1 for c in pending if c.arrays is None and not c.future.done())

        def submit(batch: list[tuple[np.ndarray, Any]]) -> Iterator[tuple[Any, np.ndarray | None, Any]]:
            busy = len(free) < len(batch) or at_workers() >= window
            if local and busy and len(pending) < 2 * window:
                run_here(batch)  # rather than wait; the workers still have chunks queued
            else:
                while len(free) < len(batch) or at_workers() >= window or len(pending) >= 2 * window:
                    yield from collect()
                ids, slots, metas = [], [], []
                for arr, meta in batch:
                    a = np.ascontiguousarray(arr)
                    if a.nbytes > slot_bytes:
                        raise InputError(f"map_arrays_ordered: array of {a.nbytes} bytes is larger than the "
                                         f"first ({slot_bytes} bytes)")
                    k = free.pop()
                    off = head + k * slot_bytes
                    view = np.ndarray(a.shape, dtype=a.dtype, buffer=shm.buf, offset=off)
                    view[...] = a
                    del view
                    ids.append(k)
                    slots.append(_Slot(off, a.shape, a.dtype.str))
                    metas.append(meta)
                future = executor.submit(_run_chunk, fn, shm.name, len(blob), slots, metas)
                pending.append(_Chunk(future, ids, slots, metas))
            while pending and pending[0].future.done():  # stream what is ready
                yield from collect()

        batch: list[tuple[np.ndarray, Any]] = []
        for item in itertools.chain([first], it):
            batch.append(item)
            if len(batch) == chunk:
                yield from submit(batch)
                batch = []
        if batch:
            yield from submit(batch)
        while pending:
            yield from collect()
    finally:
        for c in pending:
            c.future.cancel()
        for c in pending:  # let running chunks finish reading before the block goes
            with contextlib.suppress(Exception):
                c.future.result()
        pending.clear()
        shm.close()
        with contextlib.suppress(FileNotFoundError):
            shm.unlink()
