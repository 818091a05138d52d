"""One BLAS thread for the fit's tall-skinny algebra.

The fit and its budget multiply ``n x k`` by ``k x k`` matrices (``k <= 4``, ``n`` up to millions):
memory-bound work that BLAS threads do not speed up, and that they slow down many times over
when the cores are busy (measured: 0.14 s against 0.006 s for one ``272 584 x 3`` product on a
loaded 2-core machine). threadpoolctl holds BLAS at one thread for the block and restores it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

__all__ = ["single_blas_thread"]


@contextlib.contextmanager
def single_blas_thread() -> Iterator[None]:
    """Hold BLAS at one thread inside the block (restored afterwards).

    Yields
    ------
    None
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
