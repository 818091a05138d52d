"""Reading and writing profile tables as CSV or Parquet.

CSV files are plain (the header is the first line, so any tool reads them); their metadata is
JSON in a sidecar ``<name>.meta.json`` beside them (:func:`meta_path`), written only when there
is metadata. Parquet files carry it in the schema metadata under the key ``pileimg``. Files of
the older form, whose first line is ``# pileimg-meta: {...}``, are still read.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg.errors import InputError
from pileimg.io.atomic import atomic_path
from pileimg.profiles import COLUMNS, ProfileTable, validate_profile_frame

__all__ = ["read_profiles", "write_profiles", "read_table", "write_table", "CsvTableWriter", "count_duplicate_rows",
           "meta_path"]

log = logging.getLogger(__name__)

_PROFILE_DTYPES: dict[str, Any] = {"sample": "category", "side": "category", "time": np.float64, "h": np.float64,
                                   "x": np.float64}

_OLD_META_PREFIX = "# pileimg-meta: "  # the first line of CSVs written before the sidecars
_PARQUET_KEY = b"pileimg"
_SIDECAR_SUFFIX = ".meta.json"


def meta_path(path: str | os.PathLike[str]) -> Path:
    """The metadata sidecar of the CSV table *path*: ``profiles.csv`` -> ``profiles.meta.json``.

    Parameters
    ----------
    path : str or path
        A ``.csv`` (or ``.txt``) table.

    Returns
    -------
    Path
        The JSON file beside it that holds its metadata (absent for a table without any).
    """
    p = Path(path)
    return p.with_name(p.stem + _SIDECAR_SUFFIX)


def _meta_json(meta: dict) -> str:
    return json.dumps(meta, sort_keys=True, indent=2) + "\n"


def _read_sidecar(p: Path) -> dict:
    side = meta_path(p)
    try:
        text = side.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{side}: the metadata of {p.name} cannot be read ({type(exc).__name__})") from exc
    try:
        meta = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{side}: the metadata of {p.name} is not valid JSON ({exc})") from exc
    if not isinstance(meta, dict):
        raise InputError(f"{side}: the metadata of {p.name} must be a JSON object, got {type(meta).__name__}")
    return meta


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".csv", ".txt"):
        return "csv"
    if suffix in (".parquet", ".pq"):
        return "parquet"
    raise InputError(f"{path}: unknown table format {suffix or '(no suffix)'!r}; use .csv or .parquet")


def _not_a_file(p: Path) -> InputError:
    if p.is_dir():
        return InputError(f"{p}: is a directory, not a table file (.csv or .parquet)")
    return InputError(f"{p}: no such file")


def _csv_head(p: Path) -> tuple[dict, int, list[str]]:
    """Metadata, lines before the header, and column names of a CSV table (reading two lines).

    The metadata is the old form's first line when there is one (it is part of the file, so it
    cannot be stale), else the sidecar's.
    """
    with p.open("r", encoding="utf-8", newline="") as fh:
        first = fh.readline()
        skip = 0
        if first.startswith(_OLD_META_PREFIX):
            meta = json.loads(first[len(_OLD_META_PREFIX):])
            if not isinstance(meta, dict):
                raise json.JSONDecodeError("metadata is not an object", first, 0)
            skip = 1
            first = fh.readline()
    if not skip:
        meta = _read_sidecar(p)
    return meta, skip, [c.strip() for c in first.rstrip("\r\n").split(",")] if first.strip() else []


def _count_lines(p: Path) -> int:
    n, last = 0, b"\n"
    with p.open("rb") as fh:
        while block := fh.read(1 << 24):
            n += block.count(b"\n")
            last = block[-1:]
    return n + (last != b"\n")


def _read_csv_typed(p: Path, skip: int, columns: list[str], dtypes: Mapping[str, Any]) -> pd.DataFrame | None:
    """Float and categorical columns read in chunks into arrays allocated once (the parser's copies are
    one chunk, not the whole file), or None when a value does not parse as its type (the caller then
    reads it untyped, so that validation names the column)."""
    if any(dtypes.get(c) not in ("category", np.float64) for c in columns):
        return None
    n = max(0, _count_lines(p) - skip - 1)
    floats = {c: np.empty(n, dtype=np.float64) for c in columns if dtypes[c] is np.float64}
    codes = {c: np.empty(n, dtype=np.int32) for c in columns if dtypes[c] == "category"}
    cats: dict[str, dict[Any, int]] = {c: {} for c in codes}
    pos = 0
    try:
        for chunk in pd.read_csv(p, skiprows=skip, usecols=columns, dtype=dict(dtypes), chunksize=1 << 20):
            m = len(chunk)
            if pos + m > n:
                return None  # more rows than lines: quoted newlines; let pandas read it whole
            for c, arr in floats.items():
                arr[pos:pos + m] = chunk[c].to_numpy()
            for c, carr in codes.items():
                col = chunk[c]
                ids = np.array([cats[c].setdefault(v, len(cats[c])) for v in col.cat.categories], dtype=np.int32)
                cc = col.cat.codes.to_numpy()
                if (cc < 0).any():
                    return None  # an empty key: the untyped read reports it as it is
                carr[pos:pos + m] = ids[cc]
            pos += m
    except (ValueError, TypeError):
        return None
    data: dict[str, Any] = {}
    for c in columns:
        if c in floats:
            data[c] = floats[c][:pos] if pos == n else floats[c][:pos].copy()
        else:
            names = list(cats[c])
            order = sorted(range(len(names)), key=lambda k: str(names[k]))
            new_id = np.empty(len(names), dtype=np.int32)
            new_id[order] = np.arange(len(names), dtype=np.int32)
            cc = codes[c][:pos]
            np.take(new_id, cc, out=cc)  # sorted categories, as validation wants them, in place
            data[c] = pd.Categorical.from_codes(cc, categories=pd.Index([names[k] for k in order], dtype=object))
    return pd.DataFrame(data, copy=False)


def read_table(path: str | os.PathLike[str], *, columns: Sequence[str] | None = None,
               dtypes: Mapping[str, Any] | None = None) -> tuple[pd.DataFrame, dict]:
    """Read any tidy table (CSV or Parquet) and its pileimg metadata.

    Parameters
    ----------
    path : path
        A ``.csv`` (metadata from its sidecar :func:`meta_path`, or an old ``# pileimg-meta`` first line) or ``.parquet`` file.
    columns : sequence of str, optional
        Read only these columns (those present; the others are simply absent).
    dtypes : mapping, optional
        dtype per column for the CSV parser (e.g. ``float64``, ``"category"``); a column that does
        not parse as asked is read as pandas would guess it, for the caller to report.

    Returns
    -------
    df : DataFrame
        The table.
    meta : dict
        Its pileimg metadata (``{}`` when it has none).

    Raises
    ------
    InputError
        The file is missing, a directory, unreadable, or not a table.
    """
    p = Path(path)
    if not p.is_file():
        raise _not_a_file(p)
    fmt = _format_of(p)
    try:
        if fmt == "csv":
            meta, skip, header = _csv_head(p)
            use = [c for c in header if columns is None or c in columns] if header else None
            kw: dict[str, Any] = {"skiprows": skip, "usecols": use}
            want = {c: t for c, t in (dtypes or {}).items() if use is None or c in use}
            df = None
            if want and use:
                df = _read_csv_typed(p, skip, use, want)
            if df is None:
                try:
                    df = pd.read_csv(p, dtype=want or None, **kw)
                except (ValueError, TypeError):
                    if not want:
                        raise
                    df = pd.read_csv(p, **kw)  # let the caller name the bad column
        else:
            import pyarrow.parquet as pq

            schema = pq.read_schema(p)
            cols = None if columns is None else [c for c in schema.names if c in columns]
            tbl = pq.read_table(p, columns=cols)
            raw = (tbl.schema.metadata or {}).get(_PARQUET_KEY)
            meta = json.loads(raw) if raw else {}
            df = tbl.to_pandas()
    except InputError:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError, OSError, ValueError) as exc:
        raise InputError(f"{p}: not a readable {fmt.upper()} table ({type(exc).__name__}: {exc})".splitlines()[0]) from exc
    except Exception as exc:  # pyarrow raises its own hierarchy
        raise InputError(f"{p}: not a readable {fmt.upper()} table ({type(exc).__name__})") from exc
    return df, meta if isinstance(meta, dict) else {}


@contextlib.contextmanager
def _csv_outputs(p: Path, meta: dict | None) -> Iterator[Path]:
    """Yield the temporary path of the CSV *p*; on success move it and its sidecar into place.

    Both are written in full before either is renamed, the sidecar first, so that a CSV under
    its name never goes with an older sidecar for longer than one rename. A table without
    metadata gets no sidecar, and a sidecar left by an earlier table of that name is removed.
    """
    with contextlib.ExitStack() as stack:
        tmp = stack.enter_context(atomic_path(p))
        if meta:
            side_tmp = stack.enter_context(atomic_path(meta_path(p)))  # renamed before the CSV
            side_tmp.write_text(_meta_json(meta), encoding="utf-8")
        yield tmp
    if not meta:
        with contextlib.suppress(FileNotFoundError):
            meta_path(p).unlink()


def write_table(df: pd.DataFrame, path: str | os.PathLike[str], *, meta: dict | None = None) -> Path:
    """Write a DataFrame as CSV or Parquet (by suffix), atomically, with metadata.

    Parameters
    ----------
    df : DataFrame
        The table (its index is not written).
    path : str or path
        ``.csv`` (plain CSV, header first; the metadata goes to :func:`meta_path`) or
        ``.parquet`` (the metadata goes into the schema).
    meta : dict, optional
        JSON-serialisable metadata (units and the like).

    Returns
    -------
    Path
        *path*.
    """
    p = Path(path)
    fmt = _format_of(p)
    meta = meta or {}
    if fmt == "csv":
        with _csv_outputs(p, meta) as tmp:
            df.to_csv(tmp, index=False, lineterminator="\n", encoding="utf-8")
        return p
    import pyarrow as pa
    import pyarrow.parquet as pq

    tbl = pa.Table.from_pandas(df, preserve_index=False)
    tbl = tbl.replace_schema_metadata({**(tbl.schema.metadata or {}), _PARQUET_KEY: json.dumps(meta).encode()})
    with atomic_path(p) as tmp:
        pq.write_table(tbl, tmp)
    return p


def read_profiles(path: str | os.PathLike[str]) -> ProfileTable:
    """Read a profile table (see :mod:`pileimg.profiles`) from CSV or Parquet.

    Only the profile columns are read, as float64 arrays and categorical keys (about 26 bytes a
    row). Logs a warning for a table without pileimg metadata (its units are unknown) and for
    duplicated rows (they would count twice in a fit and shrink its uncertainties).

    Parameters
    ----------
    path : str or os.PathLike
        A ``.csv`` (plain, or the older form with a ``# pileimg-meta`` first line) or ``.parquet`` file.

    Returns
    -------
    ProfileTable
        The profiles and their metadata.

    Raises
    ------
    InputError
        The file is not a readable table, or its columns are not a profile table's
        (:func:`pileimg.profiles.validate_profile_frame`).
    """
    p = Path(path)
    df, meta = read_table(p, columns=COLUMNS, dtypes=_PROFILE_DTYPES)
    table = ProfileTable(validate_profile_frame(df, where=str(p)), meta)
    del df
    if not meta.get("units"):
        log.warning("%s: no pileimg metadata (units unknown): h and x are used as they are, in unknown units", p)
    n_dup = count_duplicate_rows(table.data)
    if n_dup:
        log.warning("%s: %d duplicated row(s) (same sample, time, side, h and x): each counts again in a fit and "
                    "shrinks its stderr (by sqrt(2) for a table read twice); remove them if they are copies", p, n_dup)
    return table


def count_duplicate_rows(df: pd.DataFrame) -> int:
    """Rows of *df* that repeat an earlier row exactly.

    A polynomial hash of each row's column values is sorted in place (8 bytes a row); only when
    two hashes agree are the candidate rows compared exactly.

    Parameters
    ----------
    df : DataFrame
        The table.

    Returns
    -------
    int
        Rows equal to an earlier row in every column (0 when all rows differ).
    """
    n = len(df)
    if n < 2:
        return 0

    def row_hash() -> np.ndarray:
        acc = np.zeros(n, dtype=np.uint64)
        for c in df.columns:
            col = df[c]
            if isinstance(col.dtype, pd.CategoricalDtype):
                v = col.cat.codes.to_numpy().astype(np.uint64)
            elif col.dtype == np.float64:
                v = (col.to_numpy() + 0.0).view(np.uint64)  # + 0.0: -0.0 and 0.0 hash alike
            else:
                v = pd.util.hash_array(col.to_numpy())
            acc *= np.uint64(0x9E3779B97F4A7C15)
            acc ^= v
            del v
        return acc

    s = row_hash()
    s.sort()
    same = s[1:] == s[:-1]
    if not same.any():
        return 0
    repeated = np.unique(s[1:][same])
    del s, same
    candidates = np.isin(row_hash(), repeated)
    return int(df.loc[candidates].duplicated().sum())


def write_profiles(table: ProfileTable, path: str | os.PathLike[str]) -> Path:
    """Write a profile table to CSV or Parquet (chosen by suffix), atomically.

    Parameters
    ----------
    table : ProfileTable
        The profiles; their metadata (units, scene) goes with them (:func:`write_table`).
    path : str or os.PathLike
        A ``.csv`` or ``.parquet`` file.

    Returns
    -------
    pathlib.Path
        *path*.
    """
    return write_table(table.data, path, meta=table.meta)


class CsvTableWriter:
    """Write a CSV table in chunks (constant memory), atomically, in the format of :func:`write_table`.

    The file appears under its name only when the writer is closed without an
    error; an exception inside the ``with`` block leaves any previous file intact.

    Parameters
    ----------
    path : str or path
        Target ``.csv`` file.
    columns : sequence of str
        Column names, in order; every chunk must have them.
    meta : dict, optional
        Metadata, written to the sidecar :func:`meta_path` with the file.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = Path(tmp) / "frames.csv"
    ...     with CsvTableWriter(path, columns=["frame", "y"], meta={"units": {"y": "px"}}) as w:
    ...         w.write(pd.DataFrame({"frame": [0], "y": [1.5]}))
    ...         w.write(pd.DataFrame({"frame": [1], "y": [2.0]}))
    ...     print(path.read_text().splitlines())
    ...     print(read_table(path)[1]["units"])
    ['frame,y', '0,1.5', '1,2.0']
    {'y': 'px'}
    """

    def __init__(self, path: str | os.PathLike[str], *, columns: list[str] | tuple[str, ...],
                 meta: dict | None = None) -> None:
        self.path = Path(path)
        if _format_of(self.path) != "csv":
            raise InputError(f"{self.path}: CsvTableWriter writes .csv files only")
        self.columns = list(columns)
        self.n_rows = 0
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(_csv_outputs(self.path, meta))
        self._fh = self._stack.enter_context(tmp.open("w", encoding="utf-8", newline=""))
        self._fh.write(",".join(self.columns) + "\n")

    def write(self, df: pd.DataFrame) -> None:
        """Append the rows of *df* (its columns in the writer's order).

        Parameters
        ----------
        df : DataFrame
            Rows to append; it must have the writer's columns (others are ignored).
        """
        if len(df):
            df[self.columns].to_csv(self._fh, header=False, index=False, lineterminator="\n")
            self.n_rows += len(df)

    def close(self) -> Path:
        """Finish the file and move it into place.

        Returns
        -------
        pathlib.Path
            The table's path.
        """
        self._stack.close()
        return self.path

    def abort(self) -> None:
        """Discard the file being written (the target is left as it was)."""
        try:
            self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)
        except RuntimeError:
            pass

    def __enter__(self) -> "CsvTableWriter":
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
