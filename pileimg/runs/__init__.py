"""Runs that write: run directories, provenance (``run.json``) and checkpoints.

The computation lives in :mod:`pileimg.calibration`, :mod:`pileimg.extraction` and
:mod:`pileimg.analysis`; a run here is a short loop over them plus a writer.

* :mod:`pileimg.runs.profiles`: ``profiles`` (frames -> surface, profiles, frames tables);
* :mod:`pileimg.runs.analyze`: ``analyze`` (profiles, then fit, budget, deviation, alignment);
* :mod:`pileimg.runs.batch`: many inputs at once, in parallel.
"""

from __future__ import annotations

__all__ = ["profiles", "analyze", "batch"]
