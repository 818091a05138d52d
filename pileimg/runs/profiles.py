"""The ``profiles`` run: an input's frames through :func:`~pileimg.calibration.calibrate` and
:func:`~pileimg.extraction.extract_profiles` into a run directory.

Writes ``surface.csv`` (frame, column, y_px, valid [, field]), ``profiles.csv`` (the shared
profile table, cm; time in frames), ``frames.csv`` (per-frame status, apex and edge flag),
``frame.png`` (the first analysed frame) and ``run.json``. Stages and when they run:

============  =====================================================================
stage         runs when
============  =====================================================================
deinterlace   the scene sets ``interlaced = true``; or, with the key absent, the container flags the
              stream interlaced, else the fields' surfaces comb (each frame analysed as two fields,
              timed in capture order: :func:`pileimg.fields.field_time`)
background    the scene names a ``background`` image (subtracted from every frame)
roi           the scene gives a ``roi``
base          always: from ``base_y_px``, else detected once on whole frames (background image, else the
              first frames with a heap on a visible plate, :func:`pileimg.calibration.detect_base_on`) and
              carried to the fields; when no frame shows a plate the run stops (give ``base_y_px``)
tilt          the base is measurably tilted (:func:`pileimg.geometry.BaseLine.measurably_tilted`)
side:left     ``sides`` lists it (default: right only)
side:right    ``sides`` lists it (default)
resume        ``--resume`` and a checkpoint of the same input, scene and options in ``DIR/.partial``
============  =====================================================================

Frames are read one at a time (:class:`pileimg.io.frames.FrameReader`) and the results
streamed to checkpoint parts under ``DIR/.partial`` (a writer concern: the computation knows
nothing of it), merged into the outputs at the end, so memory does not grow with the length
of the input. A frame in which no heap is found is reported and skipped; a heap touching the
edge of the region of interest is flagged per frame.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import shutil
import time as _time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg.calibration import Calibration, StageDecision, calibrate, load_background
from pileimg.checks import COUNT
from pileimg.errors import InputError, NoHeapError
from pileimg.extraction import ExtractOptions, FrameResult, extract_profiles
from pileimg.geometry import BaseLine
from pileimg.io.files import input_fingerprint
from pileimg.io.frames import Frame, FrameReader, write_frames
from pileimg.io.outdir import check_resumable
from pileimg.io.tables import CsvTableWriter, read_table, write_table
from pileimg.profiles import COLUMNS, ProfileTable
from pileimg.provenance import RunRecord
from pileimg.scene import Scene

__all__ = ["ProfilesRun", "run_profiles", "calibrate_input", "record_stages", "drop_summary",
           "SURFACE_COLUMNS", "FRAME_COLUMNS"]

log = logging.getLogger(__name__)

SURFACE_COLUMNS = ("frame", "column", "y_px", "valid")
FRAME_COLUMNS = ("frame", "field", "time", "status", "reason", "n_valid", "apex_u_cm", "h_apex_cm", "touches_edge")
_PARTS_DIR = ".partial"  # checkpoint parts of an unfinished run
_RESTORED = " (restored from the checkpoint)"


@dataclass
class ProfilesRun:
    """Summary of :func:`run_profiles`.

    Attributes
    ----------
    out_dir : Path
        The run directory.
    sample : str
        The input's name (stem), the profile table's ``sample``.
    n_frames, n_ok, n_skipped, n_touching : int
        Frames (fields) selected, giving profiles, skipped, with the heap at the roi's edge.
    table : ProfileTable or None
        The profiles (cm) with ``keep_table``.
    frames : DataFrame
        ``frames.csv``.
    record : RunRecord
        The run's record (``run.json``).
    truncated : bool
        The video ended early (damaged).
    last_good_index : int or None
        The last decoded frame of a truncated video.
    calibration : Calibration
        The run's base, tilt, pivot and fields.
    """

    out_dir: Path
    sample: str
    n_frames: int
    n_ok: int
    n_skipped: int
    n_touching: int
    table: ProfileTable | None
    frames: pd.DataFrame
    record: RunRecord
    truncated: bool = False
    last_good_index: int | None = None
    calibration: Calibration | None = None


def record_stages(record: RunRecord, stages: Iterable[StageDecision]) -> None:
    """Copy stage decisions into *record* (they were logged when decided).

    Parameters
    ----------
    record : RunRecord
        The run's record.
    stages : iterable of StageDecision
        Decisions to copy (:class:`pileimg.calibration.StageDecision`).
    """
    for s in stages:
        (record.ran if s.ran else record.skipped)(s.name, s.why)


def calibrate_input(source: str | Path, scene: Scene, options: ExtractOptions) -> Calibration:
    """:func:`~pileimg.calibration.calibrate` on the selected whole frames of *source*, with its container's facts.

    Parameters
    ----------
    source : str or path
        Video, image, image directory or multi-page TIFF.
    scene : Scene
        Scale, brightness, region of interest, base and field settings.
    options : ExtractOptions
        Its frame selection picks the frames read.

    Returns
    -------
    Calibration
        ``info`` starts with the input's ``kind``.
    """
    from pileimg.io.container import probe_container

    background = load_background(scene)
    reader = FrameReader(source, start=options.start, stop=options.stop, step=options.step, fields=False, gray=True)
    cinfo = None
    if reader.kind == "video":
        try:
            cinfo = probe_container(source)
        except (InputError, ImportError) as exc:
            log.warning("%s: container not readable by PyAV (%s): field order, aspect and rate unknown", source, exc)
    cal = calibrate(reader, scene, options=options, container=cinfo, background=background, source=str(source))
    return dataclasses.replace(cal, info={"kind": reader.kind, **cal.info})


def _surface_rows(res: FrameResult, interlaced: bool) -> pd.DataFrame:
    s = res.surface
    assert s is not None
    sd = {"frame": np.full(s.columns.size, res.frame), "column": s.columns, "y_px": s.y,
          "valid": s.valid.astype(np.int8)}
    if interlaced:
        sd["field"] = np.full(s.columns.size, res.field)
    return pd.DataFrame(sd)


def _base_state(base: BaseLine, why: str) -> dict[str, Any]:
    """The base as the checkpoint's state keeps it (JSON: NaN as None)."""
    d = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(base).items()}
    return {**d, "slope_ci": list(base.slope_ci), "why": why}


def _base_of_state(b: dict[str, Any]) -> BaseLine:
    """The base back from :func:`_base_state` (all its fields, its stderr too)."""
    names = {f.name for f in dataclasses.fields(BaseLine)}
    kw: dict[str, Any] = {k: (float("nan") if v is None else v) for k, v in b.items() if k in names}
    return BaseLine(**{**kw, "slope_ci": tuple(b["slope_ci"])})


class _Checkpoint:
    """Numbered part files under ``DIR/.partial`` with a state table after each part.

    ``--resume`` continues after the last part (decoding sequentially up to it, no seeking).
    """

    def __init__(self, out: Path, fingerprint: dict[str, Any], surf_cols: list[str]) -> None:
        self.parts = out / _PARTS_DIR
        self.fingerprint = json.loads(json.dumps(fingerprint, default=str))
        self.surf_cols = surf_cols
        self.n_parts = 0
        self.done_key: tuple[int, int] | None = None
        self.first_image = False
        self.s_buf: list[pd.DataFrame] = []
        self.p_buf: list[pd.DataFrame] = []
        self.f_buf: list[dict[str, Any]] = []

    def open(self, resume: bool, source: str | Path, scene: Scene, cal: Calibration,
             options: ExtractOptions) -> tuple[Calibration, StageDecision | None]:
        """Start afresh, or (``resume``) restore the state of the last part; the calibration restored too."""
        parts = self.parts
        if not (resume and (parts / "state.csv").is_file()):
            if parts.exists():
                shutil.rmtree(parts)
            parts.mkdir(parents=True, exist_ok=True)
            return cal, None
        _, state = read_table(parts / "state.csv")
        check_resumable(state.get("fingerprint"), self.fingerprint, source, parts)
        if state.get("fingerprint") != self.fingerprint:
            raise InputError(f"{parts}: the checkpoint is for another input, scene or options "
                             "(run without --resume to start again)")
        self.n_parts = int(state["n_parts"])
        self.done_key = (int(state["done"][0]), int(state["done"][1])) if state["done"] is not None else None
        self.first_image = bool(state["first_image"])
        if state["base"] is not None:
            b = state["base"]
            why = str(b["why"]).removesuffix(_RESTORED) + _RESTORED
            cal = cal.with_base(_base_of_state(b), why, scene,
                                tilt_threshold_deg=options.tilt_threshold_deg)
            cal = dataclasses.replace(cal, pivot_column=state["pivot_column"])
        log.info("resuming after frame %s (%d parts)", self.done_key, self.n_parts)
        return cal, StageDecision("resume", True, f"continued after frame {self.done_key} from {self.n_parts} "
                                          "checkpoint part(s)")

    def pending(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        """The frames not yet in a part."""
        for frame in frames:
            if self.done_key is None or (frame.index, -1 if frame.field is None else frame.field) > self.done_key:
                yield frame

    def add(self, res: FrameResult, sample: str, interlaced: bool) -> None:
        self.f_buf.append(res.row())
        if res.ok:
            self.s_buf.append(_surface_rows(res, interlaced))
            self.p_buf.extend(res.profile_rows(sample))

    def flush(self, last_key: tuple[int, int], cal: Calibration) -> None:
        """Write the buffered results as the next part, then the state."""
        if not self.f_buf:
            return
        tag = f"{self.n_parts:05d}"
        parts = self.parts
        write_table(pd.concat(self.s_buf, ignore_index=True) if self.s_buf else pd.DataFrame(columns=self.surf_cols),
                    parts / f"surface_{tag}.csv")
        write_table(pd.concat(self.p_buf, ignore_index=True) if self.p_buf else pd.DataFrame(columns=list(COLUMNS)),
                    parts / f"profiles_{tag}.csv")
        write_table(pd.DataFrame(self.f_buf, columns=list(FRAME_COLUMNS)), parts / f"frames_{tag}.csv")
        self.n_parts += 1
        write_table(pd.DataFrame({"n_parts": [self.n_parts]}), parts / "state.csv", meta={
            "fingerprint": self.fingerprint, "n_parts": self.n_parts, "done": list(last_key),
            "first_image": self.first_image, "pivot_column": cal.pivot_column,
            "base": _base_state(cal.base, cal.base_why),
        })
        self.s_buf.clear()
        self.p_buf.clear()
        self.f_buf.clear()

    def merge(self, out: Path, meta: dict[str, dict[str, Any]], keep: bool) -> tuple[pd.DataFrame, list[pd.DataFrame]]:
        """The parts merged into ``surface.csv`` and ``profiles.csv`` (one part in memory at a time);
        the frames table and (``keep``) the profile parts."""
        kept: list[pd.DataFrame] = []
        frame_parts: list[pd.DataFrame] = []
        with (
            CsvTableWriter(out / "surface.csv", columns=self.surf_cols, meta=meta["surface"]) as sw,
            CsvTableWriter(out / "profiles.csv", columns=list(COLUMNS), meta=meta["profiles"]) as pw,
        ):
            for k in range(self.n_parts):
                tag = f"{k:05d}"
                sw.write(read_table(self.parts / f"surface_{tag}.csv")[0])
                pdf, _ = read_table(self.parts / f"profiles_{tag}.csv")
                pw.write(pdf)
                if keep and len(pdf):
                    kept.append(pdf)
                frame_parts.append(read_table(self.parts / f"frames_{tag}.csv")[0])
        frames_df = (pd.concat(frame_parts, ignore_index=True) if frame_parts
                     else pd.DataFrame(columns=list(FRAME_COLUMNS)))
        return frames_df, kept


class _FirstImage:
    """``frame.png``: the first analysed frame (its two fields woven back together for interlaced input)."""

    def __init__(self, out: Path, written: bool) -> None:
        self.out, self.written = out, written
        self.pending_field0: np.ndarray | None = None

    def offer(self, res: FrameResult) -> None:
        if self.written or not res.ok or res.image is None:
            return
        img: np.ndarray | None = res.image
        if res.field == 0:
            self.pending_field0, img = res.image, None
        elif res.field == 1:
            f0 = self.pending_field0
            if f0 is not None and f0.shape[1] == res.image.shape[1]:
                full = np.empty((f0.shape[0] + res.image.shape[0], res.image.shape[1]), np.uint8)
                full[0::2], full[1::2] = f0, res.image
                img = full
        if img is not None:
            write_frames([np.ascontiguousarray(img)], self.out, "frame.png")
            self.written = True


def drop_summary(frames_df: pd.DataFrame, reader: FrameReader) -> dict[str, Any]:
    """Frames (fields) that gave no profiles, counted by reason, and frames lost to damage.

    Parameters
    ----------
    frames_df : DataFrame
        ``frames.csv``.
    reader : FrameReader
        The run's reader, after reading (whether the video was truncated).

    Returns
    -------
    dict
        ``dropped`` (count), ``by_reason`` (reason -> count, reasons cut at their first parenthesis),
        ``lost_to_damage`` (frames announced but not decoded, or None when unknown).
    """
    bad = frames_df[frames_df["status"] != "ok"]
    reasons = bad["reason"].astype(str).str.split(" (", n=1, regex=False).str[0]
    lost = None
    if reader.truncated and reader.expected_count is not None and reader.last_good_index is not None:
        lost = max(0, int(reader.expected_count) - int(reader.last_good_index) - 1)
    return {"dropped": int(len(bad)), "by_reason": {str(k): int(v) for k, v in reasons.value_counts().items()},
            "lost_to_damage": lost}


def _check_enough(source: str | Path, frames_df: pd.DataFrame, min_fraction: float, drops: dict[str, Any],
                  interlaced: bool, sample: str) -> None:
    """Warn about dropped frames; fail with one line when none or fewer than *min_fraction* gave profiles."""
    n, n_ok = len(frames_df), int((frames_df["status"] == "ok").sum())
    if drops["dropped"] or drops["lost_to_damage"]:
        log.warning("%s: %d of %d frame(s)%s gave no profiles: %s%s", sample, drops["dropped"], n,
                    " (fields)" if interlaced else "",
                    "; ".join(f"{k} x {r}" for r, k in drops["by_reason"].items()) or "none",
                    f"; {drops['lost_to_damage']} frame(s) lost to damage at the end" if drops["lost_to_damage"] else "")
    if n_ok == 0:
        raise NoHeapError(f"{source}: no heap found in any of the {n} selected frame(s)"
                         + (f" (first: {frames_df['reason'].iloc[0]})" if n else ""))
    if n > 0 and n_ok < min_fraction * n:
        top = "; ".join(f"{k} x {r}" for r, k in list(drops["by_reason"].items())[:3])
        raise InputError(f"{source}: only {n_ok} of {n} selected frame(s) gave profiles (< {min_fraction:g} of them; "
                         f"ExtractOptions.min_ok_fraction): {top}")


def _sample_name(source: str | Path) -> str:
    p = Path(source)
    return p.name if p.is_dir() else p.stem


def _table_meta(source: str | Path, sample: str, scene: Scene, cal: Calibration) -> dict[str, dict[str, Any]]:
    units_meta = {
        "source": str(source), "sample": sample, "px_per_cm_x": scene.px_per_cm_x, "px_per_cm_y": scene.px_per_cm_y,
        "frame_rate_hz": cal.frame_rate,
        "h_origin": "plate surface (base line)", "x_origin": "apex axis of each frame",
    }
    return {"profiles": {"units": {"h": "cm", "x": "cm", "time": "frame"}, **units_meta},
            "surface": {"units": {"y_px": "px (frame rows)"}, **units_meta}}


def _frames_record(frames_df: pd.DataFrame, reader: FrameReader, drops: dict[str, Any], n_new: int,
                   elapsed: float, n_parts: int) -> dict[str, Any]:
    """``run.json``'s ``frames`` block."""
    rows = frames_df.to_dict("records")
    n_ok = int((frames_df["status"] == "ok").sum())
    return {
        "selected": len(rows), "ok": n_ok, "skipped": len(rows) - n_ok,
        "touching_roi_edge": int(frames_df["touches_edge"].astype(bool).sum()),
        "kind": reader.kind, "expected_count": reader.expected_count,
        "last_good_index": reader.last_good_index, "truncated": bool(reader.truncated),
        "skipped_list": [{"frame": r["frame"], "field": r["field"], "reason": r["reason"]}
                         for r in rows if r["status"] != "ok"][:1000],
        "frames_per_s": (n_new / elapsed) if elapsed > 0 else None,
        "checkpoint_parts": n_parts,
        "dropped": drops,
    }


def _extract_into(ck: _Checkpoint, reader: FrameReader, scene: Scene, cal: Calibration, opts: ExtractOptions,
                  out: Path, sample: str, *, every: int | None, seconds: float,
                  progress: Callable[[int], None] | None) -> int:
    """Stream the reader's frames through the extraction into checkpoint parts; the number of new results."""
    first = _FirstImage(out, ck.first_image)
    n_new, key, last_flush = 0, (-1, -1), _time.perf_counter()
    for res in extract_profiles(ck.pending(reader), scene, cal, options=opts):
        key = (res.frame, -1 if res.field is None else res.field)
        ck.add(res, sample, cal.fields)
        n_new += 1
        if not res.ok:
            log.warning("frame %d%s skipped: %s", res.frame, "" if res.field is None else f" field {res.field}",
                        res.reason)
        elif res.surface is not None and res.surface.touches_edge:
            log.info("frame %d: the heap touches the edge of the region of interest", res.frame)
        first.offer(res)  # the report overlays the first analysed frame's surface on frame.png
        ck.first_image = first.written
        due = len(ck.f_buf) >= every if every is not None else _time.perf_counter() - last_flush >= seconds
        if due and (res.field is None or res.field == 1):
            ck.flush(key, cal)
            last_flush = _time.perf_counter()
        if progress is not None:
            progress(1)
    ck.flush(key, cal)
    return n_new


def run_profiles(
    source: str | Path,
    scene: Scene,
    out_dir: str | Path,
    *,
    options: ExtractOptions | None = None,
    command: str = "profiles",
    keep_table: bool = False,
    progress: Callable[[int], None] | None = None,
    record: RunRecord | None = None,
    write_record: bool = True,
    checkpoint_every: int | None = None,
    checkpoint_seconds: float = 30.0,
    resume: bool = False,
) -> ProfilesRun:
    """Extract surface and profiles of every selected frame of *source* into *out_dir*.

    Parameters
    ----------
    source : str or path
        Video, image, image directory or multi-page TIFF.
    scene : Scene
        Scale, brightness, region of interest, base and sides of the input.
    out_dir : str or path
        The run directory (``surface.csv``, ``profiles.csv``, ``frames.csv``, ``frame.png``, ``run.json``).
    options : ExtractOptions, optional
        Frame selection, sub-pixel method, h_min, apex method; default :class:`~pileimg.extraction.ExtractOptions`.
    command : str
        Name recorded in ``run.json``.
    keep_table : bool
        Also return the profiles as a :class:`ProfileTable` (memory grows with the points).
    progress : callable, optional
        Called with 1 after each frame or field (for progress bars).
    record : RunRecord, optional
        Record to fill (a new one by default).
    write_record : bool
        Write ``run.json`` at the end.
    checkpoint_every : int, optional
        Frames per checkpoint part (``DIR/.partial``); an interrupted run continues with ``resume``.
        Default: a part every ``checkpoint_seconds``.
    checkpoint_seconds : float
        Wall-clock seconds between checkpoints when ``checkpoint_every`` is not given.
    resume : bool
        Continue an interrupted run from its checkpoint (same input, scene and options).

    Returns
    -------
    ProfilesRun
        Counts, frames table, record and calibration of the run.

    Raises
    ------
    InputError
        Unreadable input, bad scene for these frames, no heap in any frame.
    """
    opts = options or ExtractOptions()
    if checkpoint_every is not None:
        COUNT.check(checkpoint_every, "checkpoint_every")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sample = _sample_name(source)
    record = record if record is not None else RunRecord(command=command, parameters={})
    record.parameters = {**record.parameters, "input": str(source), "sample": sample, "scene": scene.to_dict(),
                         "options": asdict(opts), "notes": scene.scene.notes}
    cal = calibrate_input(source, scene, opts)
    reader = FrameReader(source, start=opts.start, stop=opts.stop, step=opts.step, fields=cal.fields, gray=True)
    meta = _table_meta(source, sample, scene, cal)
    ck = _Checkpoint(out, {"input": str(Path(source).resolve()), "options": asdict(opts), "scene": scene.to_dict(),
                           "input_file": input_fingerprint(source)},
                     list(SURFACE_COLUMNS) + (["field"] if cal.fields else []))
    cal, resumed = ck.open(resume, source, scene, cal, opts)
    record_stages(record, cal.stages + ((resumed,) if resumed else ()))
    t0 = _time.perf_counter()
    with record.timer.stage("extract"):
        n_new = _extract_into(ck, reader, scene, cal, opts, out, sample, every=checkpoint_every,
                              seconds=checkpoint_seconds, progress=progress)
    frames_df, kept = ck.merge(out, meta, keep_table)
    table = None
    if keep_table:
        data = pd.concat(kept, ignore_index=True) if kept else pd.DataFrame(columns=list(COLUMNS))
        table = ProfileTable(data, meta["profiles"]) if len(data) else None
    return _finish(source, scene, cal, opts, out, sample, record, reader, ck, frames_df, table, n_new,
                   _time.perf_counter() - t0, write_record)


def _finish(source: str | Path, scene: Scene, cal: Calibration, opts: ExtractOptions, out: Path, sample: str,
            record: RunRecord, reader: FrameReader, ck: _Checkpoint, frames_df: pd.DataFrame,
            table: ProfileTable | None, n_new: int, elapsed: float, write_record: bool) -> ProfilesRun:
    """Frame statistics, ``frames.csv`` and ``run.json``; the checkpoint removed."""
    fr = _frames_record(frames_df, reader, drop_summary(frames_df, reader), n_new, elapsed, ck.n_parts)
    if fr["touching_roi_edge"]:
        log.warning("%s: the heap touches the edge of the region of interest in %d frame(s) (flagged in "
                    "frames.csv; their profiles may be cut)", sample, fr["touching_roi_edge"])
    _check_enough(source, frames_df, opts.min_ok_fraction, fr["dropped"], cal.fields, sample)
    write_table(frames_df, out / "frames.csv", meta={"units": {"apex_u_cm": "cm", "h_apex_cm": "cm", "time": "frame"}})
    shutil.rmtree(ck.parts, ignore_errors=True)
    record.extra.update({
        "frames": fr, "video": dict(cal.info), "base": cal.base_record(scene),
        "outputs": sorted({*record.extra.get("outputs", []), "surface.csv", "profiles.csv", "frames.csv",
                           *(["frame.png"] if ck.first_image else [])}),
    })
    # (a truncated video is reported by the reader itself; here it goes into run.json)
    if write_record:
        record.write(out)
    log.info("%s: %d frame(s) analysed, %d skipped, %d touching the ROI edge", sample, fr["ok"], fr["skipped"],
             fr["touching_roi_edge"])
    return ProfilesRun(out, sample, fr["selected"], fr["ok"], fr["skipped"], fr["touching_roi_edge"], table,
                       frames_df, record, bool(reader.truncated), reader.last_good_index, cal)
