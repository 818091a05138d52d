"""The simulator's only file access: ``.npz`` archives of states and checkpoints (no pickles).

Kept inside ``sim`` so that the package needs nothing from ``pileimg``. Writes are atomic
(a temporary file in the target's folder, then ``os.replace``): a run killed while writing
leaves the previous file or the new one, never a broken one.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from sim.errors import InputError

__all__ = ["write_npz", "read_npz"]


def write_npz(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write *arrays* to a compressed ``.npz`` at *path*, atomically.

    Parameters
    ----------
    path : path
        Target file; its folder is created if missing.
    arrays : mapping of str to ndarray
        Archive members by name.

    Returns
    -------
    Path
        *path*.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            members: dict[str, Any] = dict(arrays)  # Any: numpy's stub lists allow_pickle among the **kwds
            np.savez_compressed(fh, **members)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def read_npz(path: str | os.PathLike[str], *, what: str) -> dict[str, np.ndarray]:
    """Every member of the ``.npz`` at *path*.

    Parameters
    ----------
    path : path
        The archive.
    what : str
        What the file should be, for the error message ("checkpoint", ...).

    Returns
    -------
    dict of str to ndarray

    Raises
    ------
    InputError
        Missing, a directory, or not a readable archive (truncated, damaged, foreign).
    """
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{p}: is a directory (expected a {what})")
    try:
        with open(p, "rb") as fh, np.load(fh, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise InputError(f"{p}: no such file (expected a {what})") from exc
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise InputError(f"{p}: not a readable {what}, truncated or damaged ({type(exc).__name__}: {exc})".splitlines()[0]) from exc
