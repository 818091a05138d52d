"""All numba JIT options (for ``numba.jit``) of the simulator, in one place.

``cache=True`` keeps compiled kernels on disk between runs (next to the sources, or under
``NUMBA_CACHE_DIR``); ``nogil=True`` lets threads run samples side by side. Kernels are
deterministic single-threaded loops (no ``parallel``), so results never depend on the numba
thread count.

``_nrt=False`` compiles without numba's reference-counted runtime. The fast kernel is a loop
over phase helpers that receive tuples of arrays; with the runtime on, every call increfs
and decrefs each array of those tuples (atomic operations), which more than doubled the run
time of a paper-size sample (measured: 4.1 s against 1.5 s). No kernel allocates an array
(the caller passes all scratch arrays), so the runtime is not needed; a kernel that did
allocate would fail to compile, loudly.

``JIT_INNER`` adds ``no_cpython_wrapper=True`` for kernels that only other kernels call: their
Python entry points (which unbox tuples of arrays) were most of the cold compile time.
"""

from __future__ import annotations

from typing import Any

__all__ = ["JIT", "JIT_INNER"]

#: Keyword arguments of ``numba.jit`` for every kernel. A plain dict: numba's type stubs do
#: not list ``_nrt``, so a TypedDict of these keys would not match any ``jit`` overload.
JIT: dict[str, Any] = dict(nopython=True, cache=True, nogil=True, _nrt=False)

#: For kernels called only from other kernels: no CPython wrapper is generated (unboxing the
#: kernels' tuples of arrays from Python objects is most of the code numba would compile).
JIT_INNER: dict[str, Any] = dict(JIT, no_cpython_wrapper=True)
