"""All numba JIT options (for ``numba.jit``) of the simulator, in one place.

``cache=True`` keeps compiled kernels on disk between runs; ``nogil=True`` lets threads run
samples side by side. Kernels are deterministic single-threaded loops (no ``parallel``), so
results never depend on the numba thread count.
"""

from __future__ import annotations

from typing import TypedDict

__all__ = ["JIT"]


class _JitOptions(TypedDict):
    """The keyword arguments passed to ``numba.jit`` (typed, so ``jit(**JIT)`` type-checks)."""

    nopython: bool
    cache: bool
    nogil: bool


JIT: _JitOptions = dict(nopython=True, cache=True, nogil=True)
