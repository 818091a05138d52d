"""Atomic file output: write to a temporary file beside the target, flush it to disk, then rename.

The one implementation of atomic writes in :mod:`pileimg` (every writer goes through
:func:`atomic_path`). The temporary file is ``fsync``-ed before the rename and the directory
after it, so that after a power cut the target is the old file or the complete new one, never
a renamed but empty one (the rename alone orders nothing on disk).
"""

from __future__ import annotations

import contextlib
import errno
import glob
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

__all__ = ["atomic_path", "write_text_atomic", "write_bytes_atomic", "write_json_atomic", "is_stale_temp", "jsonable", "move_file"]

# ".<target name>.<writer pid>.<random>.tmp[<suffix>]": the pid tells a later run whether the writer is gone
_TMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[^.]+\.tmp(\.[^.]+)?$")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, keep_suffix: bool = False) -> Iterator[Path]:
    """Yield a temporary path in the target's directory; flush it to disk and rename it onto *path* on success.

    A crash mid-write, or a power cut, leaves the previous file (if any) intact, never a
    half-written or empty one.

    Parameters
    ----------
    path : str or os.PathLike
        The file to (re)write; its directory is created when missing.
    keep_suffix : bool
        End the temporary's name with the target's suffix too (``.tmp.avi``), for writers
        that choose the format by the file name (FFmpeg).

    Yields
    ------
    pathlib.Path
        The temporary file to write (renamed onto *path* when the block exits without error,
        removed otherwise).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    for old in target.parent.glob(f".{glob.escape(target.name)}.*.tmp*"):
        if is_stale_temp(old):  # left by a writer that was killed
            with contextlib.suppress(OSError):
                old.unlink()
    suffix = ".tmp" + (target.suffix if keep_suffix else "")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.{os.getpid()}.", suffix=suffix, dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def move_file(source: str | os.PathLike[str], path: str | os.PathLike[str]) -> Path:
    """Move a finished file onto *path* (same file system): flushed to disk first, then renamed.

    For a file written elsewhere in one go or by appending (a checkpointed table); a power cut
    leaves either the old *path* or the whole new file.

    Parameters
    ----------
    source : str or os.PathLike
        The finished file.
    path : str or os.PathLike
        Where it goes (replaced if it exists).

    Returns
    -------
    pathlib.Path
        *path*.
    """
    src, target = Path(source), Path(path)
    _fsync(src)
    os.replace(src, target)
    _fsync_dir(target.parent)
    return target


def _fsync(path: Path) -> None:
    """Flush a closed file's data to disk (the writer may have used any library to write it)."""
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(directory: Path) -> None:
    """Flush a directory's entries (the rename) to disk, where the system allows it (POSIX)."""
    if os.name == "nt":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError as exc:  # some file systems do not sync directories
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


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
    return write_text_atomic(path, json.dumps(obj, indent=2, allow_nan=False, default=_json_default) + "\n")


def jsonable(obj: Any, *, nan_to_none: bool = True) -> Any:
    """A tree of dicts, lists, tuples, numpy values and paths in plain JSON types.

    Dict keys become ``str``; tuples and arrays lists; numpy booleans, integers and floats
    Python ones; paths ``str``. Anything else is returned as it is (``json.dumps`` then
    refuses it).

    Parameters
    ----------
    obj : object
        The tree.
    nan_to_none : bool
        Turn non-finite floats into ``None`` (JSON has no NaN); False keeps them, for a
        writer that refuses them (:func:`write_json_atomic`).

    Returns
    -------
    object
        The converted tree (new containers; the leaves ``json`` writes as they are).

    Examples
    --------
    >>> import numpy as np
    >>> jsonable({"h_m": np.float64(5.0), 1: (np.int64(2), np.nan), "ok": np.bool_(True)})
    {'h_m': 5.0, '1': [2, None], 'ok': True}
    """
    import numpy as np  # only when called: the CLI's start-up imports this module

    def conv(o: Any) -> Any:
        if isinstance(o, dict):
            return {str(k): conv(v) for k, v in o.items()}
        if isinstance(o, (list, tuple)):
            return [conv(v) for v in o]
        if isinstance(o, np.ndarray):
            return conv(o.tolist())
        if isinstance(o, (bool, np.bool_)):
            return bool(o)
        if isinstance(o, (int, np.integer)):
            return int(o)
        if isinstance(o, (float, np.floating)):
            f = float(o)
            return f if math.isfinite(f) or not nan_to_none else None
        if isinstance(o, Path):
            return str(o)
        return o

    return conv(obj)


def _json_default(obj: Any) -> Any:
    """``json.dumps(default=...)``: what :func:`jsonable` converts, else TypeError (NaN kept: refused later)."""
    out = jsonable(obj, nan_to_none=False)
    if out is obj:
        raise TypeError(f"object of type {type(obj).__name__} is not JSON serialisable")
    return out
