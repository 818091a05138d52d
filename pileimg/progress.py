"""Progress reports from library code: one callback shape for every long stage.

Library functions that run for more than a few seconds take ``progress=``, a
:data:`Progress` callback, and call it as ``progress(stage, done, total)``:

* ``stage`` -- a short name of what is running (``"extract"``, ``"fit"``, ``"budget:dry"``, ...);
* ``done`` -- units finished so far in that stage (frames, refits, terms);
* ``total`` -- units the stage will take, or ``None`` when it is not known in advance.

A stage starts with ``done = 0`` and ends with ``done == total``. The library draws no bars:
the command line turns the calls into tqdm bars (``pileimg.cli._progress``), and
:func:`resolve` turns ``progress=True`` into a ``tqdm.auto`` bar for notebooks.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Progress", "report", "resolve"]

#: ``progress(stage, done, total)``; see the module's docstring.
Progress = Callable[[str, int, "int | None"], None]


def report(progress: Progress | None, stage: str, done: int, total: int | None) -> None:
    """Call *progress* when there is one (library code calls this, never the callback directly).

    Parameters
    ----------
    progress : callable or None
        The caller's :data:`Progress` callback.
    stage : str
        Name of the running stage.
    done : int
        Units finished in that stage.
    total : int or None
        Units the stage takes, None when unknown.
    """
    if progress is not None:
        progress(stage, done, total)


def resolve(progress: bool | Progress | None) -> Progress | None:
    """A callback from a ``progress=`` argument: ``True`` draws ``tqdm.auto`` bars (notebooks).

    Parameters
    ----------
    progress : bool, callable or None
        ``True``: one ``tqdm.auto`` bar per stage; ``False``/``None``: none; a callable is
        returned as it is.

    Returns
    -------
    callable or None
        A :data:`Progress` callback, or None.
    """
    if progress is None or progress is False:
        return None
    if progress is True:
        return _AutoBars()
    if not callable(progress):
        raise TypeError(f"progress must be a bool or a callable (stage, done, total), got {type(progress).__name__}")
    return progress


class _AutoBars:
    """One ``tqdm.auto`` bar per stage, closed when the stage reaches its total or another starts."""

    def __init__(self) -> None:
        self._stage: str | None = None
        self._bar: Any = None

    def __call__(self, stage: str, done: int, total: int | None) -> None:
        if stage != self._stage:
            self.close()
            from tqdm.auto import tqdm  # only here: the library draws no bars otherwise

            self._stage = stage
            self._bar = tqdm(total=total, desc=stage, leave=False)
        bar = self._bar
        if total is not None and bar.total != total:
            bar.total = total
        bar.update(done - bar.n)
        if total is not None and done >= total:
            self.close()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
        self._bar, self._stage = None, None
