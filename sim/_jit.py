"""All numba JIT options (for ``numba.jit``) of the simulator, in one place.

``cache=True`` keeps compiled kernels on disk between runs; ``nogil=True`` lets threads run
samples side by side. Kernels are deterministic single-threaded loops (no ``parallel``), so
results never depend on the numba thread count.
"""

from __future__ import annotations

__all__ = ["JIT"]

JIT: dict[str, object] = dict(nopython=True, cache=True, nogil=True)
