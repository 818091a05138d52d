"""What C libraries print on the process's stderr (FFmpeg inside OpenCV: ``[mjpeg @ 0x...] overread 8``), sent through logging.

FFmpeg and OpenCV write to file descriptor 2 directly, past Python's ``sys.stderr``. Around each
call into them, :class:`NativeStderr` points descriptor 2 at a temporary file and afterwards logs
each line it caught, so the command line shows them only with ``-v`` and the library stays quiet.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from typing import IO

__all__ = ["NativeStderr"]


class NativeStderr:
    """A re-usable context manager that logs what native code writes to descriptor 2 meanwhile.

    Parameters
    ----------
    logger : logging.Logger
        Where the lines go.
    what : str
        Prefix of each logged line (e.g. the video's path).
    level : int
        Logging level of the lines (default INFO: shown with ``-v``).
    """

    def __init__(self, logger: logging.Logger, what: str, *, level: int = logging.INFO) -> None:
        self.logger, self.what, self.level = logger, what, level
        self._tmp: IO[bytes] | None = None
        self._saved: int | None = None

    def __enter__(self) -> NativeStderr:
        try:
            sys.stderr.flush()
        except (AttributeError, ValueError, OSError):
            pass
        try:
            if self._tmp is None:
                self._tmp = tempfile.TemporaryFile()
            self._saved = os.dup(2)
            os.dup2(self._tmp.fileno(), 2)
        except OSError:  # no descriptor 2 (a daemon): nothing to redirect
            self._saved = None
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is None or self._tmp is None:
            return
        os.dup2(self._saved, 2)
        os.close(self._saved)
        self._saved = None
        tmp = self._tmp
        if tmp.tell() == 0:
            return
        tmp.seek(0)
        data = tmp.read()
        tmp.seek(0)
        tmp.truncate()
        for line in data.decode("utf-8", "replace").splitlines():
            if line.strip():
                self.logger.log(self.level, "%s: %s", self.what, line.strip())

    def close(self) -> None:
        """Release the temporary file."""
        if self._tmp is not None:
            self._tmp.close()
            self._tmp = None
