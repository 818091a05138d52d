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

``JIT_PHASE`` adds ``inline="always"`` for the phase helpers of the fast kernel, which ``_run``
calls once per step: numba passes a tuple of arrays as its flattened members (seven words
per array, about 220 for the kernel's three tuples), so each call copied them; inlined, a
paper-size sample ran 15-20 % faster (measured back to back: 0.92 s against 1.08 s), and
compiling was not slower (7.5 s against 8.7 s cold, same run).
"""

from __future__ import annotations

from typing import Any

__all__ = ["JIT", "JIT_INNER", "JIT_PHASE"]

#: Keyword arguments of ``numba.jit`` for every kernel. A plain dict: numba's type stubs do
#: not list ``_nrt``, so a TypedDict of these keys would not match any ``jit`` overload.
JIT: dict[str, Any] = dict(nopython=True, cache=True, nogil=True, _nrt=False)

#: For kernels called only from other kernels: no CPython wrapper is generated (unboxing the
#: kernels' tuples of arrays from Python objects is most of the code numba would compile).
JIT_INNER: dict[str, Any] = dict(JIT, no_cpython_wrapper=True)

#: For the fast kernel's phase helpers (called once per step by ``_run``): inlined into it.
JIT_PHASE: dict[str, Any] = dict(JIT_INNER, inline="always")
