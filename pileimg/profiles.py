"""The profile table shared by experiments and simulations.

A profile table is a tidy :class:`pandas.DataFrame` with one row per surface
point and the columns

========  =========  ==========================================================
column    dtype      meaning
========  =========  ==========================================================
sample    str        sample (video, simulation run) the point belongs to
time      float      time of the frame / simulation (s, or lattice steps)
side      str        ``"left"`` or ``"right"`` of the apex
h         float      height above the base (cm, or lattice units)
x         float      horizontal distance from the apex axis, positive on both sides
========  =========  ==========================================================

Units and provenance live in the ``meta`` dict of a :class:`ProfileTable` and travel with the
table through CSV (a ``<name>.meta.json`` sidecar) and Parquet (schema
metadata).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import pandas as pd

from pileimg.errors import InputError

__all__ = ["COLUMNS", "SIDES", "ProfileTable", "make_profile_table", "profile_groups", "profile_labels", "time_label", "validate_profile_frame"]

#: Columns of a profile table, in order.
COLUMNS: tuple[str, ...] = ("sample", "time", "side", "h", "x")
#: Values of the ``side`` column.
SIDES: tuple[str, ...] = ("left", "right")
_KEYS: tuple[str, ...] = ("sample", "time", "side")


@dataclass(frozen=True)
class ProfileTable:
    """A validated profile table with its metadata.

    Parameters
    ----------
    data : pandas.DataFrame
        Columns :data:`COLUMNS`; see the module docstring.
    meta : dict
        At least ``units`` (``{"h": ..., "x": ..., "time": ...}``, e.g. ``"cm"`` or
        ``"lattice"``); anything else JSON-serialisable (source, h origin, ...).
    """

    data: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # validated when built, so that a table without 'x' fails here, naming the column, not in a fit
        if not isinstance(self.data, pd.DataFrame):
            raise InputError(f"ProfileTable needs a pandas DataFrame, got {type(self.data).__name__}")
        if not isinstance(self.meta, Mapping):
            raise InputError(f"ProfileTable meta must be a dict, got {type(self.meta).__name__}")
        if not _is_canonical(self.data):
            object.__setattr__(self, "data", validate_profile_frame(self.data))

    @property
    def units(self) -> dict[str, str]:
        """Units of the ``h``, ``x`` and ``time`` columns."""
        return dict(self.meta.get("units", {}))

    @property
    def length_unit(self) -> str:
        """Unit of ``h`` and ``x`` (``"cm"``, ``"lattice"``, ``"px"`` ...)."""
        return str(self.units.get("h", "unknown"))

    def groups(self) -> list[tuple[tuple[str, float, str], pd.DataFrame]]:
        """The individual profiles, keyed by ``(sample, time, side)``, in sorted order.

        Returns
        -------
        list of ((str, float, str), pandas.DataFrame)
            Each profile's key and its rows.
        """
        return [(cast("tuple[str, float, str]", tuple(k)), g) for k, g in self.data.groupby(list(_KEYS), sort=True, observed=True)]

    @property
    def n_profiles(self) -> int:
        """Number of distinct ``(sample, time, side)`` profiles."""
        return int(len(profile_groups(self.data).categories))  # not a 3-key groupby: 8 bytes a row, not 30

    def select(self, **criteria: Any) -> ProfileTable:
        """Rows whose columns equal the given values, e.g. ``select(side="right")``.

        Parameters
        ----------
        **criteria
            Column name (one of :data:`COLUMNS`) to the value its rows must equal.

        Returns
        -------
        ProfileTable
            The matching rows, with a copy of the metadata.

        Raises
        ------
        InputError
            An unknown column.
        """
        mask = np.ones(len(self.data), dtype=bool)
        for col, value in criteria.items():
            if col not in COLUMNS:
                raise InputError(f"unknown profile column {col!r}; columns are {', '.join(COLUMNS)}")
            mask &= (self.data[col] == value).to_numpy()
        return ProfileTable(self.data.loc[mask].reset_index(drop=True), dict(self.meta))

    def __len__(self) -> int:
        return len(self.data)


def _is_canonical(df: pd.DataFrame) -> bool:
    """Whether *df* already has exactly :data:`COLUMNS` with the dtypes :func:`validate_profile_frame` gives."""
    if tuple(df.columns) != COLUMNS:
        return False
    for c in ("sample", "side"):
        if not isinstance(df[c].dtype, pd.CategoricalDtype):
            return False
    return all(df[c].dtype == np.float64 for c in ("time", "h", "x"))


def _key(col: pd.Series, *, normalise: bool = False) -> pd.Categorical:
    """A key column as a Categorical of strings (1-2 bytes a row, not one object per row)."""
    if isinstance(col.dtype, pd.CategoricalDtype):
        cats = list(col.cat.categories)
        if (all(isinstance(t, str) and (not normalise or t == t.strip().lower()) for t in cats)
                and cats == sorted(cats) and not col.isna().any()):
            # already canonical values: keep the codes (1-2 bytes a row), just make the categories plain objects
            return pd.Categorical.from_codes(col.cat.codes.to_numpy(), categories=pd.Index(cats, dtype=object))
    codes, uniques = pd.factorize(col, use_na_sentinel=False)
    labels = [str(u) for u in uniques]
    if normalise:
        labels = [t.strip().lower() for t in labels]
    cats = sorted(set(labels))
    remap = np.array([cats.index(t) for t in labels], dtype=np.intp)
    return pd.Categorical.from_codes(remap[codes], categories=pd.Index(cats, dtype=object))


def validate_profile_frame(df: pd.DataFrame, *, where: str = "profile table") -> pd.DataFrame:
    """Check and normalise a profile DataFrame.

    Parameters
    ----------
    df : pandas.DataFrame
        At least the columns :data:`COLUMNS` (``h``, ``x`` in one length unit, ``time`` in s
        or lattice steps).
    where : str
        Name of the table for error messages (e.g. the file name).

    Returns
    -------
    pandas.DataFrame
        A new frame with exactly :data:`COLUMNS` in order and canonical dtypes: ``sample``
        and ``side`` categorical (strings), ``time``, ``h`` and ``x`` float64.

    Raises
    ------
    InputError
        Missing columns, unknown sides, or non-finite ``h``/``x``/``time``.
    """
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{where}: missing column(s) {', '.join(missing)} (need {', '.join(COLUMNS)})")
    if not isinstance(df, pd.DataFrame):
        raise InputError(f"{where}: expected a table (DataFrame), got {type(df).__name__}")
    out = pd.DataFrame(
        {
            "sample": _key(df["sample"]),
            "time": _numeric(df["time"], "time", where),
            "side": _key(df["side"], normalise=True),
            "h": _numeric(df["h"], "h", where),
            "x": _numeric(df["x"], "x", where),
        },
        copy=False,
    )
    bad_side = sorted(set(out["side"].cat.categories) - set(SIDES))
    if bad_side:
        raise InputError(f"{where}: side must be 'left' or 'right', found {bad_side[0]!r}")
    return out


def _numeric(col: pd.Series, name: str, where: str) -> np.ndarray:
    if col.dtype == np.float64:
        values = col.to_numpy()
    else:
        values = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        raise InputError(f"{where}: column {name!r} has {int(bad.sum())} non-numeric, NaN or infinite value(s)")
    return values


def make_profile_table(
    h: np.ndarray,
    x: np.ndarray,
    *,
    side: str | np.ndarray = "right",
    sample: str | np.ndarray = "0",
    time: float | np.ndarray = 0.0,
    units: str = "cm",
    time_unit: str = "s",
    meta: Mapping[str, Any] | None = None,
) -> ProfileTable:
    """Build a :class:`ProfileTable` from arrays.

    Parameters
    ----------
    h, x : array_like, shape (n,)
        Heights above the base and distances from the apex axis, in ``units``.
    side, sample, time : scalar or array_like of shape (n,)
        Profile keys, broadcast to ``(n,)``.
    units : str
        Length unit of ``h`` and ``x`` (``"cm"``, ``"lattice"``, ...).
    time_unit : str
        Unit of ``time``.
    meta : mapping, optional
        Extra metadata stored with the table.

    Returns
    -------
    ProfileTable
        The validated table, ``meta["units"] = {"h": units, "x": units, "time": time_unit}``.
    """
    h = np.asarray(h, dtype=float)
    x = np.asarray(x, dtype=float)
    if h.shape != x.shape or h.ndim != 1:
        raise InputError(f"h and x must be 1-D arrays of one length, got shapes {h.shape} and {x.shape}")
    n = h.shape[0]
    df = pd.DataFrame(
        {
            "sample": np.broadcast_to(np.asarray(sample, dtype=object), (n,)).astype(str),
            "time": np.broadcast_to(np.asarray(time, dtype=float), (n,)),
            "side": np.broadcast_to(np.asarray(side, dtype=object), (n,)).astype(str),
            "h": h,
            "x": x,
        }
    )
    full_meta: dict[str, Any] = dict(meta or {})
    full_meta["units"] = {"h": units, "x": units, "time": time_unit, **full_meta.get("units", {})}
    return ProfileTable(validate_profile_frame(df), full_meta)


def profile_labels(df: pd.DataFrame) -> np.ndarray:
    """The label ``"sample/time/side"`` of each row's profile (as :func:`pileimg.fit.fit_profiles` names them).

    Parameters
    ----------
    df : pandas.DataFrame
        A profile table's data.

    Returns
    -------
    ndarray of object, shape (len(df),)
        The labels (str), from :func:`profile_groups`.
    """
    return np.asarray(profile_groups(df), dtype=object)


def profile_groups(df: pd.DataFrame) -> pd.Categorical:
    """:func:`profile_labels` as a Categorical: the labels once, a small integer code per row.

    Parameters
    ----------
    df : DataFrame
        A profile table's data.

    Returns
    -------
    pandas.Categorical, shape (len(df),)
    """
    if len(df) == 0:
        return pd.Categorical([], categories=pd.Index([], dtype=object))
    # one label per profile, not per row: factorise the keys, format each distinct one once
    cs, us = _codes(df["sample"])
    ct, ut = pd.factorize(df["time"].to_numpy())
    cd, ud = _codes(df["side"])
    n_t, n_d = len(ut), len(ud)
    # one integer per row, (sample * n_t + time) * n_d + side, computed in place (8 bytes a row)
    combined = ct.astype(np.int64, copy=False)
    del ct
    scaled = cs.astype(np.int64)
    scaled *= n_t
    combined += scaled
    del scaled
    combined *= n_d
    combined += cd
    m = len(us) * n_t * n_d
    if m <= max(1 << 16, 2 * len(df)):
        present = np.flatnonzero(np.bincount(combined, minlength=m))
        code_of = np.zeros(m, dtype=np.int64)
        code_of[present] = np.arange(present.size)
        np.take(code_of, combined, out=combined)
        codes, uniques = combined, present
    else:
        codes, uniques = pd.factorize(combined)
        del combined
    names = [f"{us[u // (n_t * n_d)]}/{time_label(ut[(u // n_d) % n_t])}/{ud[u % n_d]}" for u in (int(v) for v in uniques)]
    return pd.Categorical.from_codes(codes, categories=pd.Index(names, dtype=object), validate=False)


def _codes(col: pd.Series) -> tuple[np.ndarray, Any]:
    """Integer codes and distinct values of a key column (a categorical's own codes, without hashing)."""
    if isinstance(col.dtype, pd.CategoricalDtype):
        return col.cat.codes.to_numpy(), np.asarray(col.cat.categories, dtype=object)
    return pd.factorize(col.to_numpy())


def time_label(t: float) -> str:
    """Shortest exact label of a time (``100``, ``0.25``, ``1234567``): distinct times never collide.

    Parameters
    ----------
    t : float
        A time (s, or lattice steps).

    Returns
    -------
    str
        ``repr(float(t))`` without a trailing ``.0``.
    """
    return repr(float(t)).removesuffix(".0")
