"""``run.log``: the log of a run (what ``-v`` shows), kept in its run directory."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = ["capture_run_log", "RUN_LOG"]

#: The log file's name in a run directory.
RUN_LOG = "run.log"

_LOGGERS = ("pileimg", "sim")


@contextmanager
def capture_run_log(directory: str | os.PathLike[str], *, level: int = logging.INFO) -> Iterator[Path]:
    """Write the ``pileimg`` and ``sim`` log records of the enclosed block to ``directory/run.log``.

    Where the command line has configured logging (its loggers do not propagate), records down
    to *level* are captured whatever ``-q``/``-v`` say, and what the terminal shows does not
    change. Elsewhere (a library user's own logging setup) the loggers' levels are left alone,
    so the file holds what those levels let through.

    Parameters
    ----------
    directory : str or os.PathLike
        The run directory (created).
    level : int
        Lowest level written (INFO: what ``-v`` shows).

    Yields
    ------
    pathlib.Path
        The log file.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    path = d / RUN_LOG
    handler = logging.FileHandler(path, mode="w", encoding="utf-8")
    handler.setLevel(level)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    saved: list[tuple[logging.Logger, int, list[tuple[logging.Handler, int]]]] = []
    for name in _LOGGERS:
        logger = logging.getLogger(name)
        before = [(h, h.level) for h in logger.handlers]
        saved.append((logger, logger.level, before))
        if not logger.propagate and logger.getEffectiveLevel() > level:
            shown = logger.getEffectiveLevel()
            for h, h_level in before:
                h.setLevel(max(h_level, shown))  # the terminal keeps its -q/-v level
            logger.setLevel(level)
        logger.addHandler(handler)
    try:
        yield path
    finally:
        for logger, old_level, before in saved:
            logger.removeHandler(handler)
            logger.setLevel(old_level)
            for h, h_level in before:
                h.setLevel(h_level)
        handler.close()
