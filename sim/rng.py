"""Counter-based random numbers: a uniform double as a pure function of (seed, step, site, purpose).

No generator state exists, so the numbers do not depend on the order in which sites are
visited, on how a run is split into chunks, or on threads. The hash chains the SplitMix64
finaliser (Steele, Lea & Flood 2014) over the four 64-bit words::

    h = mix(seed ^ K0); h = mix(h ^ (step + K1)); h = mix(h ^ (site + K2)); h = mix(h ^ (purpose + K3))
    u = (h >> 11) * 2**-53            # in [0, 1), 53 random bits

This module holds the plain twins (Python ints, and numpy ``uint64`` arrays); the numba twin is
``sim.kernels.rng_uniform``. Tests check all three agree bit for bit.

``purpose`` tells apart the numbers one site uses in one step; see the ``P_*`` constants.
"""

from __future__ import annotations

import numbers

import numpy as np

from sim.errors import InputError
from sim._bits import P_BLOCK, P_COLLIDE, P_GRAVITY, P_PLATE, P_REDIST, P_STEER  # purposes: one definition

__all__ = [
    "uniform",
    "uniform_array",
    "mix64",
    "check_seed",
    "seed_from_sequence",
    "redistribution_purpose",
    "block_purpose",
    "P_GRAVITY",
    "P_STEER",
    "P_COLLIDE",
    "P_PLATE",
    "P_REDIST",
    "P_BLOCK",
]

MASK64 = (1 << 64) - 1
K0 = 0x9E3779B97F4A7C15
K1 = 0xD1B54A32D192ED03
K2 = 0x8CB92BA72F3D8DD7
K3 = 0xF1357AEA2E62A9C5
M1 = 0xBF58476D1CE4E5B9
M2 = 0x94D049BB133111EB
INV53 = 2.0**-53



def redistribution_purpose(extra: int, hop: int) -> int:
    """Purpose of hop *hop* of the *extra*-th extra particle released from a site (extra < 16).

    Parameters
    ----------
    extra : int
        Number of the extra at its site (< 16).
    hop : int
        Hop of its walk (from 0).

    Returns
    -------
    int
    """
    return P_REDIST + ((extra + 16 * hop) << 8)


def block_purpose(extra: int) -> int:
    """Purpose of the wet-sand blocking draw of the *extra*-th extra particle of a site.

    Parameters
    ----------
    extra : int
        Number of the extra at its site.

    Returns
    -------
    int
    """
    return P_BLOCK + (extra << 8)


def mix64(z: int) -> int:
    """SplitMix64 finaliser of a 64-bit integer (plain Python).

    Parameters
    ----------
    z : int
        Taken modulo 2**64.

    Returns
    -------
    int
        In [0, 2**64).
    """
    z &= MASK64
    z = ((z ^ (z >> 30)) * M1) & MASK64
    z = ((z ^ (z >> 27)) * M2) & MASK64
    return z ^ (z >> 31)


def uniform(seed: int, step: int, site: int, purpose: int) -> float:
    """The uniform double in [0, 1) for (seed, step, site, purpose); plain Python twin.

    Parameters
    ----------
    seed : int
        Root seed, in [0, 2**64).
    step, site, purpose : int
        Step number, flat site index, purpose code (``sim._bits.P_*``).

    Returns
    -------
    float
        In [0, 1), a multiple of 2**-53.
    """
    h = mix64(seed ^ K0)
    h = mix64(h ^ ((step + K1) & MASK64))
    h = mix64(h ^ ((site + K2) & MASK64))
    h = mix64(h ^ ((purpose + K3) & MASK64))
    return (h >> 11) * INV53


def _mix64_array(z: np.ndarray) -> np.ndarray:
    z = (z ^ (z >> np.uint64(30))) * np.uint64(M1)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(M2)
    return z ^ (z >> np.uint64(31))


def uniform_array(seed: int, step: int, sites: np.ndarray, purpose: int | np.ndarray) -> np.ndarray:
    """Vectorised twin of :func:`uniform`: float64 array shaped like ``sites`` (and ``purpose``).

    Parameters
    ----------
    seed : int
        Root seed.
    step : int
        Step number.
    sites : ndarray of int
        Flat site indices.
    purpose : int or ndarray of int
        Purpose code(s), broadcast with *sites*.

    Returns
    -------
    ndarray of float64
    """
    with np.errstate(over="ignore"):
        h = np.uint64(mix64(seed ^ K0))
        h = np.uint64(mix64(int(h) ^ ((step + K1) & MASK64)))
        s = np.asarray(sites).astype(np.uint64) + np.uint64(K2)
        z = _mix64_array(h ^ s)
        pur = np.asarray(purpose).astype(np.uint64) + np.uint64(K3)
        z = _mix64_array(z ^ pur)
    return (z >> np.uint64(11)).astype(np.float64) * INV53


def check_seed(seed: object) -> int:
    """Return *seed* as a Python int in [0, 2**64); anything else is an :class:`InputError`.

    Parameters
    ----------
    seed : object
        The seed to check (an integer, numpy integers included).

    Returns
    -------
    int
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise InputError(f"seed must be an integer in [0, 2**64), got {seed!r}")
    value = int(seed)
    if not 0 <= value <= MASK64:
        raise InputError(f"seed must be an integer in [0, 2**64), got {value}")
    return value


def seed_from_sequence(ss: np.random.SeedSequence) -> int:
    """A 64-bit seed for this generator from a ``SeedSequence`` (e.g. one of ``.spawn(M)``).

    Parameters
    ----------
    ss : numpy.random.SeedSequence
        The sequence to draw the seed from; the same sequence always gives the same seed.

    Returns
    -------
    int
        In [0, 2**64).
    """
    return int(ss.generate_state(1, np.uint64)[0])
