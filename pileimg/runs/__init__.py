"""The layer that writes: run directories, their ``run.json`` and checkpoints.

The library computes (``pileimg.fit``, ``pileimg.compare``, ``pileimg.average`` ...);
each module here runs a command's computation and writes its outputs:
:mod:`pileimg.runs.compare` (``pileimg compare``), :mod:`pileimg.runs.demo`
(``pileimg demo``) and :mod:`pileimg.runs.bench` (``pileimg bench``).

Import the modules themselves (``from pileimg.runs.compare import compare_run_dirs``):
this package imports none of them, so that loading one does not load the others.
"""

from __future__ import annotations

__all__ = ["bench", "compare", "demo"]
