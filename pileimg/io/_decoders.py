"""The video decoders behind :class:`pileimg.io.frames.FrameReader`: PyAV (the luma plane) and OpenCV.

:class:`_PyAVSource` decodes with FFmpeg through PyAV, taking the luma plane of 8-bit YUV (and grey)
pictures as the grey image (limited-range samples expanded to 0..255 as FFmpeg's own conversion
does), with the codec's threads; :class:`_OpenCVSource` is OpenCV's ``VideoCapture``. Both yield one
decoded frame at a time, or a :class:`_Failed` marker where a frame cannot be decoded, for the
reader's damage checks.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from pileimg.errors import InputError
from pileimg.io._native_log import NativeStderr

# private to the package: pileimg.io.frames is the public face of these decoders
__all__: list[str] = []

logger = logging.getLogger("pileimg.io.frames")

# Containers without a frame index: OpenCV's frame count is only an estimate.
_UNINDEXED = frozenset({".mpg", ".mpeg", ".m2v", ".vob", ".ts", ".m2ts"})

# 8-bit pixel formats whose first plane is the luma (FFmpeg's names); "yuvj" ones are full range
_LUMA_FULL = frozenset({"gray", "yuvj420p", "yuvj422p", "yuvj444p", "yuvj411p", "yuvj440p"})
_LUMA_LIMITED = frozenset({"yuv420p", "yuv422p", "yuv444p", "yuv411p", "yuv410p", "yuv440p", "nv12", "nv21"})
_AVCOL_RANGE_JPEG = 2  # FFmpeg's AVCOL_RANGE_JPEG: full-range samples
# limited-range luma (16..235) to 0..255, rounded, as FFmpeg's conversion to grey does
_LIMITED_TO_FULL = np.clip(np.rint((np.arange(256) - 16.0) * 255.0 / 219.0), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class _Failed:
    """The decoder gave up (damaged data)."""

    why: str


class _Decoded:
    """A video decoder as :meth:`FrameReader._checked` drives it, one frame at a time."""

    name = ""
    bgr = False  # colour images come out in BGR order
    fps: float | None = None

    def next(self, *, convert: bool, gray: bool) -> tuple[np.ndarray | None, float | None] | _Failed | None:
        """The next frame (pixels when *convert*, else None) and its time stamp (s, None when unknown);
        None at the end of the stream, :class:`_Failed` on damage."""
        raise NotImplementedError  # pragma: no cover

    def close(self) -> None:
        """Release the file."""


class _OpenCVSource(_Decoded):
    """``cv2.VideoCapture``: decodes to BGR."""

    name, bgr = "opencv", True

    def __init__(self, path: Path, native: NativeStderr) -> None:
        self.native = native
        with native:
            self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            self.cap.release()
            raise InputError(f"{path}: cannot open video (unreadable, unsupported codec, or truncated "
                             "before its index)")
        self.fps = float(self.cap.get(cv2.CAP_PROP_FPS))

    def next(self, *, convert: bool, gray: bool) -> tuple[np.ndarray | None, float | None] | _Failed | None:
        with self.native:
            if convert:
                ok, img = self.cap.read()
                ok = ok and img is not None and img.size > 0
            else:
                ok, img = self.cap.grab(), None  # decoded (inter-frame codecs need it) but not converted
        if not ok:
            return None
        return img, self.cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0

    def close(self) -> None:
        self.cap.release()


class _PyAVSource(_Decoded):
    """PyAV (FFmpeg) with the codec's frame and slice threads; grey is the luma plane."""

    name = "pyav"

    def __init__(self, container: Any, threads: int) -> None:
        import av

        self._av = av
        self.container = container
        stream = container.streams.video[0]
        if threads != 1:
            stream.thread_type = "AUTO"
        stream.codec_context.thread_count = threads
        self.time_base = stream.time_base
        rate = None
        for cand in (stream.guessed_rate, stream.average_rate):
            if cand is not None and 0 < float(cand) <= 1000:
                rate = float(cand)
                break
        self.fps = rate
        self._frames = self._decode(stream)

    @classmethod
    def open(cls, path: Path, *, threads: int, required: bool) -> _PyAVSource | None:
        """The decoder of *path*, or None where PyAV cannot open it (and *required* is False)."""
        try:
            import av
        except ImportError as exc:  # pragma: no cover - a dependency
            if required:
                raise InputError(f"{path}: decoder 'pyav' needs PyAV (pip install av)") from exc
            return None
        try:
            container = av.open(str(path))
        except (av.error.FFmpegError, OSError, ValueError) as exc:
            if required:
                raise InputError(f"{path}: cannot open video with PyAV ({exc})") from exc
            logger.info("%s: PyAV cannot open it (%s); decoding with OpenCV", path, exc)
            return None
        if not container.streams.video:
            container.close()
            if required:
                raise InputError(f"{path}: no video stream")
            return None
        return cls(container, threads)

    def _decode(self, stream: Any) -> Iterator[Any]:
        for packet in self.container.demux(stream):
            yield from packet.decode()

    def next(self, *, convert: bool, gray: bool) -> tuple[np.ndarray | None, float | None] | _Failed | None:
        try:
            frame = next(self._frames)
        except StopIteration:
            return None
        except self._av.error.FFmpegError as exc:
            return _Failed(str(exc))
        t = None if frame.pts is None or self.time_base is None else float(frame.pts * self.time_base)
        if not convert:
            return None, t
        return (_luma(frame) if gray else frame.to_ndarray(format="rgb24")), t

    def close(self) -> None:
        self.container.close()


def _luma(frame: Any) -> np.ndarray:
    """Grey (H, W) uint8 pixels of a decoded PyAV frame: its luma plane (full range), else via BGR."""
    fmt = frame.format.name
    full = fmt in _LUMA_FULL or (fmt in _LUMA_LIMITED and frame.color_range == _AVCOL_RANGE_JPEG)
    if full or fmt in _LUMA_LIMITED:
        plane = frame.planes[0]
        y = np.frombuffer(plane, np.uint8).reshape(-1, plane.line_size)[: frame.height, : frame.width]
        return np.ascontiguousarray(y) if full else cv2.LUT(y, _LIMITED_TO_FULL)
    return cv2.cvtColor(frame.to_ndarray(format="bgr24"), cv2.COLOR_BGR2GRAY)


def _announced_count(cap: cv2.VideoCapture, path: Path) -> tuple[int | None, int | None]:
    """Frame count the container announces (None where OpenCV can only estimate it), and for
    raw DV the number of complete frames in the file (else None)."""
    ext = path.suffix.lower()
    if ext in _UNINDEXED:
        return None, None
    if ext == ".dv":
        # Raw DV has no header count (OpenCV reports nonsense); frames have a fixed size in bytes.
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        base = 144000 if height == 576 else 120000 if height == 480 else 0
        if base == 0:
            return None, None
        rate = cap.get(cv2.CAP_PROP_BITRATE)
        mult = max(1, round(rate / 28800.0)) if rate > 0 else 1  # DV25 = 1, DVCPRO50 = 2
        size = path.stat().st_size
        return -(-size // (base * mult)), size // (base * mult)
    n = cap.get(cv2.CAP_PROP_FRAME_COUNT)
    return (int(n) if n > 0 else None), None
