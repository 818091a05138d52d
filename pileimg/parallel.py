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

__all__ = ["BACKENDS", "dask_cluster"]

BACKENDS = ("sequential", "loky", "dask")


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
