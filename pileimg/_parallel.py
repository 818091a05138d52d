"""Where parallel work runs: joblib's process pool on this machine, or a Dask cluster.

Both the simulator's ensembles and batches of videos go through joblib; with
``backend="dask"`` they run on a ``dask.distributed`` cluster through joblib's
Dask backend. :func:`dask_cluster` opens (and closes) the client a command needs.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

from pileimg.errors import InputError

__all__ = ["BACKENDS", "available_cores", "available_memory", "check_memory", "parse_bytes", "cap_jobs", "die_with_parent", "loky_backend", "dask_cluster"]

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
