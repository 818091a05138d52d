"""The layer that writes: run directories, their ``run.json`` and checkpoints.

The computation lives in :mod:`pileimg.calibration`, :mod:`pileimg.extraction`,
:mod:`pileimg.analysis`, :mod:`pileimg.fit`, :mod:`pileimg.compare` and :mod:`sim`; a run
here is a short loop over them plus a writer:

* :mod:`pileimg.runs.profiles`: ``profiles`` (frames -> surface, profiles, frames tables);
* :mod:`pileimg.runs.analyze`: ``analyze`` (profiles, then fit, budget, deviation, alignment);
* :mod:`pileimg.runs.fit`: ``fit`` (a profile table's tail fit and its ``fit.json``);
* :mod:`pileimg.runs.batch`: many inputs at once, in parallel;
* :mod:`pileimg.runs.simulation`: ``simulate`` (an ensemble, its profiles, fit and lattice snapshots);
* :mod:`pileimg.runs.compare` (``pileimg compare``), :mod:`pileimg.runs.demo`
  (``pileimg demo``) and :mod:`pileimg.runs.bench` (``pileimg bench``).

Reading run directories back (for reports and ``compare``) is :mod:`pileimg.io.rundir`'s job;
the low-level atomic writes are :mod:`pileimg.io.atomic`'s and :mod:`pileimg.io.tables`'.
Import the modules themselves (``from pileimg.runs.compare import compare_run_dirs``):
this package imports none of them, so that loading one does not load the others.
"""

from __future__ import annotations

__all__ = ["analyze", "batch", "bench", "compare", "demo", "fit", "profiles", "simulation"]
