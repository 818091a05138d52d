"""Atomic file output: write to a temporary file beside the target, then rename."""

from __future__ import annotations

import contextlib
import glob
import json
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "write_text_atomic", "write_bytes_atomic", "write_json_atomic", "is_stale_temp"]

# ".<target name>.<writer pid>.<random>.tmp": the pid tells a later run whether the writer is gone
_TMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[^.]+\.tmp$")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; rename it onto *path* on success.

    A crash mid-write leaves the previous file (if any) intact, never a half-written one.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)write; its directory is created when missing.

    Yields
    ------
    pathlib.Path
        The temporary file to write (renamed onto *path* when the block exits without error,
        removed otherwise).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    for old in target.parent.glob(f".{glob.escape(target.name)}.*.tmp"):
        if is_stale_temp(old):  # left by a writer that was killed
            with contextlib.suppress(OSError):
                old.unlink()
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def is_stale_temp(path: str | os.PathLike[str]) -> bool:
    """Whether *path* is a temporary of :func:`atomic_path` whose writer process no longer runs.

    Parameters
    ----------
    path : str or os.PathLike
        A file name to test.

    Returns
    -------
    bool
        True for a left-over temporary of a dead process (safe to delete).
    """
    m = _TMP.match(Path(path).name)
    if m is None:
        return False
    pid = int(m["pid"])
    if pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False  # alive, another user's
    return False


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write *data* to *path* atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file.
    data : bytes
        The content.

    Returns
    -------
    pathlib.Path
        *path*.
    """
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 *text* to *path* atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file.
    text : str
        The content.

    Returns
    -------
    pathlib.Path
        *path*.
    """
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write *obj* as indented JSON (NaN/inf refused) atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file.
    obj : object
        JSON-serialisable data; numpy scalars and arrays and paths are converted.

    Returns
    -------
    pathlib.Path
        *path*.
    """
    return write_text_atomic(path, json.dumps(obj, indent=2, allow_nan=False, default=_jsonable) + "\n")


def _jsonable(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")
