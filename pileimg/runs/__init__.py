"""Runs that write: run directories, provenance (``run.json``) and checkpoints.

The computation lives in :mod:`pileimg.calibration`, :mod:`pileimg.extraction` and
:mod:`pileimg.analysis`; a run here is a short loop over them plus a writer.

* :mod:`pileimg.runs.profiles`: ``profiles`` (frames -> surface, profiles, frames tables);
* :mod:`pileimg.runs.analyze`: ``analyze`` (profiles, then fit, budget, deviation, alignment);
* :mod:`pileimg.runs.batch`: many inputs at once, in parallel.

Reading run directories back (for reports and ``compare``) is :mod:`pileimg.io.rundir`'s job;
the low-level atomic writes are :mod:`pileimg.io.atomic`'s and :mod:`pileimg.io.tables`'.
"""

from __future__ import annotations

__all__ = ["profiles", "analyze", "batch"]
