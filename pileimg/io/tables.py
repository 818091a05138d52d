"""Reading and writing profile tables as CSV or Parquet.

CSV files are plain (the header is the first line, so any tool reads them); their metadata is
JSON in a sidecar ``<name>.meta.json`` beside them (:func:`meta_path`), written only when there
is metadata. Parquet files carry it in the schema metadata under the key ``pileimg``. Files of
the older form, whose first line is ``# pileimg-meta: {...}``, are still read.

CSV rows are formatted by pyarrow's writer where the columns allow it (numbers, booleans and
strings that need no quoting), about ten times faster than pandas, in pandas' manner: the
shortest decimal that reads back to the same float64, empty for NaN, ``True``/``False``, and
``.0`` on the values of a float column whose values are all whole numbers (so that it reads back
as floats; in a column with decimals a whole number may be written ``3``, and large or small
numbers in exponent form). Other tables go through ``DataFrame.to_csv``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import re
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import pandas as pd

from pileimg.errors import InputError
from pileimg.io.atomic import atomic_path, move_file
from pileimg.profiles import COLUMNS, ProfileTable, validate_profile_frame

__all__ = ["read_profiles", "write_profiles", "read_table", "write_table", "CsvTableWriter", "CsvAppendWriter",
           "csv_rows", "count_duplicate_rows", "meta_path"]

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


_NEEDS_QUOTES = re.compile(r'[,"\r\n]')


def _float_column(v: np.ndarray) -> Any:
    """A float64 column as pandas writes it: shortest round-trip digits, '.0' on whole numbers, NaN empty."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = pa.array(v, from_pandas=True)  # NaN -> null -> empty field
    finite = np.isfinite(v)
    with np.errstate(invalid="ignore"):
        whole = finite & (v == np.trunc(v)) & (np.abs(v) < 1e16)
    if not whole.any() or np.count_nonzero(whole) < np.count_nonzero(finite):
        return arr  # some values have decimals: the column reads back as floats whatever "3" or "3.0"
    # every value is whole: pyarrow would write 3.0 as "3" (and 1e10 as "1e+10"), and the column would read
    # back as integers; pandas writes "3.0"
    text = pc.cast(arr, pa.string())
    plain = pc.and_(pa.array(whole), pc.invert(pc.match_substring(text, "e")))
    return pc.if_else(plain, pc.binary_join_element_wise(text, ".0", ""), text)


def _string_column(values: Sequence[Any], codes: np.ndarray | None = None) -> Any:
    """Strings (as a dictionary of *values* indexed by *codes*, or plain), or None if one needs quoting."""
    import pyarrow as pa

    names = ["" if v is None else str(v) for v in values]
    if any(_NEEDS_QUOTES.search(n) for n in names):
        return None
    if codes is None:
        return pa.array(names)
    return pa.DictionaryArray.from_arrays(pa.array(codes, mask=codes < 0), pa.array(names))


def _arrow_column(col: pd.Series) -> Any:
    """One column for pyarrow's CSV writer in pandas' format, or None where pandas must write it."""
    import pyarrow as pa

    dtype = col.dtype
    if isinstance(dtype, pd.CategoricalDtype):
        return _string_column(list(dtype.categories), col.cat.codes.to_numpy())
    if dtype == np.float64:
        return _float_column(col.to_numpy())
    if dtype.kind in "iu":
        return pa.array(col.to_numpy())
    if dtype == np.bool_:
        return _string_column(["False", "True"], col.to_numpy().astype(np.int8))
    if isinstance(dtype, np.dtype) and dtype.kind == "O":
        v = col.to_numpy()
        if not all(isinstance(x, str) for x in v):
            return None  # NaN, numbers, ...: pandas' own formatting
        codes, uniques = pd.factorize(v)
        return _string_column(list(uniques), codes.astype(np.int32))
    if isinstance(dtype, pd.StringDtype):  # pandas' string dtype (the default for text from pandas 3)
        codes, uniques = pd.factorize(col)  # a missing value: code -1, written empty as pandas does
        return _string_column(list(uniques), codes.astype(np.int32))
    return None


def csv_rows(df: pd.DataFrame, columns: Sequence[str] | None = None) -> bytes:
    """The rows of *df* as CSV bytes without a header, as ``DataFrame.to_csv`` writes them.

    Parameters
    ----------
    df : DataFrame
        The rows; its index is not written.
    columns : sequence of str, optional
        Columns in order (default: all of *df*'s).

    Returns
    -------
    bytes
        UTF-8, one line per row, each ended by a newline; every float reads back to the same float64.
    """
    cols = list(df.columns) if columns is None else list(columns)
    if not len(df):
        return b""
    arrays = {}
    for c in cols:
        a = _arrow_column(df[c])
        if a is None:
            return df[cols].to_csv(header=False, index=False, lineterminator="\n").encode("utf-8")
        arrays[c] = a
    import pyarrow as pa
    import pyarrow.csv as pacsv

    buf = pa.BufferOutputStream()
    pacsv.write_csv(pa.table(arrays), buf, pacsv.WriteOptions(include_header=False, quoting_style="none"))
    return bytes(buf.getvalue().to_pybytes())


def _csv_header(columns: Sequence[str]) -> bytes:
    return (pd.DataFrame(columns=list(columns)).to_csv(index=False, lineterminator="\n")).encode("utf-8")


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
        with _csv_outputs(p, meta) as tmp, tmp.open("wb") as fh:
            fh.write(_csv_header([str(c) for c in df.columns]))
            fh.write(csv_rows(df))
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
        self._fh = self._stack.enter_context(tmp.open("wb"))
        self._fh.write(_csv_header(self.columns))

    def write(self, df: pd.DataFrame) -> None:
        """Append the rows of *df* (its columns in the writer's order).

        Parameters
        ----------
        df : DataFrame
            Rows to append; it must have the writer's columns (others are ignored).
        """
        if len(df):
            self._fh.write(csv_rows(df, self.columns))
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

    def __enter__(self) -> CsvTableWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


class CsvAppendWriter:
    """A CSV table grown by appending rows to a work file, resumable at a recorded size, then committed.

    For long runs that checkpoint: rows are appended to *work* (a file of a work folder such as
    ``DIR/.partial``) as they come; :meth:`size` gives the length to record with a checkpoint, and
    a writer opened with ``resume_size`` cuts the file back to it and goes on appending, so that
    rows written after the last checkpoint are not kept twice. :meth:`commit` moves the file
    onto its place (its metadata sidecar first): the rows are written once, never copied.

    Parameters
    ----------
    work : str or path
        The work file (``.csv``), created with the header line unless resuming.
    columns : sequence of str
        Column names, in order.
    resume_size : int, optional
        Continue the existing work file from this size (bytes), as :meth:`size` returned it.

    Raises
    ------
    InputError
        A work file to resume that is missing or shorter than *resume_size*, or whose header is
        not *columns*.
    """

    def __init__(self, work: str | os.PathLike[str], *, columns: Sequence[str], resume_size: int | None = None) -> None:
        self.work = Path(work)
        if _format_of(self.work) != "csv":
            raise InputError(f"{self.work}: CsvAppendWriter writes .csv files only")
        self.columns = list(columns)
        header = _csv_header(self.columns)
        self._fh: BinaryIO
        if resume_size is None:
            self._fh = self.work.open("wb")
            self._fh.write(header)
            return
        try:
            fh = self.work.open("r+b")
        except FileNotFoundError:
            raise InputError(f"{self.work}: the checkpoint's table is missing (run without --resume to start "
                             "again)") from None
        have = os.fstat(fh.fileno()).st_size
        if have < resume_size or resume_size < len(header) or fh.read(len(header)) != header:
            fh.close()
            raise InputError(f"{self.work}: the checkpoint's table is damaged ({have} bytes, header "
                             f"expected {','.join(self.columns)}); run without --resume to start again")
        fh.truncate(resume_size)
        fh.seek(resume_size)
        self._fh = fh

    def write(self, df: pd.DataFrame) -> None:
        """Append the rows of *df* (its columns in the writer's order; others ignored).

        Parameters
        ----------
        df : DataFrame
            Rows to append.
        """
        if len(df):
            self._fh.write(csv_rows(df, self.columns))

    def size(self) -> int:
        """Flush and return the file's length (bytes): what a checkpoint records.

        Returns
        -------
        int
            Bytes written so far, the header included.
        """
        self._fh.flush()
        return int(self._fh.tell())

    def commit(self, path: str | os.PathLike[str], *, meta: dict | None = None) -> Path:
        """Close the work file and move it onto *path* (same file system), its sidecar first.

        Parameters
        ----------
        path : str or path
            The table's place.
        meta : dict, optional
            Metadata for its sidecar (:func:`meta_path`); without it a stale sidecar is removed.

        Returns
        -------
        Path
            *path*.
        """
        self.close()
        target = Path(path)
        with _csv_outputs(target, meta or {}) as tmp:
            move_file(self.work, tmp)
        return target

    def close(self) -> None:
        """Close the work file (it stays, for a later resume)."""
        if not self._fh.closed:
            self._fh.close()
