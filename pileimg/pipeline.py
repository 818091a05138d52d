"""Former home of the image pipeline; its names now live in the modules below.

=======================================  ==============================================
computation (nothing written)            :mod:`pileimg.calibration` (``calibrate``),
                                         :mod:`pileimg.extraction` (``extract_profiles``,
                                         ``ExtractOptions``, ``FrameResult``),
                                         :mod:`pileimg.analysis` (``analyze``,
                                         ``analysis_systematics``)
runs (run directories, checkpoints)      :mod:`pileimg.runs.profiles` (``run_profiles``),
                                         :mod:`pileimg.runs.analyze` (``run_analyze``,
                                         ``with_edge_spread``)
=======================================  ==============================================

The names are re-exported here so that callers not yet moved keep working.
"""

from __future__ import annotations

from pileimg.analysis import (EDGE_FRAMES, EDGE_METHODS, HMIN_ALTERNATIVES_PX, HMIN_PX, RMS_LIMIT_PX,
                              SCENE_BASE_SIGMA_PX, analysis_systematics)
from pileimg.extraction import ExtractOptions, FrameResult
from pileimg.runs.analyze import run_analyze, with_edge_spread
from pileimg.runs.profiles import FRAME_COLUMNS, SURFACE_COLUMNS, ProfilesRun, drop_summary, run_profiles

__all__ = ["ExtractOptions", "FrameResult", "ProfilesRun", "run_profiles", "run_analyze", "analysis_systematics",
           "with_edge_spread", "drop_summary", "SURFACE_COLUMNS", "FRAME_COLUMNS", "EDGE_METHODS", "EDGE_FRAMES",
           "HMIN_PX", "HMIN_ALTERNATIVES_PX", "RMS_LIMIT_PX", "SCENE_BASE_SIGMA_PX"]
