"""Reading and writing profile tables as CSV or Parquet.

CSV files carry the metadata as JSON on a first line ``# pileimg-meta: {...}``;
Parquet files carry it in the schema metadata under the key ``pileimg``.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import pandas as pd

from pileimg.errors import InputError
from pileimg.io.atomic import atomic_path, write_text_atomic
from pileimg.profiles import ProfileTable, validate_profile_frame

__all__ = ["read_profiles", "write_profiles", "read_table", "write_table", "CsvTableWriter"]

_META_PREFIX = "# pileimg-meta: "
_PARQUET_KEY = b"pileimg"


def _format_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix in (".csv", ".txt"):
        return "csv"
    if suffix in (".parquet", ".pq"):
        return "parquet"
    raise InputError(f"{path}: unknown table format {suffix or '(no suffix)'!r}; use .csv or .parquet")


def read_table(path: str | os.PathLike[str]) -> tuple[pd.DataFrame, dict]:
    """Read any tidy table (CSV or Parquet) and its pileimg metadata.

    Raises
    ------
    InputError
        The file is missing, unreadable, or not a table.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    fmt = _format_of(p)
    try:
        if fmt == "csv":
            text = p.read_text(encoding="utf-8")
            meta: dict = {}
            first, _, rest = text.partition("\n")
            if first.startswith(_META_PREFIX):
                meta = json.loads(first[len(_META_PREFIX):])
                text = rest
            df = pd.read_csv(io.StringIO(text))
        else:
            import pyarrow.parquet as pq

            tbl = pq.read_table(p)
            raw = (tbl.schema.metadata or {}).get(_PARQUET_KEY)
            meta = json.loads(raw) if raw else {}
            df = tbl.to_pandas()
    except InputError:
        raise
    except (UnicodeDecodeError, json.JSONDecodeError, pd.errors.ParserError, pd.errors.EmptyDataError, OSError) as exc:
        raise InputError(f"{p}: not a readable {fmt.upper()} table ({type(exc).__name__}: {exc})".splitlines()[0]) from exc
    except Exception as exc:  # pyarrow raises its own hierarchy
        raise InputError(f"{p}: not a readable {fmt.upper()} table ({type(exc).__name__})") from exc
    return df, meta


def write_table(df: pd.DataFrame, path: str | os.PathLike[str], *, meta: dict | None = None) -> Path:
    """Write a DataFrame as CSV or Parquet (by suffix), atomically, with metadata."""
    p = Path(path)
    fmt = _format_of(p)
    meta = meta or {}
    if fmt == "csv":
        body = df.to_csv(index=False, lineterminator="\n")
        return write_text_atomic(p, _META_PREFIX + json.dumps(meta, sort_keys=True) + "\n" + body)
    import pyarrow as pa
    import pyarrow.parquet as pq

    tbl = pa.Table.from_pandas(df, preserve_index=False)
    tbl = tbl.replace_schema_metadata({**(tbl.schema.metadata or {}), _PARQUET_KEY: json.dumps(meta).encode()})
    with atomic_path(p) as tmp:
        pq.write_table(tbl, tmp)
    return p


def read_profiles(path: str | os.PathLike[str]) -> ProfileTable:
    """Read a profile table (see :mod:`pileimg.profiles`) from CSV or Parquet."""
    df, meta = read_table(path)
    return ProfileTable(validate_profile_frame(df, where=str(path)), meta)


def write_profiles(table: ProfileTable, path: str | os.PathLike[str]) -> Path:
    """Write a profile table to CSV or Parquet (chosen by suffix), atomically."""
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
        Metadata for the ``# pileimg-meta:`` first line.

    Examples
    --------
    >>> with CsvTableWriter(path, columns=["frame", "y"]) as w:  # doctest: +SKIP
    ...     w.write(pd.DataFrame({"frame": [0], "y": [1.5]}))
    """

    def __init__(self, path: str | os.PathLike[str], *, columns: list[str] | tuple[str, ...],
                 meta: dict | None = None) -> None:
        import contextlib

        self.path = Path(path)
        if _format_of(self.path) != "csv":
            raise InputError(f"{self.path}: CsvTableWriter writes .csv files only")
        self.columns = list(columns)
        self.n_rows = 0
        self._stack = contextlib.ExitStack()
        tmp = self._stack.enter_context(atomic_path(self.path))
        self._fh = self._stack.enter_context(tmp.open("w", encoding="utf-8", newline=""))
        self._fh.write(_META_PREFIX + json.dumps(meta or {}, sort_keys=True) + "\n")
        self._fh.write(",".join(self.columns) + "\n")

    def write(self, df: pd.DataFrame) -> None:
        """Append the rows of *df* (its columns in the writer's order)."""
        if len(df):
            df[self.columns].to_csv(self._fh, header=False, index=False, lineterminator="\n")
            self.n_rows += len(df)

    def close(self) -> Path:
        """Finish the file and move it into place."""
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
