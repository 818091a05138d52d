"""The ``analyze`` run: a ``profiles`` run, then :func:`pileimg.analysis.analyze`, written out.

Adds to the ``profiles`` outputs ``alignment.csv``, ``profiles_aligned.csv``, ``fit.json``
(``FitResult.summary()``: the chosen model, ci95 = total budget, ``selection``),
``fit_dry.json`` and ``fit_wet.json`` (``auto``), ``deviation.csv`` and ``residuals.csv``.
Stages, besides those of :mod:`pileimg.runs.profiles`:

==============  =====================================================================
stage           runs when
==============  =====================================================================
common-axis     x measured from the median apex of all frames for the alignment diagnostic
align           at least 2 frames
average         always (after the fit, which gives gamma and h_m)
edge-spread     up to 3 frames extracted again with the other sub-pixel methods, with the run's
                calibration (error budget)
outliers        points lie more than 10 robust sigma from the wet fit (dropped)
fit             both models with error budgets and the dry/wet verdict (``--model auto``)
budget-frames   a sample has more than 200 frames: its budget is measured on every k-th frame
                (:func:`pileimg.fit.budget.thin_frames`)
==============  =====================================================================
"""

from __future__ import annotations

import dataclasses
import logging
import time as _time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from pileimg.analysis import EDGE_FRAMES, EDGE_METHODS, Analysis, analysis_systematics, analyze, base_line_sigma
from pileimg.errors import InputError
from pileimg.extraction import ExtractOptions, extract_profiles, profile_table
from pileimg.fit.uncertainty import Systematics
from pileimg.fit.terms import edge_method_spread
from pileimg.io.atomic import write_json_atomic
from pileimg.io.frames import Frame, FrameReader, FrameSelection
from pileimg.io.tables import write_profiles, write_table
from pileimg.profiles import ProfileTable
from pileimg.progress import Progress
from pileimg.provenance import RunRecord
from pileimg.runs.profiles import ProfilesRun, record_stages, run_profiles, spread, timed_progress
from pileimg.scene import Scene

__all__ = ["AnalyzeRun", "run_analyze", "with_edge_spread", "edge_frames", "EDGE_CANDIDATES"]

log = logging.getLogger(__name__)

#: Frames the profiles run keeps while decoding, for the edge spread (more than it uses: some may
#: show no heap); the video is not decoded again.
EDGE_CANDIDATES = 7


@dataclass(frozen=True, eq=False)
class AnalyzeRun:
    """What :func:`run_analyze` did: the analysis and the profiles run it analysed.

    ``run["fit"]`` and the other keys of the dict this used to be (``fits``, ``alignment``,
    ``aligned``, ``deviation``, ``fit_warnings``, ``profiles_run``) still read.

    Attributes
    ----------
    analysis : Analysis
        Alignment, fits, deviation and selection (:func:`pileimg.analysis.analyze`).
    profiles_run : ProfilesRun
        The profiles run analysed (:func:`~pileimg.runs.profiles.run_profiles`).
    """

    analysis: Analysis
    profiles_run: ProfilesRun

    @property
    def fit(self) -> Any:
        """The chosen fit (``fit`` of :class:`pileimg.analysis.Analysis`)."""
        return self.analysis.fit

    def __getitem__(self, key: str) -> Any:
        if key == "profiles_run":
            return self.profiles_run
        if key == "fit_warnings":
            return list(self.analysis.fit_warnings)
        if key in ("fit", "fits", "alignment", "aligned", "deviation"):
            return getattr(self.analysis, key)
        raise KeyError(key)


def edge_frames(frames: pd.DataFrame, n: int = EDGE_FRAMES) -> list[int]:
    """Up to *n* analysed frames, spread evenly over the run.

    Parameters
    ----------
    frames : DataFrame
        ``frames.csv`` (columns frame, status).
    n : int
        Frames wanted.

    Returns
    -------
    list of int
        Frame indices, ascending.
    """
    return spread(sorted({int(f) for f in frames[frames["status"] == "ok"]["frame"]}), n)


def _edge_frames_of(source: str | Path, pr: ProfilesRun) -> tuple[list[int], list[Frame]]:
    """The frames of the edge spread: analysed frames the run kept, else read again in one pass."""
    ok = {int(f) for f in pr.frames[pr.frames["status"] == "ok"]["frame"]}
    kept = [k for k in sorted(pr.kept_frames) if k in ok]
    if kept:
        pick = spread(kept, EDGE_FRAMES)
        return pick, [f for k in pick for f in pr.kept_frames[k]]
    pick = edge_frames(pr.frames)
    cal = pr.calibration
    assert cal is not None
    reader = FrameReader(source, start=pick[0], stop=pick[-1] + 1, fields=cal.fields, gray=True)
    wanted = set(pick)
    return pick, [f for f in reader if f.index in wanted]


def with_edge_spread(source: str | Path, scene: Scene, options: ExtractOptions, pr: ProfilesRun,
                     systematics: Systematics, record: RunRecord) -> Systematics:
    """Add the spread between sub-pixel edge methods to the systematics.

    Up to :data:`pileimg.analysis.EDGE_FRAMES` analysed frames spread over the run (those the
    profiles run kept while decoding, ``pr.kept_frames``; else :func:`edge_frames`, read again in
    one pass) are extracted with each of :data:`pileimg.analysis.EDGE_METHODS` with the run's own
    calibration (``pr.calibration``: the same base, tilt and fields for all methods), then fitted
    with each (:func:`pileimg.fit.terms.edge_method_spread`).

    Parameters
    ----------
    source : str or path
        The run's input.
    scene : Scene
        The run's scene.
    options : ExtractOptions
        The run's options (its ``method`` is the reference).
    pr : ProfilesRun
        The run (its frames table, profile table and calibration).
    systematics : Systematics
        The run's systematics (:func:`pileimg.analysis.analysis_systematics`).
    record : RunRecord
        Gets the ``edge-spread`` stage.

    Returns
    -------
    Systematics
        With ``edge_method`` and ``edge_note`` set (unchanged when fewer than two methods gave profiles).
    """
    if pr.table is None or pr.calibration is None or not edge_frames(pr.frames):
        record.skipped("edge-spread", "no analysed frame")
        return systematics
    t0 = _time.perf_counter()
    cal = pr.calibration
    pick, frames = _edge_frames_of(source, pr)
    tables: dict[str, ProfileTable] = {}
    for method in EDGE_METHODS:
        opts = dataclasses.replace(options, method=method)
        t = profile_table(extract_profiles(frames, scene, cal, options=opts), sample=pr.sample, meta=pr.table.meta)
        if t is not None:
            tables[method] = t
        else:
            log.info("edge spread: %s gave no profiles on frame(s) %s", method, pick)
    if len(tables) < 2:
        record.skipped("edge-spread", "fewer than two sub-pixel methods gave profiles")
        return systematics
    spread, methods = edge_method_spread(tables, reference=options.method, hmin=systematics.hmin,
                                         grain_size=scene.material.grain_size_cm)
    note = f"median |change| of the fit when the sub-pixel method {methods}, on frame(s) {', '.join(map(str, pick))}"
    record.ran("edge-spread", f"{note} ({_time.perf_counter() - t0:.2g} s)")
    return dataclasses.replace(systematics, edge_method=spread, edge_note=note)


def _write_analysis(res: Analysis, out: Path, model: str, record: RunRecord) -> None:
    """The analysis's tables and fits into *out*, listed in the record."""
    write_table(res.alignment, out / "alignment.csv", meta={"units": {"shift_cm": "cm", "residual_rms_cm": "cm"},
                                                            "sign": "shift = displacement from the reference "
                                                                    "(first) frame, positive away from the axis"})
    write_profiles(res.aligned, out / "profiles_aligned.csv")
    write_table(res.deviation, out / "deviation.csv", meta={"units": {"h": "cm", "mean": "cm", "std": "cm"}})
    write_json_atomic(out / "fit.json", res.fit.summary())
    fit_files = ["fit.json"]
    if model == "auto":
        for name, f in res.fits.items():
            write_json_atomic(out / f"fit_{name}.json", f.summary())
            fit_files.append(f"fit_{name}.json")
    record.extra["selection"] = res.selection
    write_table(res.fit.residual_table(), out / "residuals.csv", meta={"units": {"h": "cm", "residual": "cm"}})
    record.extra["fit_warnings"] = list(res.fit_warnings)
    record.extra["outputs"] = sorted({*record.extra.get("outputs", []), "alignment.csv", "profiles_aligned.csv",
                                      "deviation.csv", *fit_files, "residuals.csv"})


def run_analyze(
    source: str | Path,
    scene: Scene,
    out_dir: str | Path,
    *,
    options: ExtractOptions | None = None,
    model: str = "auto",
    bin_width: float | None = None,
    progress: Progress | None = None,
    resume: bool = False,
    checkpoint_every: int | None = None,
    frames: FrameSelection | None = None,
    workers: int | None = None,
) -> AnalyzeRun:
    """:func:`~pileimg.runs.profiles.run_profiles` plus :func:`pileimg.analysis.analyze`, written to *out_dir*.

    The budget's systematics come from the run (:func:`pileimg.analysis.analysis_systematics`):
    the base line's uncertainty, the scene's ``px_per_cm_rel_uncertainty``, the h-window's lower
    end (fitted from :data:`pileimg.analysis.FIT_HMIN_PX` above the base; 6 px higher tried) and the
    spread between sub-pixel methods (:func:`with_edge_spread`).

    Parameters
    ----------
    source : str or path
        Video, image, image directory or multi-page TIFF.
    scene : Scene
        Scale, brightness, region of interest, base and sides of the input.
    out_dir : str or path
        The run directory.
    options : ExtractOptions, optional
        Sub-pixel method, h_min, apex method.
    model : {"auto", "dry", "wet"}
        Tail model (``"auto"``: chosen by :func:`pileimg.fit.select.select_model`).
    bin_width : float, optional
        Bin width of δ(h) (cm).
    progress : callable, optional
        ``progress(stage, done, total)`` (:mod:`pileimg.progress`): the stages of
        :func:`~pileimg.runs.profiles.run_profiles` and of :func:`pileimg.analysis.analyze`
        (``"fit"``, ...). The wall time of each reported stage goes into ``run.json``'s
        ``timings_s``, with ``edge-spread``, ``analyze`` (edge spread and fit) and ``write outputs``.
    resume : bool
        Continue an interrupted run from its checkpoint (same input, scene and options).
    checkpoint_every : int, optional
        Frames per checkpoint part; default: a part about every 30 s.
    frames : FrameSelection, optional
        The frames read (default: all).
    workers : int, optional
        Processes extracting chunks of frames (default: one per core for a long input).

    Returns
    -------
    AnalyzeRun
        The analysis and the profiles run.
    """
    record = RunRecord(command="analyze", parameters={"model": model, "bin_width": bin_width})
    pr = run_profiles(source, scene, out_dir, options=options, frames=frames, command="analyze", keep_table=True,
                      progress=progress, record=record, write_record=False, resume=resume,
                      checkpoint_every=checkpoint_every, workers=workers, keep_frames=EDGE_CANDIDATES)
    out = Path(out_dir)
    if pr.table is None:
        raise InputError(f"{source}: no profile points above h_min in any frame")
    with record.timer.stage("analyze"):
        apex = pr.frames[pr.frames["status"] == "ok"][["time", "apex_u_cm"]]
        base = record.extra.get("base")
        systematics = analysis_systematics(scene, base)
        if base is not None:
            base["sigma_px_used"] = base_line_sigma(base)[0]
        with record.timer.stage("edge-spread"):
            systematics = with_edge_spread(source, scene, options or ExtractOptions(), pr, systematics, record)
        record.extra.setdefault("budget", {})["systematics"] = systematics.to_dict()
        res = analyze(pr.table, model=model, bin_width=bin_width, grain_size=scene.material.grain_size_cm,
                      apex=apex, systematics=systematics, progress=timed_progress(record, progress))
        record_stages(record, res.stages)
    with record.timer.stage("write outputs"):
        _write_analysis(res, out, model, record)
    record.write(out)
    return AnalyzeRun(res, pr)
