"""Progress bars and the Dask client of the commands: the one place the CLI uses tqdm and Dask.

Each helper is a context manager that yields ``None`` when there is nothing to show or connect
to, so that a command passes its result straight on as the library's optional callback or
client.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["show_progress", "progress_bar", "stage_progress", "dask_client"]


def show_progress(args: argparse.Namespace) -> bool:
    """Whether progress bars are wanted (not with ``-q``, and only on a terminal).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments (``quiet``).

    Returns
    -------
    bool
        True when bars are to be drawn.
    """
    return not getattr(args, "quiet", False) and sys.stderr.isatty()


@contextlib.contextmanager
def progress_bar(args: argparse.Namespace, **options: Any) -> Iterator[Any | None]:
    """A tqdm bar on stderr (``None`` with ``-q`` or off a terminal), closed however the block ends.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments (``quiet``).
    **options
        Passed to :class:`tqdm.tqdm` (``total``, ``desc``, ``unit``, ``leave``).

    Yields
    ------
    tqdm or None
    """
    if not show_progress(args):
        yield None
        return
    from tqdm import tqdm

    bar = tqdm(file=sys.stderr, **options)
    try:
        yield bar
    finally:
        bar.close()


@contextlib.contextmanager
def stage_progress(args: argparse.Namespace, names: Sequence[str], desc: str) -> Iterator[Callable[[str], None] | None]:
    """A bar over named stages; yields the ``on_stage(name)`` callback that advances it, or ``None``.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments (``quiet``).
    names : sequence of str
        The stages, in the order they run (their count is the bar's total).
    desc : str
        The bar's label.

    Yields
    ------
    callable or None
        ``on_stage(name)``: advances the bar past the stage *name*; None without a bar.
    """
    with progress_bar(args, total=len(names), desc=desc, unit="stage", leave=False) as bar:
        if bar is None:
            yield None
            return
        started: list[str] = []

        def on_stage(name: str) -> None:
            if started:
                bar.update(1)  # the previous stage is done
            started.append(name)
            bar.set_postfix_str(name)

        yield on_stage


@contextlib.contextmanager
def dask_client(backend: str, scheduler: str | None, *, n_workers: int) -> Iterator[Any | None]:
    """The Dask client of ``--backend dask`` (``None`` for any other backend), closed on exit.

    Parameters
    ----------
    backend : str
        The chosen backend; only ``"dask"`` connects.
    scheduler : str or None
        ``--dask-scheduler`` address; ``None`` starts a local cluster.
    n_workers : int
        Workers of a local cluster.

    Yields
    ------
    dask.distributed.Client or None
        The client (closed, with a local cluster, when the block ends); None for other backends.
    """
    if backend != "dask":
        yield None
        return
    from pileimg._parallel import dask_cluster

    with dask_cluster(scheduler, n_workers=n_workers) as client:
        yield client
