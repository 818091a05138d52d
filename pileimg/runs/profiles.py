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

Frames are read one at a time (:class:`pileimg.io.frames.FrameReader`) and extracted in
worker processes over chunks of frames (:func:`~pileimg.extraction.extract_profiles` with
``workers``: the same results, bit for bit, as in one process). The rows are appended to
the tables under ``DIR/.partial`` as they come (a writer concern: the computation knows
nothing of it), with a checkpoint of their lengths every ``checkpoint_seconds``, and moved
into place at the end: they are written once, and memory does not grow with the length of
the input. A frame in which no heap is found is reported and skipped; a heap touching the
edge of the region of interest is flagged per frame.

``run.json``'s ``timings_s`` holds each stage's wall time: ``calibrate``, ``decode+extract``
(reading and extracting, the parent's waits for the workers included), ``write tables``
(formatting and appending rows, checkpoints) and ``finish`` (``frames.csv``, moving the tables
into place).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import shutil
import time as _time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg._parallel import resolve_workers, start_workers
from pileimg.calibration import Calibration, StageDecision, calibrate, load_background
from pileimg.checks import COUNT
from pileimg.errors import InputError, NoHeapError
from pileimg.extraction import WORKER_MODULES, ExtractOptions, FrameResult, extract_profiles
from pileimg.geometry import BaseLine
from pileimg.io.files import input_fingerprint
from pileimg.io.frames import Frame, FrameReader, FrameSelection, write_frames
from pileimg.io.outdir import check_resumable
from pileimg.io.tables import CsvAppendWriter, read_table, write_table
from pileimg.profiles import COLUMNS, SIDES, ProfileTable, validate_profile_frame
from pileimg.progress import Progress, report
from pileimg.provenance import RunRecord
from pileimg.scene import Scene

__all__ = ["ProfilesRun", "run_profiles", "planned_frames", "spread", "calibrate_input", "record_stages", "drop_summary", "timed_progress",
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
    kept_frames : dict
        Frame index -> its decoded frames (both fields of an interlaced one), for the indices
        ``keep_frames`` planned that this run decoded (not those restored from a checkpoint).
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
    kept_frames: dict[int, tuple[Frame, ...]] = field(default_factory=dict)


def planned_frames(sel: FrameSelection, n_frames: int | None, n: int) -> tuple[int, ...]:
    """*n* frame indices spread evenly over the selection (first and last included); none when its length is unknown.

    Parameters
    ----------
    sel : FrameSelection
        The frames read.
    n_frames : int or None
        Frames in the input (``FrameReader.expected_count``).
    n : int
        Indices wanted.

    Returns
    -------
    tuple of int
        Ascending frame indices.
    """
    if not sel.count(n_frames) or n <= 0 or n_frames is None:
        return ()
    return tuple(spread(range(n_frames)[sel.start:sel.stop:sel.step], n))


def spread(items: Sequence[int], n: int) -> list[int]:
    """Up to *n* of *items* spread evenly over them, the first and last included, ascending.

    Parameters
    ----------
    items : sequence of int
        Ascending values (frame indices).
    n : int
        How many are wanted.

    Returns
    -------
    list of int
        ``items[round(i)]`` for ``i`` evenly spaced over ``0 .. len(items) - 1``, without repeats.
    """
    if not len(items) or n <= 0:
        return []
    return sorted({items[int(round(i))] for i in np.linspace(0, len(items) - 1, min(n, len(items)))})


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


def timed_progress(record: RunRecord, progress: Progress | None) -> Progress:
    """A progress callback that also times each stage it hears of into ``record.timer``.

    A stage's time runs from its first report (``done = 0``) to its last; stages reported
    inside another (the budget's terms inside the fit) are timed on their own as well.

    Parameters
    ----------
    record : RunRecord
        Gets ``timings_s[stage]`` for each reported stage.
    progress : callable or None
        The caller's callback, called on.

    Returns
    -------
    callable
        A :data:`pileimg.progress.Progress` callback.
    """
    first: dict[str, float] = {}

    def on_progress(stage: str, done: int, total: int | None) -> None:
        now = _time.perf_counter()
        t0 = first.setdefault(stage, now)
        record.timer.timings[stage] = now - t0
        report(progress, stage, done, total)

    return on_progress


def calibrate_input(source: str | Path, scene: Scene, options: ExtractOptions, *,
                    frames: FrameSelection | None = None) -> Calibration:
    """:func:`~pileimg.calibration.calibrate` on the selected whole frames of *source*, with its container's facts.

    Parameters
    ----------
    source : str or path
        Video, image, image directory or multi-page TIFF.
    scene : Scene
        Scale, brightness, region of interest, base and field settings.
    options : ExtractOptions
        Sub-pixel method and tilt threshold.
    frames : FrameSelection, optional
        The frames read (default: all).

    Returns
    -------
    Calibration
        ``info`` starts with the input's ``kind``.
    """
    from pileimg.io.container import probe_container

    background = load_background(scene)
    reader = (frames or FrameSelection()).reader(source, fields=False, gray=True)
    cinfo = None
    if reader.kind == "video":
        try:
            cinfo = probe_container(source)
        except (InputError, ImportError) as exc:
            log.warning("%s: container not readable by PyAV (%s): field order, aspect and rate unknown", source, exc)
    cal = calibrate(reader, scene, options=options, container=cinfo, background=background, source=str(source))
    return dataclasses.replace(cal, info={"kind": reader.kind, **cal.info})


def _base_state(base: BaseLine, why: str) -> dict[str, Any]:
    """The base as the checkpoint's state keeps it (JSON: NaN as None)."""
    d = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(base).items()}
    return {**d, "slope_ci": list(base.slope_ci), "why": why}


def _base_of_state(b: dict[str, Any]) -> BaseLine:
    """The base back from :func:`_base_state` (all its fields, its stderr too)."""
    names = {f.name for f in dataclasses.fields(BaseLine)}
    kw: dict[str, Any] = {k: (float("nan") if v is None else v) for k, v in b.items() if k in names}
    return BaseLine(**{**kw, "slope_ci": tuple(b["slope_ci"])})


_TABLES = ("surface", "profiles", "frames")
_WRITE_EVERY = 64  # results buffered before their rows are appended (bounds the memory, not the checkpoints)


class _Rows:
    """The rows of a few frame results, kept as arrays until they are appended to the tables."""

    def __init__(self, sample: str, fields: bool) -> None:
        self.sample, self.fields = sample, fields
        self.clear()

    def clear(self) -> None:
        self.frame_rows: list[dict[str, Any]] = []
        self.surf: list[tuple[int, int | None, np.ndarray, np.ndarray, np.ndarray]] = []
        self.prof: list[tuple[float, int, np.ndarray, np.ndarray]] = []

    def __len__(self) -> int:
        return len(self.frame_rows)

    def add(self, res: FrameResult) -> None:
        self.frame_rows.append(res.row())
        if res.ok:
            s = res.surface
            assert s is not None
            self.surf.append((res.frame, res.field, s.columns, s.y, s.valid))
            for side, (h, x) in res.profiles.items():
                if h.size:
                    self.prof.append((res.time, SIDES.index(side), h, x))

    def surface_frame(self) -> pd.DataFrame:
        n = [c.size for _, _, c, _, _ in self.surf]
        d: dict[str, Any] = {
            "frame": np.repeat(np.array([f for f, *_ in self.surf], dtype=np.int64), n),
            "column": _cat([c for _, _, c, _, _ in self.surf], np.int64),
            "y_px": _cat([y for _, _, _, y, _ in self.surf], np.float64),
            "valid": _cat([v for *_, v in self.surf], np.int8),
        }
        if self.fields:
            d["field"] = np.repeat(np.array([-1 if f is None else f for _, f, *_ in self.surf], dtype=np.int64), n)
        return pd.DataFrame(d, copy=False)

    def profile_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """time, side code (index in SIDES), h, x of the buffered profile points."""
        n = [h.size for _, _, h, _ in self.prof]
        return (np.repeat(np.array([t for t, *_ in self.prof], dtype=np.float64), n),
                np.repeat(np.array([k for _, k, _, _ in self.prof], dtype=np.int8), n),
                _cat([h for *_, h, _ in self.prof], np.float64), _cat([x for *_, x in self.prof], np.float64))


def _cat(parts: list[np.ndarray], dtype: Any) -> np.ndarray:
    return np.concatenate([np.asarray(a, dtype=dtype) for a in parts]) if parts else np.empty(0, dtype=dtype)


def _profile_frame(sample: str, time: np.ndarray, side: np.ndarray, h: np.ndarray, x: np.ndarray) -> pd.DataFrame:
    """A profile table's rows in canonical form (categorical keys of the sides present, float64 values)."""
    present = [k for k in range(len(SIDES)) if np.any(side == k)]
    remap = np.zeros(len(SIDES), dtype=np.int8)
    remap[present] = np.arange(len(present), dtype=np.int8)
    return pd.DataFrame({
        "sample": pd.Categorical.from_codes(np.zeros(time.size, dtype=np.int8), categories=pd.Index([sample], dtype=object)),
        "time": time,
        "side": pd.Categorical.from_codes(remap[side], categories=pd.Index([SIDES[k] for k in present], dtype=object)),
        "h": h, "x": x,
    }, copy=False)


class _Checkpoint:
    """The tables of an unfinished run under ``DIR/.partial``, appended to, with a state after each checkpoint.

    The state (``state.csv``'s metadata) records how long each table was at the checkpoint;
    ``--resume`` cuts them back to it and continues after the last frame it holds (decoding
    sequentially up to it, no seeking).
    """

    def __init__(self, out: Path, fingerprint: dict[str, Any], surf_cols: list[str], sample: str, fields: bool,
                 keep: bool) -> None:
        self.parts = out / _PARTS_DIR
        self.fingerprint = json.loads(json.dumps(fingerprint, default=str))
        self.columns = {"surface": surf_cols, "profiles": list(COLUMNS), "frames": list(FRAME_COLUMNS)}
        self.sample, self.keep = sample, keep
        self.n_parts = 0
        self.n_restored = 0  # frames (fields) the checkpoint held when resumed
        self.n_written = 0  # frames (fields) appended to the tables, restored ones included
        self.done_key: tuple[int, int] | None = None
        self.first_image = False
        self.rows = _Rows(sample, fields)
        self.since_checkpoint = 0
        self.kept: list[tuple[np.ndarray, ...]] = []  # profile arrays of the run (keep_table)
        self.writers: dict[str, CsvAppendWriter] = {}
        self.write_s = 0.0  # seconds spent formatting and appending rows

    def open(self, resume: bool, source: str | Path, scene: Scene, cal: Calibration,
             options: ExtractOptions) -> tuple[Calibration, StageDecision | None]:
        """Start afresh, or (``resume``) restore the state of the last checkpoint; the calibration restored too."""
        parts = self.parts
        if not (resume and (parts / "state.csv").is_file()):
            if parts.exists():
                shutil.rmtree(parts)
            parts.mkdir(parents=True, exist_ok=True)
            self.writers = {t: CsvAppendWriter(parts / f"{t}.csv", columns=self.columns[t]) for t in _TABLES}
            return cal, None
        _, state = read_table(parts / "state.csv")
        check_resumable(state.get("fingerprint"), self.fingerprint, source, parts)
        if state.get("fingerprint") != self.fingerprint:
            raise InputError(f"{parts}: the checkpoint is for another input, scene or options "
                             "(run without --resume to start again)")
        sizes = state.get("sizes")
        if not isinstance(sizes, dict) or set(sizes) != set(_TABLES):
            raise InputError(f"{parts}: a checkpoint of an older version of pileimg (its tables cannot be "
                             "continued); run with --fresh to start again")
        self.n_parts = int(state["n_parts"])
        self.done_key = (int(state["done"][0]), int(state["done"][1])) if state["done"] is not None else None
        self.first_image = bool(state["first_image"])
        self.writers = {t: CsvAppendWriter(parts / f"{t}.csv", columns=self.columns[t], resume_size=int(sizes[t]))
                        for t in _TABLES}
        self.n_restored = self.n_written = int(state["n_frames"])
        if self.keep:
            prev, _ = read_table(parts / "profiles.csv", dtypes={"time": np.float64, "h": np.float64,
                                                                 "x": np.float64, "side": "category"})
            side = np.array([SIDES.index(str(v)) for v in prev["side"].cat.categories], dtype=np.int8)
            self.kept.append((prev["time"].to_numpy(), side[prev["side"].cat.codes.to_numpy()],
                              prev["h"].to_numpy(), prev["x"].to_numpy()))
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
        """The frames not yet in a checkpoint."""
        for frame in frames:
            if self.done_key is None or (frame.index, -1 if frame.field is None else frame.field) > self.done_key:
                yield frame

    def add(self, res: FrameResult) -> None:
        self.rows.add(res)
        self.since_checkpoint += 1
        if len(self.rows) >= _WRITE_EVERY:
            self._write_rows()

    def _write_rows(self) -> None:
        """Append the buffered rows to the tables (no checkpoint yet)."""
        if not len(self.rows):
            return
        t0 = _time.perf_counter()
        rows = self.rows
        self.n_written += len(rows)
        self.writers["frames"].write(pd.DataFrame(rows.frame_rows, columns=list(FRAME_COLUMNS)))
        if rows.surf:
            self.writers["surface"].write(rows.surface_frame())
        if rows.prof:
            arrays = rows.profile_arrays()
            self.writers["profiles"].write(_profile_frame(self.sample, *arrays))
            if self.keep:
                self.kept.append(arrays)
        rows.clear()
        self.write_s += _time.perf_counter() - t0

    def checkpoint(self, last_key: tuple[int, int], cal: Calibration) -> None:
        """Append the buffered rows, then record the tables' lengths as the next part."""
        if not self.since_checkpoint:
            return
        self._write_rows()
        t0 = _time.perf_counter()
        self.n_parts += 1
        self.since_checkpoint = 0
        write_table(pd.DataFrame({"n_parts": [self.n_parts]}), self.parts / "state.csv", meta={
            "fingerprint": self.fingerprint, "n_parts": self.n_parts, "done": list(last_key),
            "n_frames": self.n_written, "sizes": {t: w.size() for t, w in self.writers.items()},
            "first_image": self.first_image, "pivot_column": cal.pivot_column,
            "base": _base_state(cal.base, cal.base_why),
        })
        self.write_s += _time.perf_counter() - t0

    def table(self, meta: dict[str, Any]) -> ProfileTable | None:
        """The run's profiles (``keep``), None when there are none."""
        parts = [a for a in self.kept if a[0].size]
        if not parts:
            return None
        arrays = [np.concatenate([p[k] for p in parts]) for k in range(4)]
        self.kept.clear()
        return ProfileTable(validate_profile_frame(_profile_frame(self.sample, *arrays)), meta)

    def commit(self, out: Path, meta: dict[str, dict[str, Any]]) -> pd.DataFrame:
        """The tables moved into place (``surface.csv``, ``profiles.csv``); the frames table read back."""
        self.writers["surface"].commit(out / "surface.csv", meta=meta["surface"])
        self.writers["profiles"].commit(out / "profiles.csv", meta=meta["profiles"])
        self.writers["frames"].close()
        return read_table(self.parts / "frames.csv")[0]

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


class _FirstImage:
    """``frame.png``: the first analysed frame (its two fields woven back together for interlaced input)."""

    def __init__(self, out: Path, written: bool) -> None:
        self.out, self.written = out, written
        self.pending_field0: np.ndarray | None = None

    def offer(self, res: FrameResult, image: np.ndarray | None) -> None:
        """Write *image*, the pixels of *res*'s frame (field), if it is the first analysed one."""
        if self.written or not res.ok or image is None:
            return
        img: np.ndarray | None = image
        if res.field == 0:
            self.pending_field0, img = image, None
        elif res.field == 1:
            f0 = self.pending_field0
            if f0 is not None and f0.shape[1] == image.shape[1]:
                full = np.empty((f0.shape[0] + image.shape[0], image.shape[1]), np.uint8)
                full[0::2], full[1::2] = f0, image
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


def _frames_record(frames_df: pd.DataFrame, reader: FrameReader, drops: dict[str, Any], work: _Work) -> dict[str, Any]:
    """``run.json``'s ``frames`` block."""
    rows = frames_df.to_dict("records")
    n_ok = int((frames_df["status"] == "ok").sum())
    return {
        "selected": len(rows), "ok": n_ok, "skipped": len(rows) - n_ok,
        "touching_roi_edge": int(frames_df["touches_edge"].astype(bool).sum()),
        "kind": reader.kind, "expected_count": reader.expected_count,
        "last_good_index": reader.last_good_index, "truncated": bool(reader.truncated),
        "decoder": reader.decoded_by, "workers": work.workers,
        "skipped_list": [{"frame": r["frame"], "field": r["field"], "reason": r["reason"]}
                         for r in rows if r["status"] != "ok"][:1000],
        "frames_per_s": (work.n_new / work.elapsed_s) if work.elapsed_s > 0 else None,
        "checkpoint_parts": work.n_parts,
        "dropped": drops,
    }


@dataclass(frozen=True)
class _Setup:
    """What a profiles run works on: the input, its scene and calibration, options and where it writes."""

    source: str | Path
    sample: str
    scene: Scene
    calibration: Calibration
    options: ExtractOptions
    out: Path
    record: RunRecord
    reader: FrameReader
    keep: frozenset[int] = frozenset()


@dataclass(frozen=True)
class _Work:
    """What the extraction did: frames new in this run, its wall time, workers and checkpoints."""

    n_new: int
    elapsed_s: float
    workers: int
    n_parts: int
    first_image: bool
    kept: dict[int, tuple[Frame, ...]] = field(default_factory=dict)


def _extract_into(ck: _Checkpoint, setup: _Setup, *, workers: int, every: int | None, seconds: float,
                  progress: Progress | None, kept: dict[int, tuple[Frame, ...]]) -> int:
    """Stream the reader's frames through the extraction into the checkpointed tables; the number of new results."""
    cal, reader = setup.calibration, setup.reader
    first = _FirstImage(setup.out, ck.first_image)
    per_frame = 2 if cal.fields else 1
    selected = FrameSelection(reader.start, reader.stop, reader.step).count(reader.expected_count)
    total = None if selected is None else selected * per_frame
    done = ck.n_restored
    report(progress, "extract", done, total)
    n_new, key, last_flush = 0, (-1, -1), _time.perf_counter()
    pixels: dict[tuple[int, int | None], np.ndarray] = {}  # of the frames in flight until frame.png is written

    def keep_pixels(frames: Iterable[Frame]) -> Iterator[Frame]:
        for f in frames:
            if not first.written:
                pixels[(f.index, f.field)] = f.image
            if f.index in setup.keep:  # a copy: the frame's own buffer is handed on
                kept[f.index] = (*kept.get(f.index, ()), dataclasses.replace(f, image=np.array(f.image)))
            yield f

    results = extract_profiles(keep_pixels(ck.pending(reader)), setup.scene, cal, options=setup.options,
                               workers=workers, keep_images=False)
    for res in results:
        key = (res.frame, -1 if res.field is None else res.field)
        ck.add(res)
        n_new += 1
        if not res.ok:
            log.warning("frame %d%s skipped: %s", res.frame, "" if res.field is None else f" field {res.field}",
                        res.reason)
        elif res.surface is not None and res.surface.touches_edge:
            log.info("frame %d: the heap touches the edge of the region of interest", res.frame)
        first.offer(res, pixels.pop((res.frame, res.field), None))  # the report draws on frame.png
        if first.written:
            pixels.clear()
        ck.first_image = first.written
        due = ck.since_checkpoint >= every if every is not None else _time.perf_counter() - last_flush >= seconds
        if due and (res.field is None or res.field == 1):
            ck.checkpoint(key, cal)
            last_flush = _time.perf_counter()
        done += 1
        report(progress, "extract", done, total if total is None or done <= total else done)
    ck.checkpoint(key, cal)
    if total is not None and done != total:  # a truncated video, or an unknown count: the stage ends here
        report(progress, "extract", done, done)
    return n_new


def run_profiles(
    source: str | Path,
    scene: Scene,
    out_dir: str | Path,
    *,
    options: ExtractOptions | None = None,
    frames: FrameSelection | None = None,
    command: str = "profiles",
    keep_table: bool = False,
    progress: Progress | None = None,
    record: RunRecord | None = None,
    write_record: bool = True,
    checkpoint_every: int | None = None,
    checkpoint_seconds: float = 30.0,
    resume: bool = False,
    workers: int | None = None,
    keep_frames: int = 0,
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
        Sub-pixel method, h_min, apex method; default :class:`~pileimg.extraction.ExtractOptions`.
    frames : FrameSelection, optional
        The frames read (default: all).
    command : str
        Name recorded in ``run.json``.
    keep_table : bool
        Also return the profiles as a :class:`ProfileTable` (memory grows with the points: about
        25 bytes each).
    progress : callable, optional
        ``progress(stage, done, total)`` (:mod:`pileimg.progress`): stages ``"calibrate"`` and
        ``"extract"`` (frames or fields; total None when the input does not announce its count).
    record : RunRecord, optional
        Record to fill (a new one by default).
    write_record : bool
        Write ``run.json`` at the end.
    checkpoint_every : int, optional
        Frames per checkpoint (``DIR/.partial``); an interrupted run continues with ``resume``.
        Default: a checkpoint every ``checkpoint_seconds``.
    checkpoint_seconds : float
        Wall-clock seconds between checkpoints when ``checkpoint_every`` is not given.
    resume : bool
        Continue an interrupted run from its checkpoint (same input, scene and options).
    workers : int, optional
        Processes extracting chunks of frames (:func:`pileimg.extraction.extract_profiles`);
        default: one per core for inputs of more than a few dozen frames, else 1 (this process).
    keep_frames : int
        Keep the decoded pixels of this many frames spread over the selection
        (:func:`planned_frames`; ``ProfilesRun.kept_frames``), so that a later stage does not
        decode the video again.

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
    sel = frames or FrameSelection()
    if checkpoint_every is not None:
        COUNT.check(checkpoint_every, "checkpoint_every")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sample = _sample_name(source)
    record = record if record is not None else RunRecord(command=command, parameters={})
    record.parameters = {**record.parameters, "input": str(source), "sample": sample, "scene": scene.to_dict(),
                         "options": asdict(opts), "frames": asdict(sel), "notes": scene.scene.notes}
    if workers is None or workers > 1:  # their start overlaps the calibration
        n_guess = sel.count(FrameReader(source).expected_count)
        start_workers(resolve_workers(workers, n_guess) - 1, WORKER_MODULES)  # this process is the last
    with record.timer.stage("calibrate"):
        report(progress, "calibrate", 0, 1)
        cal = calibrate_input(source, scene, opts, frames=sel)
        report(progress, "calibrate", 1, 1)
    reader = sel.reader(source, fields=cal.fields, gray=True)
    meta = _table_meta(source, sample, scene, cal)
    ck = _Checkpoint(out, {"input": str(Path(source).resolve()), "options": asdict(opts), "frames": asdict(sel),
                           "scene": scene.to_dict(), "input_file": input_fingerprint(source)},
                     list(SURFACE_COLUMNS) + (["field"] if cal.fields else []), sample, cal.fields, keep_table)
    try:
        cal, resumed = ck.open(resume, source, scene, cal, opts)
        record_stages(record, cal.stages + ((resumed,) if resumed else ()))
        n_sel = sel.count(reader.expected_count)
        n_workers = resolve_workers(workers, None if n_sel is None else n_sel * (2 if cal.fields else 1))
        if n_workers > 1:
            reader.threads = 1  # the workers take every core: decoder threads would only wait for them
        keep = frozenset(planned_frames(sel, reader.expected_count, keep_frames))
        setup = _Setup(source, sample, scene, cal, opts, out, record, reader, keep)
        t0 = _time.perf_counter()
        kept: dict[int, tuple[Frame, ...]] = {}
        n_new = _extract_into(ck, setup, workers=n_workers, every=checkpoint_every, seconds=checkpoint_seconds,
                              progress=progress, kept=kept)
        elapsed = _time.perf_counter() - t0
        record.timer.add("decode+extract", elapsed - ck.write_s)
        record.timer.add("write tables", ck.write_s)
        with record.timer.stage("finish"):
            frames_df = ck.commit(out, meta)
            table = ck.table(meta["profiles"]) if keep_table else None
            work = _Work(n_new, elapsed, n_workers, ck.n_parts, ck.first_image, kept)
            run = _finish(setup, frames_df, table, work)
    finally:
        ck.close()
    if write_record:
        record.write(out)
    return run


def _finish(setup: _Setup, frames_df: pd.DataFrame, table: ProfileTable | None, work: _Work) -> ProfilesRun:
    """Frame statistics, ``frames.csv`` and the record's blocks; the checkpoint removed."""
    reader, record, cal, out, sample = setup.reader, setup.record, setup.calibration, setup.out, setup.sample
    fr = _frames_record(frames_df, reader, drop_summary(frames_df, reader), work)
    if fr["touching_roi_edge"]:
        log.warning("%s: the heap touches the edge of the region of interest in %d frame(s) (flagged in "
                    "frames.csv; their profiles may be cut)", sample, fr["touching_roi_edge"])
    _check_enough(setup.source, frames_df, setup.options.min_ok_fraction, fr["dropped"], cal.fields, sample)
    write_table(frames_df, out / "frames.csv", meta={"units": {"apex_u_cm": "cm", "h_apex_cm": "cm", "time": "frame"}})
    shutil.rmtree(out / _PARTS_DIR, ignore_errors=True)
    record.extra.update({
        "frames": fr, "video": dict(cal.info), "base": cal.base_record(setup.scene),
        "outputs": sorted({*record.extra.get("outputs", []), "surface.csv", "profiles.csv", "frames.csv",
                           *(["frame.png"] if work.first_image else [])}),
    })
    # (a truncated video is reported by the reader itself; here it goes into run.json)
    log.info("%s: %d frame(s) analysed, %d skipped, %d touching the ROI edge", sample, fr["ok"], fr["skipped"],
             fr["touching_roi_edge"])
    return ProfilesRun(out, sample, fr["selected"], fr["ok"], fr["skipped"], fr["touching_roi_edge"], table,
                       frames_df, record, bool(reader.truncated), reader.last_good_index, cal, work.kept)
