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

Units and provenance live in :class:`ProfileTable.meta` and travel with the
table through CSV (a ``# pileimg-meta:`` header line) and Parquet (schema
metadata).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
import pandas as pd

from pileimg.errors import InputError

__all__ = ["COLUMNS", "SIDES", "ProfileTable", "make_profile_table", "profile_labels", "time_label", "validate_profile_frame"]

COLUMNS: tuple[str, ...] = ("sample", "time", "side", "h", "x")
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

    @property
    def units(self) -> dict[str, str]:
        """Units of the ``h``, ``x`` and ``time`` columns."""
        return dict(self.meta.get("units", {}))

    @property
    def length_unit(self) -> str:
        """Unit of ``h`` and ``x`` (``"cm"``, ``"lattice"``, ``"px"`` ...)."""
        return str(self.units.get("h", "unknown"))

    def groups(self) -> list[tuple[tuple[str, float, str], pd.DataFrame]]:
        """The individual profiles, keyed by ``(sample, time, side)``, in sorted order."""
        return [(cast("tuple[str, float, str]", tuple(k)), g) for k, g in self.data.groupby(list(_KEYS), sort=True, observed=True)]

    @property
    def n_profiles(self) -> int:
        """Number of distinct ``(sample, time, side)`` profiles."""
        return int(self.data.groupby(list(_KEYS), observed=True).ngroups)

    def select(self, **criteria: Any) -> "ProfileTable":
        """Rows whose columns equal the given values, e.g. ``select(side="right")``."""
        mask = np.ones(len(self.data), dtype=bool)
        for col, value in criteria.items():
            if col not in COLUMNS:
                raise InputError(f"unknown profile column {col!r}; columns are {', '.join(COLUMNS)}")
            mask &= (self.data[col] == value).to_numpy()
        return ProfileTable(self.data.loc[mask].reset_index(drop=True), dict(self.meta))

    def __len__(self) -> int:
        return len(self.data)


def validate_profile_frame(df: pd.DataFrame, *, where: str = "profile table") -> pd.DataFrame:
    """Check and normalise a profile DataFrame.

    Returns a new frame with exactly :data:`COLUMNS` in order and canonical dtypes.

    Raises
    ------
    InputError
        Missing columns, unknown sides, or non-finite ``h``/``x``/``time``.
    """
    missing = [c for c in COLUMNS if c not in df.columns]
    if missing:
        raise InputError(f"{where}: missing column(s) {', '.join(missing)} (need {', '.join(COLUMNS)})")
    out = pd.DataFrame(
        {
            "sample": df["sample"].astype(str).to_numpy(),
            "time": _numeric(df["time"], "time", where),
            "side": df["side"].astype(str).str.strip().str.lower().to_numpy(),
            "h": _numeric(df["h"], "h", where),
            "x": _numeric(df["x"], "x", where),
        }
    )
    bad_side = sorted(set(out["side"]) - set(SIDES))
    if bad_side:
        raise InputError(f"{where}: side must be 'left' or 'right', found {bad_side[0]!r}")
    return out


def _numeric(col: pd.Series, name: str, where: str) -> np.ndarray:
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
    df : DataFrame
        A profile table's data.

    Returns
    -------
    ndarray of str, shape (len(df),)
    """
    return (df["sample"].astype(str) + "/" + df["time"].map(time_label) + "/" + df["side"].astype(str)).to_numpy()


def time_label(t: float) -> str:
    """Shortest exact label of a time (``100``, ``0.25``, ``1234567``): distinct times never collide."""
    return repr(float(t)).removesuffix(".0")
