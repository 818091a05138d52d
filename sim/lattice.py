"""Lattice geometry and the state of one simulated heap.

Sites are indexed ``[j, i]``: row j is the height index (0 = the row on the bottom plate),
column i. Rows are offset: odd rows sit half a spacing to the right, so a site's position in
lattice units (nearest-neighbour distance 1) is ``x = i + (j % 2) / 2``, ``y = j * sqrt(3) / 2``.
Flat site index: ``site = j * L + i``.

Directions k = 0..5 point at 60° * k: 0 = +x, 1 = up-right, 2 = up-left, 3 = -x,
4 = down-left, 5 = down-right. The neighbour of (j, i) along k depends on the row parity.

``cells[j, i]``: bit k = a particle moving along k, bit 6 (``REST``) = a rest particle.
``flags[j, i]``: properties of that rest particle (``HEAP``, ``BLOCKED``, ``BOTTOM``); 0 where
the site has no rest particle.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim.errors import InputError
from sim._files import read_npz, write_npz
from sim._bits import (  # one definition, shared with the kernels
    BLOCKED,
    BOTTOM,
    C_BLOCKED,
    C_FREESTOP,
    C_GRAVITY,
    C_HEAPCOLL,
    C_HOPS,
    C_INJECTED,
    C_PLATESTOP,
    C_REMOVED,
    C_WAITS,
    COUNTERS,
    HEAP,
    MOVING_MASK,
    REST,
)

__all__ = [
    "REST",
    "MOVING_MASK",
    "HEAP",
    "BLOCKED",
    "BOTTOM",
    "COUNTERS",
    # the counters' indices into SimState.counters (in the order of COUNTERS)
    "C_INJECTED", "C_REMOVED", "C_WAITS", "C_HOPS", "C_HEAPCOLL", "C_FREESTOP", "C_PLATESTOP", "C_BLOCKED",
    "C_GRAVITY",
    "SimState",
    "Snapshot",
    "source_site",
    "source_x",
    "site_xy",
    "neighbour",
    "neighbour_table",
    "reflection_table",
    "popcount7",
]


#: Removed by an open side wall (code in ``reflection_table``).
REMOVE = -1

_DJ = (0, 1, 1, 0, -1, -1)
# column offset for even rows and odd rows
_DI_EVEN = (1, 0, -1, -1, -1, 0)
_DI_ODD = (1, 1, 0, -1, 0, 1)

#: Number of particles of each 7-bit configuration.
popcount7 = np.array([bin(c).count("1") for c in range(128)], dtype=np.int64)


def source_site(L: int) -> tuple[int, int]:
    """(row, column) of the injection site: the top row, column ``L // 2``.

    Parameters
    ----------
    L : int
        Lattice size.

    Returns
    -------
    tuple of int
        ``(L - 1, L // 2)``.
    """
    return L - 1, L // 2


def source_x(L: int, *, source_row: int | None = None, source_col: int | None = None) -> float:
    """x (lattice units) of the source column: the origin of the x(h) profiles.

    Parameters
    ----------
    L : int
        Lattice size.
    source_row, source_col : int, optional
        The injection site if it differs from :func:`source_site` (top row, column ``L // 2``).

    Returns
    -------
    float
        ``i + (j % 2) / 2`` of the injection site ``(j, i)``.
    """
    j, i = source_site(L)
    j = j if source_row is None else int(source_row)
    i = i if source_col is None else int(source_col)
    return float(i + 0.5 * (j % 2))


def site_xy(L: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions of all sites in lattice units: ``(x, y)``, each float64 (L, L).

    Parameters
    ----------
    L : int
        Lattice size.

    Returns
    -------
    x, y : ndarray of float64, shape (L, L)
        ``x = i + (j % 2) / 2`` and ``y = j * sqrt(3) / 2`` of site ``[j, i]`` (lattice units).
    """
    j, i = np.mgrid[0:L, 0:L]
    return i + 0.5 * (j % 2), j * (np.sqrt(3.0) / 2.0)


def neighbour(j: int, i: int, k: int, L: int) -> tuple[int, int]:
    """(row, column) of the neighbour of (j, i) along direction k; may lie outside the box.

    Parameters
    ----------
    j, i : int
        Row and column of the site.
    k : int
        Direction, 0..5 (60° * k).
    L : int
        Lattice size (unused by the offsets; kept for a uniform signature).

    Returns
    -------
    tuple of int
        ``(row, column)``; outside ``[0, L)`` when the neighbour is outside the box.
    """
    di = _DI_ODD[k] if j % 2 else _DI_EVEN[k]
    return j + _DJ[k], i + di


def _inside(j: int, i: int, L: int) -> bool:
    return 0 <= j < L and 0 <= i < L


def neighbour_table(L: int) -> np.ndarray:
    """int32 (6, L*L): flat index of the neighbour of each site along each k, -1 outside the box.

    Parameters
    ----------
    L : int
        Lattice size.

    Returns
    -------
    ndarray of int32, shape (6, L*L)
        ``nbr[k, site]``.
    """
    j, i = np.mgrid[0:L, 0:L]
    odd = (j % 2).astype(bool)
    out = np.empty((6, L * L), dtype=np.int32)
    for k in range(6):
        jj = j + _DJ[k]
        ii = i + np.where(odd, _DI_ODD[k], _DI_EVEN[k])
        ok = (jj >= 0) & (jj < L) & (ii >= 0) & (ii < L)
        out[k] = np.where(ok, jj * L + ii, -1).ravel()
    return out


def reflection_table(L: int, side_walls: str) -> np.ndarray:
    """int8 (6, L*L): new direction of a particle whose next site along k is outside the box.

    The particle stays on its site and moves on along the returned direction next step
    (``REMOVE`` = taken out by an open side wall; 0..5 elsewhere, and wherever the neighbour is
    inside, where the entry is unused). Walls reflect specularly: a side wall flips x
    (k -> 3 - k mod 6), the top wall and the bottom plate flip y (k -> -k mod 6). Where a site's
    specular images would collide (two particles on one bit after propagation, only at the
    corners), every exit of that site is reflected backwards (k -> k + 3), which always works.
    Open side walls remove what crosses them, except particles that also cross the top or the
    plate, which are reflected in y first.

    Parameters
    ----------
    L : int
        Lattice size.
    side_walls : {"reflect", "open"}
        Side-wall rule.

    Returns
    -------
    ndarray of int8, shape (6, L*L)
        ``refl[k, site]``.
    """
    refl = np.zeros((6, L * L), dtype=np.int8)
    # only border sites have neighbours outside (column offsets are -1, 0, +1)
    border = [(j, i) for j in range(L) for i in ((0, L - 1) if 0 < j < L - 1 else range(L))]
    for j, i in border:
        exits = {}
        for k in range(6):
            jj, ii = neighbour(j, i, k, L)
            if _inside(jj, ii, L):
                continue
            cross_y = not 0 <= jj < L
            cross_x = not 0 <= ii < L
            if side_walls == "open" and cross_x and not cross_y:
                exits[k] = REMOVE
                continue
            kk = k
            if cross_x and side_walls == "reflect":
                kk = (3 - kk) % 6
            if cross_y:
                kk = (-kk) % 6
            exits[k] = kk
        if not exits:
            continue
        images = [kk for kk in exits.values() if kk != REMOVE]
        valid = len(set(images)) == len(images)
        for kk in images:
            # after propagation the bit kk of this site is set only by reflections if the
            # site a normal mover along kk would come from lies outside the box
            jj, ii = neighbour(j, i, (kk + 3) % 6, L)
            valid &= not _inside(jj, ii, L)
        site = j * L + i
        for k, kk in exits.items():
            refl[k, site] = kk if (valid or kk == REMOVE) else (k + 3) % 6
    return refl


def _check_array(name: str, arr: np.ndarray, L: int, dtype: type) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.shape != (L, L) or arr.dtype != dtype:
        raise InputError(f"{name} must be {np.dtype(dtype).name} ({L}, {L}), got {arr.dtype} {arr.shape}")
    return np.ascontiguousarray(arr)


@dataclass
class SimState:
    """The complete, resumable state of one heap.

    Attributes
    ----------
    cells : uint8 (L, L)
        Bits 0..5 moving particles, bit 6 a rest particle.
    flags : uint8 (L, L)
        ``HEAP``, ``BLOCKED``, ``BOTTOM`` bits of the site's rest particle.
    step : int
        Number of steps done (the next step has this index).
    next_injection : int
        The step at or after which the next particle is due.
    counters : int64 (len(COUNTERS),)
        Event counts, named by ``COUNTERS``.
    """

    cells: np.ndarray
    flags: np.ndarray
    step: int = 0
    next_injection: int = 0
    counters: np.ndarray = field(default_factory=lambda: np.zeros(len(COUNTERS), dtype=np.int64))

    def __post_init__(self) -> None:
        cells = np.asarray(self.cells)
        if cells.ndim != 2 or cells.shape[0] != cells.shape[1]:
            raise InputError(f"cells must be square (L, L), got shape {cells.shape}")
        L = cells.shape[0]
        self.cells = _check_array("cells", cells, L, np.uint8)
        self.flags = _check_array("flags", self.flags, L, np.uint8)
        self.counters = np.ascontiguousarray(self.counters, dtype=np.int64)
        if self.counters.shape != (len(COUNTERS),):
            raise InputError(f"counters must have {len(COUNTERS)} entries, got {self.counters.shape}")
        self.step = int(self.step)
        self.next_injection = int(self.next_injection)

    @classmethod
    def new(cls, L: int) -> SimState:
        """An empty L x L box at step 0.

        Parameters
        ----------
        L : int
            Box size in sites.

        Returns
        -------
        SimState
        """
        return cls(cells=np.zeros((L, L), np.uint8), flags=np.zeros((L, L), np.uint8))

    @property
    def L(self) -> int:
        """Box size in sites.

        Returns
        -------
        int
        """
        return int(self.cells.shape[0])

    def copy(self) -> SimState:
        """An independent deep copy.

        Returns
        -------
        SimState
        """
        return SimState(self.cells.copy(), self.flags.copy(), self.step, self.next_injection, self.counters.copy())

    def counter(self, name: str) -> int:
        """The value of counter *name* (one of ``COUNTERS``).

        Parameters
        ----------
        name : str
            One of ``COUNTERS``.

        Returns
        -------
        int
        """
        return int(self.counters[COUNTERS.index(name)])

    def counters_dict(self) -> dict[str, int]:
        """All counters by name, plus ``steps``.

        Returns
        -------
        dict of str to int
        """
        out = {name: int(v) for name, v in zip(COUNTERS, self.counters)}
        out["steps"] = self.step
        return out

    def n_particles(self) -> int:
        """Particles on the lattice (moving and at rest).

        Returns
        -------
        int
        """
        return int(popcount7[self.cells].sum())

    def n_moving(self) -> int:
        """Moving particles on the lattice.

        Returns
        -------
        int
        """
        return int(popcount7[self.cells & MOVING_MASK].sum())

    def n_rest(self) -> int:
        """Rest particles on the lattice.

        Returns
        -------
        int
        """
        return int(np.count_nonzero(self.cells & REST))

    def heap_mask(self) -> np.ndarray:
        """bool (L, L): sites holding a heap particle.

        Returns
        -------
        ndarray of bool, shape (L, L)
        """
        return ((self.cells & REST) != 0) & ((self.flags & HEAP) != 0)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every field as numpy arrays (``from_arrays`` inverts it).

        Returns
        -------
        dict of str to ndarray
            ``cells``, ``flags`` (uint8 (L, L)), ``step``, ``next_injection``, ``counters`` and
            ``counter_names``; the arrays are the state's own (not copies).
        """
        return {
            "cells": self.cells.copy(),
            "flags": self.flags.copy(),
            "step": np.array(self.step, dtype=np.int64),
            "next_injection": np.array(self.next_injection, dtype=np.int64),
            "counters": self.counters.copy(),
            "counter_names": np.array(COUNTERS),
        }

    @classmethod
    def from_arrays(cls, d: dict[str, np.ndarray]) -> SimState:
        """Rebuild a state from ``to_arrays`` output (e.g. a loaded ``.npz``).

        Parameters
        ----------
        d : dict of str to ndarray
            Output of ``to_arrays``. The arrays are used as given, not copied: the new state
            shares memory with *d*.

        Returns
        -------
        SimState
        """
        try:
            names = tuple(str(n) for n in np.asarray(d["counter_names"]))
            if names != COUNTERS:
                raise InputError(f"state counters {names} do not match this version's {COUNTERS}")
            return cls(
                cells=np.asarray(d["cells"]),
                flags=np.asarray(d["flags"]),
                step=int(d["step"]),
                next_injection=int(d["next_injection"]),
                counters=np.asarray(d["counters"]),
            )
        except KeyError as exc:
            raise InputError(f"state is missing the field {exc.args[0]!r}") from exc

    def to_npz(self, path: str | os.PathLike[str]) -> Path:
        """Write the state to a compressed ``.npz`` atomically; return the path.

        Parameters
        ----------
        path : path
            Target ``.npz``.

        Returns
        -------
        Path
        """
        return write_npz(path, self.to_arrays())

    @classmethod
    def from_npz(cls, path: str | os.PathLike[str]) -> SimState:
        """Read a state written by ``to_npz``.

        Parameters
        ----------
        path : path
            A file written by ``to_npz``.

        Returns
        -------
        SimState
        """
        return cls.from_arrays(read_npz(path, what="simulator state"))


@dataclass(frozen=True)
class Snapshot:
    """The lattice right after the step in which particle ``n_injected`` was injected.

    Attributes
    ----------
    n_injected : int
        Particles injected so far.
    step : int
        Steps done.
    cells, flags : ndarray of uint8, shape (L, L)
        Copies of the lattice arrays.
    """

    n_injected: int
    step: int
    cells: np.ndarray
    flags: np.ndarray
