"""Plain files read and written safely: named arrays in ``.npz`` (lattices, checkpoints), text and TOML."""

from __future__ import annotations

import os
import tomllib
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from pileimg.errors import ConfigError, InputError
from pileimg.io.atomic import atomic_path

__all__ = ["save_npz", "load_npz", "read_text", "read_toml", "input_fingerprint"]

_HEAD_BYTES = 1 << 20  # content hashed from the start of a file (a changed video differs there)


def _file_print(p: Path) -> dict[str, Any]:
    import hashlib

    st = p.stat()
    h = hashlib.sha256()
    with p.open("rb") as fh:
        h.update(fh.read(_HEAD_BYTES))
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "head_sha256": h.hexdigest()}


def input_fingerprint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Size, modification time and a hash of the first MiB of an input (of each file of a directory, by name).

    A checkpoint stores it so that ``--resume`` refuses an input that changed under the same name.

    Parameters
    ----------
    path : str or os.PathLike
        An input file or directory.

    Returns
    -------
    dict
        ``{"size", "mtime_ns", "head_sha256"}``; for a directory ``{"files": {name: ...}}``
        (only sizes and times for all but the first file, which is also hashed).
    """
    p = Path(path)
    try:
        if p.is_dir():
            files = sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith("."))
            out: dict[str, Any] = {}
            for k, f in enumerate(files):
                st = f.stat()
                out[f.name] = _file_print(f) if k == 0 else {"size": st.st_size, "mtime_ns": st.st_mtime_ns}
            return {"files": out}
        return _file_print(p)
    except OSError as exc:
        raise InputError(f"{p}: cannot read ({exc.strerror})") from exc


def save_npz(path: str | os.PathLike[str], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write *arrays* to a compressed ``.npz`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        Target file.
    arrays : mapping of str to ndarray
        Arrays by name.

    Returns
    -------
    pathlib.Path
        *path*.
    """
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            # dict[str, Any]: numpy's stub also lists the keyword allow_pickle (a bool) among the **kwds
            named: dict[str, Any] = dict(arrays)
            np.savez_compressed(fh, **named)
    return Path(path)


def load_npz(path: str | os.PathLike[str], *, what: str = "array file") -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (no pickles).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.npz`` file.
    what : str
        What the file should be, for the error message.

    Returns
    -------
    dict of str to ndarray
        The arrays by name, loaded into memory.

    Raises
    ------
    InputError
        Missing or unreadable file; the message calls it *what*.
    """
    p = Path(path)
    try:
        with open(p, "rb") as fh, np.load(fh, allow_pickle=False) as z:  # our handle: closed even when np.load fails
            return {k: z[k] for k in z.files}
    except FileNotFoundError as exc:
        raise InputError(f"{p}: no such file (expected a {what})") from exc
    except IsADirectoryError as exc:
        raise InputError(f"{p}: is a directory (expected a {what})") from exc
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        # a truncated or damaged zip: BadZipFile at open, EOFError / zlib.error inside a member
        raise InputError(f"{p}: not a readable {what}, truncated or damaged ({type(exc).__name__}: {exc})".splitlines()[0]) from exc


def read_text(path: str | os.PathLike[str]) -> str:
    """A UTF-8 text file's content.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    str
        Its text.

    Raises
    ------
    InputError
        A missing or non-UTF-8 file.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    try:
        return p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{p}: not a UTF-8 text file") from exc


def read_toml(path: str | os.PathLike[str]) -> dict:
    """Parse a TOML file.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    dict
        The parsed tables.

    Raises
    ------
    ConfigError
        A missing, unreadable or malformed file.
    """
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: no such file") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror})") from exc
