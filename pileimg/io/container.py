"""What a video file says about itself: field order, pixel aspect, frame rate, time stamps, frame count.

Read with PyAV (FFmpeg's demuxers and decoders), because OpenCV's capture does not expose field
order or sample aspect ratio and reports nonsense for some containers (raw DV: 60 000 fps).
Decoding of the frames themselves stays with :class:`pileimg.io.frames.FrameReader`.

Field order comes from the codec parameters FFmpeg fills in when it opens the stream
(MPEG-2 and H.264 carry it in the bit stream, Matroska and MOV in the container). Where FFmpeg
leaves it unknown but the decoded frames are flagged interlaced, raw DV is bottom field first by
its standard (IEC 61834: both 625- and 525-line DV); anything else stays ``"unknown"``.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import asdict, dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from pileimg.errors import InputError

__all__ = ["ContainerInfo", "probe_container", "sar_mismatch", "FIELD_ORDERS"]

logger = logging.getLogger(__name__)

#: Field orders a probe reports.
FIELD_ORDERS = ("progressive", "tff", "bff", "unknown")

# FFmpeg's AVFieldOrder: UNKNOWN, PROGRESSIVE, TT, BB, TB, BT. For frames that hold both fields
# (all that pileimg reads) the field coded first is the one captured first: TB is top first.
_AV_FIELD_ORDER = {0: "unknown", 1: "progressive", 2: "tff", 3: "bff", 4: "tff", 5: "bff"}
_DV_FRAME_BYTES = {576: 144000, 480: 120000}  # DV25 frame sizes (PAL, NTSC)


@dataclass(frozen=True)
class ContainerInfo:
    """The facts a video file states about its first video stream.

    Attributes
    ----------
    path : str
    format_name, codec : str
        FFmpeg's names of the container and codec.
    width, height : int
        Frame size (px).
    field_order : str
        ``"progressive"``, ``"tff"`` (top field first in time), ``"bff"`` or ``"unknown"``.
    field_order_source : str
        Where it came from (``"stream"``, ``"DV standard"``, ``"none"``).
    interlaced_frames : int
        Of the ``frames_probed`` first decoded frames, how many carry the interlaced flag.
    frames_probed : int
        Frames decoded for the probe.
    sample_aspect_ratio : (int, int) or None
        Pixel width : height (e.g. (16, 15) for PAL DV 4:3); None where the file does not say.
    frame_rate : float or None
        Frames/s (FFmpeg's guess from the stream: right for raw DV, where the average rate
        field holds the time base); None when unknown or implausible (> 1000).
    time_base : str
        Time base of the stream's time stamps (seconds per tick, as a fraction).
    start_time_s : float or None
        Time stamp of the first frame (s).
    first_pts_s : list of float
        Presentation times of the probed frames (s).
    constant_rate : bool or None
        Whether the probed frames' time stamps step by ``1 / frame_rate`` (within 1 %).
    frame_count : int or None
        Frames in the stream.
    frame_count_source : str
        ``"container index"``, ``"DV file size"``, ``"duration x frame rate (estimate)"`` or ``"none"``.
    """

    path: str
    format_name: str
    codec: str
    width: int
    height: int
    field_order: str
    field_order_source: str
    interlaced_frames: int
    frames_probed: int
    sample_aspect_ratio: tuple[int, int] | None
    frame_rate: float | None
    time_base: str
    start_time_s: float | None
    first_pts_s: list[float]
    constant_rate: bool | None
    frame_count: int | None
    frame_count_source: str

    @property
    def interlaced(self) -> bool | None:
        """True for tff/bff, False for progressive, None when the file does not say."""
        if self.field_order in ("tff", "bff"):
            return True
        if self.field_order == "progressive":
            return False
        return True if self.interlaced_frames > 0 else None

    @property
    def sar(self) -> float | None:
        """Sample aspect ratio as a number (pixel width / height), or None."""
        if self.sample_aspect_ratio is None:
            return None
        n, d = self.sample_aspect_ratio
        return n / d

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for ``run.json``).

        Returns
        -------
        dict
            Every field by name (the aspect ratio as a list).
        """
        d = asdict(self)
        d["sample_aspect_ratio"] = None if self.sample_aspect_ratio is None else list(self.sample_aspect_ratio)
        d["interlaced"] = self.interlaced
        return d


def _fraction(value: Any) -> Fraction | None:
    if value is None:
        return None
    try:
        f = Fraction(value)
    except (TypeError, ValueError, ZeroDivisionError):
        return None
    return f if f > 0 else None


def probe_container(path: str | os.PathLike[str], *, n_frames: int = 3) -> ContainerInfo:
    """Read field order, sample aspect ratio, frame rate, time stamps and frame count of a video.

    Parameters
    ----------
    path : str or path
        A video file.
    n_frames : int
        Frames decoded to read their interlace flags and time stamps.

    Returns
    -------
    ContainerInfo

    Raises
    ------
    InputError
        The file cannot be opened by FFmpeg or has no video stream.
    """
    import av  # PyAV: imported here so that image-only use does not load FFmpeg

    p = Path(path)
    try:
        container = av.open(str(p))
    except (av.error.FFmpegError, OSError) as exc:
        raise InputError(f"{p}: cannot open video ({exc})") from exc
    with container:
        if not container.streams.video:
            raise InputError(f"{p}: no video stream")
        stream = container.streams.video[0]
        cc = stream.codec_context
        codec = str(cc.name)
        tb = stream.time_base
        rate = None
        for cand in (stream.guessed_rate, stream.average_rate, stream.base_rate):
            fr = _fraction(cand)
            if fr is not None and 0 < float(fr) <= 1000:
                rate = fr
                break
        sar_f = _fraction(stream.sample_aspect_ratio) or _fraction(getattr(cc, "sample_aspect_ratio", None))
        width, height = int(cc.width), int(cc.height)
        interlaced_frames = 0
        pts: list[float] = []
        probed = 0
        try:
            for frame in container.decode(stream):
                probed += 1
                interlaced_frames += int(bool(frame.interlaced_frame))
                if frame.pts is not None and tb is not None:
                    pts.append(float(frame.pts * tb))
                if probed >= n_frames:
                    break
        except av.error.FFmpegError as exc:  # a damaged start: report what the header says
            logger.warning("%s: decoding the first frames for the probe failed (%s)", p, exc)
        width, height = width or int(cc.width), height or int(cc.height)
        fo_code = int(getattr(cc, "field_order", 0) or 0)
        field_order = _AV_FIELD_ORDER.get(fo_code, "unknown")
        fo_source = "stream" if field_order != "unknown" else "none"
        if field_order == "unknown" and codec == "dvvideo" and interlaced_frames > 0:
            field_order, fo_source = "bff", "DV standard (IEC 61834: bottom field first)"
        if field_order == "progressive" and interlaced_frames > 0:
            # the stream says progressive but the frames say otherwise: trust neither
            field_order, fo_source = "unknown", "stream says progressive, frames flagged interlaced"
        count, count_src = None, "none"
        if stream.frames and stream.frames > 0:
            count, count_src = int(stream.frames), "container index"
        elif codec == "dvvideo" and height in _DV_FRAME_BYTES and container.format.name == "dv":
            bytes_per = _DV_FRAME_BYTES[height] * max(1, round((cc.bit_rate or 28_800_000) / 28_800_000))
            count, count_src = p.stat().st_size // bytes_per, "DV file size"
        elif rate is not None:
            dur = None
            if stream.duration is not None and tb is not None:
                dur = float(stream.duration * tb)
            elif container.duration is not None:
                dur = container.duration / 1e6
            if dur is not None and dur > 0:
                count, count_src = int(round(dur * float(rate))), "duration x frame rate (estimate)"
        constant = None
        if rate is not None and len(pts) >= 2:
            steps = sorted(b - a for a, b in zip(sorted(pts), sorted(pts)[1:]))
            constant = all(abs(s * float(rate) - 1.0) < 0.01 for s in steps)
        start = None
        if stream.start_time is not None and tb is not None:
            start = float(stream.start_time * tb)
        info = ContainerInfo(
            path=str(p), format_name=str(container.format.name), codec=codec, width=width, height=height,
            field_order=field_order, field_order_source=fo_source, interlaced_frames=interlaced_frames,
            frames_probed=probed,
            sample_aspect_ratio=None if sar_f is None else (sar_f.numerator, sar_f.denominator),
            frame_rate=None if rate is None else float(rate), time_base=str(tb), start_time_s=start,
            first_pts_s=pts, constant_rate=constant, frame_count=count, frame_count_source=count_src,
        )
    logger.debug("probe %s: %s", p, info)
    return info


def sar_mismatch(px_per_cm_x: float, px_per_cm_y: float, sar: float, *, rel_tol: float = 0.01) -> float | None:
    """Relative disagreement of a scene's scales with a sample aspect ratio, or None if within *rel_tol*.

    Pixels ``sar`` times wider than tall hold ``1 / sar`` times fewer columns per cm than rows:
    the scene should have ``px_per_cm_y / px_per_cm_x == sar``.

    Parameters
    ----------
    px_per_cm_x, px_per_cm_y : float
        The scene's scales along columns and rows (px/cm).
    sar : float
        The container's sample aspect ratio (pixel width / height).
    rel_tol : float
        Relative disagreement tolerated.

    Returns
    -------
    float or None
        ``(px_per_cm_y / px_per_cm_x) / sar - 1`` when its size exceeds *rel_tol*.
    """
    if not (math.isfinite(sar) and sar > 0):
        return None
    r = (px_per_cm_y / px_per_cm_x) / sar - 1.0
    return r if abs(r) > rel_tol else None
