"""Progress bars and the Dask client of the commands: the one place the CLI uses tqdm and Dask.

Each helper is a context manager that yields ``None`` when there is nothing to show or connect
to, so that a command passes its result straight on as the library's optional callback or
client. :func:`stage_bars` turns the library's ``progress(stage, done, total)`` reports
(:mod:`pileimg.progress`) into one tqdm bar per stage, with its rate and time left.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["show_progress", "progress_bar", "stage_progress", "stage_bars", "StageBars", "dask_client"]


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


#: Units of the stages' bars (others count "step").
_UNITS = {"extract": "frame", "calibrate": "step", "fit": "model", "edge-spread": "method"}


class StageBars:
    """A :data:`pileimg.progress.Progress` callback drawing one tqdm bar per stage on stderr.

    A bar appears once its stage has run for *delay* seconds (short stages draw nothing), shows
    the rate and the time left when the stage's total is known, and goes when the stage reaches
    its total. Stages reported inside another (the budget's terms inside the fit) get their own
    bar below it.

    Parameters
    ----------
    delay : float
        Seconds a stage runs before its bar is drawn.
    prefix : str
        Put before each stage's name (e.g. the input's name).
    """

    def __init__(self, *, delay: float = 2.0, prefix: str = "") -> None:
        self.delay, self.prefix = delay, prefix
        self._bars: dict[str, Any] = {}

    def __call__(self, stage: str, done: int, total: int | None) -> None:
        bar = self._bars.get(stage)
        if bar is None:
            if total is not None and done >= total:
                return  # a stage that ended before it was seen running: nothing to draw
            from tqdm import tqdm

            unit = _UNITS.get(stage.split(":", 1)[0], "step")
            bar = tqdm(total=total, desc=f"{self.prefix}{stage}", unit=unit, delay=self.delay, leave=False,
                       file=sys.stderr, dynamic_ncols=True, initial=done)
            self._bars[stage] = bar
        if total is not None and bar.total != total:
            bar.total = total
            bar.refresh()
        if done != bar.n:
            bar.update(done - bar.n)
        if total is not None and done >= total:
            self._bars.pop(stage).close()

    def close(self) -> None:
        """Close every bar still open."""
        for bar in self._bars.values():
            bar.close()
        self._bars.clear()


@contextlib.contextmanager
def stage_bars(args: argparse.Namespace, *, prefix: str = "", delay: float = 2.0) -> Iterator[StageBars | None]:
    """A :class:`StageBars` callback (``None`` with ``-q`` or off a terminal), its bars closed however the block ends.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments (``quiet``).
    prefix : str
        Put before each stage's name.
    delay : float
        Seconds a stage runs before its bar is drawn.

    Yields
    ------
    StageBars or None
    """
    if not show_progress(args):
        yield None
        return
    bars = StageBars(prefix=prefix, delay=delay)
    try:
        yield bars
    finally:
        bars.close()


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
