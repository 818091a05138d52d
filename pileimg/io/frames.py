"""Frame input and output: video files, single images, image sequences and multi-page TIFF.

All frames come out as :class:`Frame` items from a :class:`FrameReader`, one at a
time (constant memory, whatever the length of the input). Videos are decoded
sequentially and their frames are counted here: the reader never seeks, because
seeking is not frame-exact for MPEG-2 (and other inter-frame codecs).

Videos are decoded by PyAV (FFmpeg) with the codec's own threads (``thread_type="AUTO"``:
frame and slice threads), or by ``cv2.VideoCapture`` where PyAV cannot open the file
(``decoder="opencv"`` forces it). Grey frames from PyAV are the decoded luma plane, with
no colour conversion: the Y plane as it is for full-range (JPEG) streams such as MJPG, and
expanded from 16..235 to 0..255 for limited-range (MPEG) streams such as H.264, MPEG-2 and DV
(as FFmpeg's own conversion to grey does). OpenCV decodes to BGR and converts back to grey;
the two differ by at most a grey level or two, where chroma is rounded
(``benchmarks/video_scaling.py`` measures both decoders).

Conventions
-----------
* Images are ``uint8``; grey ``(H, W)`` or colour ``(H, W, 3)`` in **RGB** order
  (not OpenCV's BGR). 16-bit images are scaled to 8 bits (``v / 257``, rounded)
  with a logged warning.
* Pixel centres are at integer coordinates (row, column).
* ``fields=True`` splits each frame into its two interlaced fields, top field
  (frame rows 0, 2, 4, ...) first, then bottom field (rows 1, 3, 5, ...). Fields
  are kept at **half height, not line-doubled**: the vertical scale of a field is
  ``px_per_cm_y / 2`` and field row ``r`` is frame row ``2 * r + field``
  (:func:`field_row_to_frame_row`). With an odd frame height the top field has
  one row more than the bottom one.
* Truncated or corrupt videos are read up to the last good frame. Decoding
  stops early, ``truncated`` is set and a warning is logged (``logging``) when
  the stream ends before the frame count announced by the container (AVI, MKV,
  MP4) or implied by the file size (raw DV), or when the frame time stamps jump
  (the decoder skipped damaged frames, so the count would go wrong from there).
  The frame decoded next to the damage is dropped, because it may be only
  partly decoded. Limits: MPEG program/transport streams (.mpg, .vob, .ts, ...)
  carry no frame index (OpenCV only estimates their count), so a cut at their
  end is not detected; damage that the decoder conceals inside one frame (e.g.
  an intra-coded MJPG frame) without losing frames is not detected either.
  Variable-frame-rate files would look damaged to the time-stamp check.
"""

from __future__ import annotations

import logging
import os
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import cv2
import numpy as np

from pileimg.errors import InputError
from pileimg.io.atomic import atomic_path, write_bytes_atomic
from pileimg.io._decoders import _Decoded, _Failed, _OpenCVSource, _PyAVSource, _announced_count
from pileimg.io._native_log import NativeStderr

__all__ = [
    "Frame",
    "FrameReader",
    "FrameSelection",
    "DECODERS",
    "read_frames",
    "write_video",
    "write_frames",
    "field_row_to_frame_row",
    "VIDEO_EXTENSIONS",
    "IMAGE_EXTENSIONS",
    "VIDEO_CODECS",
]

logger = logging.getLogger(__name__)

VIDEO_EXTENSIONS: frozenset[str] = frozenset(
    {".avi", ".mp4", ".m4v", ".mov", ".mkv", ".mpg", ".mpeg", ".m2v", ".vob", ".ts", ".m2ts", ".dv", ".wmv"}
)
IMAGE_EXTENSIONS: frozenset[str] = frozenset({".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp"})
_TIFF = frozenset({".tif", ".tiff"})
#: Video decoders of :class:`FrameReader`: PyAV where it opens the file, else OpenCV ("auto").
DECODERS = ("auto", "pyav", "opencv")

#: fourcc written by :func:`write_video` for each extension (checked with opencv-python-headless 5.1:
#: all round-trip; FFV1 is lossless; DV only at PAL size 720 x 576).
VIDEO_CODECS: dict[str, str] = {
    ".avi": "MJPG",
    ".mkv": "FFV1",
    ".mp4": "mp4v",
    ".mpg": "mpg2",
    ".mpeg": "mpg2",
    ".dv": "dvsd",
}


@dataclass(frozen=True)
class Frame:
    """One frame (or one field of an interlaced frame).

    Attributes
    ----------
    index : int
        0-based frame number in the input: decoded-frame count for a video,
        page for a multi-page TIFF, position in the name-sorted list for a
        directory. Both fields of a frame share its index.
    image : ndarray of uint8, shape (H, W) or (H, W, 3)
        Grey or RGB pixels; a field has ``H`` = half the frame height.
    field : int or None
        None for a whole frame; 0 = top field (even frame rows), 1 = bottom field (odd rows).
    source : str
        The file the frame came from.
    """

    index: int
    image: np.ndarray
    field: int | None
    source: str


@dataclass(frozen=True)
class FrameSelection:
    """Which frames of an input are read: ``range(start, stop, step)`` over frame indices.

    Parameters
    ----------
    start : int
        First frame (>= 0).
    stop : int or None
        End of the selection (exclusive, >= 0); None: to the end.
    step : int
        Frames between two selected frames (>= 1).

    Raises
    ------
    InputError
        Not integers, negative indices or ``step < 1``. (Negative indices counted from the
        end are resolved against the input first: :func:`pileimg.runs.batch.resolve_frames`.)
    """

    start: int = 0
    stop: int | None = None
    step: int = 1

    def __post_init__(self) -> None:
        for name, value in (("start", self.start), ("step", self.step)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise InputError(f"{name} must be an integer, got {value!r}")
        if self.stop is not None and (isinstance(self.stop, bool) or not isinstance(self.stop, (int, np.integer))):
            raise InputError(f"stop must be an integer or None, got {self.stop!r}")
        if self.start < 0 or self.step < 1 or (self.stop is not None and self.stop < 0):
            raise InputError(f"bad frame selection start={self.start}, stop={self.stop}, step={self.step} "
                             "(need start, stop >= 0, step >= 1)")
        object.__setattr__(self, "start", int(self.start))
        object.__setattr__(self, "stop", None if self.stop is None else int(self.stop))
        object.__setattr__(self, "step", int(self.step))

    def count(self, n_frames: int | None) -> int | None:
        """Frames selected from an input of *n_frames* frames (None when that is unknown).

        Parameters
        ----------
        n_frames : int or None
            Frames in the input.

        Returns
        -------
        int or None
            ``len(range(n_frames)[start:stop:step])``, or None.
        """
        if n_frames is None:
            return None
        return len(range(n_frames)[self.start:self.stop:self.step])

    def reader(self, source: str | os.PathLike[str], **options: Any) -> FrameReader:
        """A :class:`FrameReader` of *source* with this selection.

        Parameters
        ----------
        source : str or os.PathLike
            The input.
        **options
            Further :class:`FrameReader` options (``fields``, ``gray``, ``decoder``, ``threads``).

        Returns
        -------
        FrameReader
        """
        return FrameReader(source, start=self.start, stop=self.stop, step=self.step, **options)


def field_row_to_frame_row(y: float | np.ndarray, field: int) -> float | np.ndarray:
    """Frame row of field row *y* (px): ``2 * y + field``.

    Parameters
    ----------
    y : float or ndarray
        Row in the half-height field (px, sub-pixel allowed).
    field : int
        0 (top field) or 1 (bottom field).

    Returns
    -------
    float or ndarray
        Row in the full frame (px), shape of ``y``.
    """
    if field not in (0, 1):
        raise InputError(f"field must be 0 or 1, got {field!r}")
    return 2 * y + field


def _natural_key(name: str) -> list[object]:
    # frame2.png sorts before frame10.png
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _to_uint8(img: np.ndarray, where: str, warned: list[bool]) -> np.ndarray:
    if img.dtype == np.uint8:
        return img
    if img.dtype == np.uint16:
        if not warned[0]:
            logger.warning("%s: 16-bit image scaled to 8 bits (v / 257)", where)
            warned[0] = True
        return np.rint(img / 257.0).astype(np.uint8)
    raise InputError(f"{where}: unsupported pixel type {img.dtype} (8- or 16-bit images only)")


def _normalise(img: np.ndarray, *, gray: bool, bgr: bool, where: str, warned: list[bool]) -> np.ndarray:
    """Bring a decoded image to uint8 grey (H, W) or RGB (H, W, 3)."""
    img = _to_uint8(np.asarray(img), where, warned)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return np.ascontiguousarray(img) if gray else cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(f"{where}: unsupported image shape {img.shape}")
    if img.shape[2] == 4:
        img = img[:, :, :3]
    if gray:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if bgr else cv2.COLOR_RGB2GRAY)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if bgr else np.ascontiguousarray(img)


class FrameReader:
    """Iterate over the frames of a video, an image, an image directory or a multi-page TIFF.

    Parameters
    ----------
    source : str or path
        A video file, a single image, a multi-page TIFF or a directory of images
        (png, jpg, jpeg, tif, tiff, bmp; sorted by name, digit runs compared as numbers).
    start, stop, step : int
        Frames selected as ``range(start, stop, step)`` over frame indices
        (``stop=None``: to the end). Applied before field splitting.
    fields : bool
        Split each frame into its top then bottom field, each half height
        (not line-doubled: halve ``px_per_cm_y``).
    gray : bool
        Convert to grey (H, W) (default); else keep colour as RGB (H, W, 3).
    decoder : {"auto", "pyav", "opencv"}
        Video decoder: PyAV (FFmpeg, with the codec's threads) where it opens the file, else
        OpenCV (``"auto"``); or the one named.
    threads : int
        Decoder threads of PyAV (0: as many as FFmpeg sees fit, one per core; 1: none).

    Attributes
    ----------
    kind : str
        ``"video"``, ``"image"``, ``"sequence"`` or ``"tiff"``.
    expected_count : int or None
        Frames the input announces (None where unknown, e.g. MPEG-PS).
    n_yielded : int
        Frames yielded by the latest iteration (fields counted as one each).
    last_good_index : int or None
        Index of the last frame read successfully in the latest iteration.
    truncated : bool
        True if the latest iteration stopped at damage: the video ended before
        the count it announces, or its time stamps showed lost frames.
    frame_shape : tuple or None
        Shape of the frames (of the whole frame, not of a field).
    decoded_by : str or None
        The decoder of the latest iteration of a video (``"pyav"`` or ``"opencv"``).

    Raises
    ------
    InputError
        Missing path, unknown extension, a video that cannot be opened, an empty
        directory (at construction); an unreadable image, no frames selected, mixed
        frame sizes (from the iterator, naming the file or frame).

    Notes
    -----
    Re-iterable: every ``iter()`` decodes the input again from its start. The
    reader holds at most one decoded frame beyond the one being yielded.
    """

    def __init__(
        self,
        source: str | os.PathLike[str],
        *,
        start: int = 0,
        stop: int | None = None,
        step: int = 1,
        fields: bool = False,
        gray: bool = True,
        decoder: str = "auto",
        threads: int = 0,
    ) -> None:
        sel = FrameSelection(start, stop, step)
        if decoder not in DECODERS:
            raise InputError(f"decoder must be one of {', '.join(DECODERS)}, got {decoder!r}")
        if isinstance(threads, bool) or not isinstance(threads, (int, np.integer)) or threads < 0:
            raise InputError(f"threads must be an integer >= 0, got {threads!r}")
        self.path = Path(source)
        self.start, self.stop, self.step = sel.start, sel.stop, sel.step
        self.fields, self.gray = bool(fields), bool(gray)
        self.decoder, self.threads = decoder, int(threads)
        self.decoded_by: str | None = None
        self.n_yielded = 0
        self.last_good_index: int | None = None
        self.truncated = False
        self.frame_shape: tuple[int, ...] | None = None
        self.expected_count: int | None = None
        self._complete: int | None = None  # raw DV: complete frames in the file
        self._files: tuple[Path, ...] = ()
        if not self.path.exists():
            raise InputError(f"{self.path}: no such file or directory")
        if self.path.is_dir():
            self.kind = "sequence"
            files = [p for p in self.path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTENSIONS
                     and not p.name.startswith(".")]
            if not files:
                raise InputError(f"{self.path}: no image files ({', '.join(sorted(IMAGE_EXTENSIONS))}) in directory")
            self._files = tuple(sorted(files, key=lambda p: _natural_key(p.name)))
            self.expected_count = len(self._files)
        else:
            ext = self.path.suffix.lower()
            if ext in VIDEO_EXTENSIONS:
                self.kind = "video"
                with NativeStderr(logger, str(self.path)) as native:
                    cap = cv2.VideoCapture(str(self.path))
                native.close()
                try:  # fail early on a file that cannot be opened; learn the announced count
                    if not cap.isOpened():
                        raise InputError(f"{self.path}: cannot open video (unreadable, unsupported codec, or "
                                         "truncated before its index)")
                    self.expected_count, self._complete = _announced_count(cap, self.path)
                finally:
                    cap.release()
            elif ext in _TIFF:
                n = _tiff_pages(self.path)
                self.kind = "tiff" if n > 1 else "image"
                self.expected_count = n
            elif ext in IMAGE_EXTENSIONS:
                self.kind = "image"
                self.expected_count = 1
            else:
                raise InputError(f"{self.path}: unknown file type {ext or '(no extension)'!r} "
                                 f"(video: {', '.join(sorted(VIDEO_EXTENSIONS))}; images: {', '.join(sorted(IMAGE_EXTENSIONS))})")

    def __repr__(self) -> str:
        return (f"FrameReader({str(self.path)!r}, kind={self.kind!r}, start={self.start}, stop={self.stop}, "
                f"step={self.step}, fields={self.fields}, gray={self.gray}, decoder={self.decoder!r})")

    def _selected(self, i: int) -> bool:
        return i >= self.start and (i - self.start) % self.step == 0

    def _past_stop(self, i: int) -> bool:
        return self.stop is not None and i >= self.stop

    def __iter__(self) -> Iterator[Frame]:
        self.n_yielded = 0
        self.last_good_index = None
        self.truncated = False
        if self.kind == "video":
            raw = self._iter_video()
        elif self.kind == "sequence":
            raw = self._iter_files()
        elif self.path.suffix.lower() in _TIFF:
            raw = self._iter_tiff()
        else:
            raw = self._iter_single()
        for index, img, where in raw:
            if self.frame_shape is None:
                self.frame_shape = img.shape
            elif img.shape != self.frame_shape:
                raise InputError(f"{where}: frame size {img.shape} differs from the first frame's {self.frame_shape}")
            self.last_good_index = index
            if self.fields:
                for f in (0, 1):
                    self.n_yielded += 1
                    yield Frame(index=index, image=np.ascontiguousarray(img[f::2]), field=f, source=str(self.path))
            else:
                self.n_yielded += 1
                yield Frame(index=index, image=img, field=None, source=str(self.path))
        if self.n_yielded == 0 and self.truncated:
            raise InputError(f"{self.path}: no good frames (truncated or corrupt video)")
        if self.n_yielded == 0:
            total = self.expected_count if self.expected_count is not None else "an unknown number of"
            raise InputError(f"{self.path}: no frames selected (start={self.start}, stop={self.stop}, "
                             f"step={self.step}; input has {total} frames)")

    # --- image files -------------------------------------------------------------------------
    def _iter_files(self) -> Iterator[tuple[int, np.ndarray, str]]:
        warned = [False]
        for i, p in enumerate(self._files):
            if self._past_stop(i):
                return
            if self._selected(i):
                yield i, _read_image(p, gray=self.gray, warned=warned), str(p)

    def _iter_single(self) -> Iterator[tuple[int, np.ndarray, str]]:
        if self._selected(0) and not self._past_stop(0):
            yield 0, _read_image(self.path, gray=self.gray, warned=[False]), str(self.path)

    def _iter_tiff(self) -> Iterator[tuple[int, np.ndarray, str]]:
        warned = [False]
        tifffile = _tifffile()
        if tifffile is None:  # pragma: no cover - tifffile ships with scikit-image
            yield from self._iter_tiff_cv2(warned)
            return
        try:
            with tifffile.TiffFile(self.path) as tif:
                for i, page in enumerate(tif.pages):
                    if self._past_stop(i):
                        return
                    if not self._selected(i):
                        continue
                    try:
                        arr = page.asarray()
                    except Exception as exc:  # damaged page, or a codec tifffile lacks (LZW needs imagecodecs)
                        ok, mats = cv2.imreadmulti(str(self.path), start=i, count=1, flags=cv2.IMREAD_UNCHANGED)
                        if not ok or not mats:
                            raise InputError(f"{self.path}: page {i} cannot be read ({exc})") from exc
                        yield i, _normalise(mats[0], gray=self.gray, bgr=True, where=f"{self.path} page {i}",
                                            warned=warned), f"{self.path} page {i}"
                        continue
                    photometric = getattr(getattr(page, "photometric", None), "name", "")
                    if arr.ndim == 3 and arr.shape[0] in (3, 4) and arr.shape[2] not in (3, 4):
                        arr = np.moveaxis(arr, 0, -1)  # planar RGB
                    if photometric == "MINISWHITE":
                        arr = np.iinfo(arr.dtype).max - arr if arr.dtype.kind == "u" else arr
                    yield i, _normalise(arr, gray=self.gray, bgr=False, where=f"{self.path} page {i}",
                                        warned=warned), f"{self.path} page {i}"
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{self.path}: not a readable TIFF ({exc})") from exc

    def _iter_tiff_cv2(self, warned: list[bool]) -> Iterator[tuple[int, np.ndarray, str]]:  # pragma: no cover
        n = self.expected_count or 0
        for i in range(n):
            if self._past_stop(i):
                return
            if self._selected(i):
                ok, mats = cv2.imreadmulti(str(self.path), start=i, count=1, flags=cv2.IMREAD_UNCHANGED)
                if not ok or not mats:
                    raise InputError(f"{self.path}: page {i} cannot be read")
                yield i, _normalise(mats[0], gray=self.gray, bgr=True, where=f"{self.path} page {i}",
                                    warned=warned), f"{self.path} page {i}"

    # --- video -------------------------------------------------------------------------------
    def _iter_video(self) -> Iterator[tuple[int, np.ndarray, str]]:
        native = NativeStderr(logger, str(self.path))  # FFmpeg's own messages go through logging
        source: _Decoded | None = None
        try:
            if self.decoder != "opencv":
                source = _PyAVSource.open(self.path, threads=self.threads, required=self.decoder == "pyav")
            if source is None:
                source = _OpenCVSource(self.path, native)
            self.decoded_by = source.name
            yield from self._checked(source)
        finally:
            if source is not None:
                source.close()
            native.close()

    def _checked(self, source: _Decoded) -> Iterator[tuple[int, np.ndarray, str]]:
        """The frames of *source*, counted, stopped at damage (the frame next to it held back)."""
        complete = self._complete
        fps = source.fps if source.fps is not None else 0.0
        check_time = 0.0 < fps < 1000.0  # OpenCV reports nonsense for raw DV
        t0: float | None = None
        warned = [False]
        i = -1  # index of the last frame decoded
        pending: tuple[int, np.ndarray] | None = None  # one frame held back: it may be the damaged one
        damage: str | None = None  # why decoding stopped early
        drop_pending = False
        while not self._past_stop(i + 1):
            wanted = self._selected(i + 1)
            got = source.next(convert=wanted, gray=self.gray)
            if isinstance(got, _Failed):
                damage = f"the decoder failed after {i + 1} frames ({got.why})"
                drop_pending = True  # the frame before the failure may be damaged too
                break
            if got is None:
                if self.expected_count is not None and i + 1 < self.expected_count:
                    damage = f"decoding stopped after {i + 1} of the {self.expected_count} frames it announces"
                    drop_pending = True  # the frame decoded at the cut may be partial
                break
            img, t = got
            if complete is not None and i + 1 >= complete:
                damage = f"raw DV: frame {i + 1} is incomplete ({complete} complete frames)"
                break
            if check_time and t is not None:
                # time stamps reveal frames the decoder skipped over damaged data
                t *= fps
                t0 = t if t0 is None else t0
                if round(t - t0) > i + 1:
                    damage = (f"frames {i + 1} to {round(t - t0) - 1} are missing (damaged stream; "
                              "frame numbers after it would be wrong)")
                    drop_pending = True  # the frame before the gap may be damaged too
                    break
            i += 1
            if img is None:
                continue
            frame = _normalise(img, gray=self.gray, bgr=source.bgr, where=f"{self.path} frame {i}", warned=warned)
            if pending is not None:
                yield pending[0], pending[1], f"{self.path} frame {pending[0]}"
            pending = (i, frame)
        if damage is not None:
            self.truncated = True
            dropped = ""
            if drop_pending and pending is not None and pending[0] == i:
                dropped = f"; frame {i}, next to the damage, was dropped"
                pending = None
            last = pending[0] if pending is not None else self.last_good_index
            logger.warning("%s: truncated or corrupt video: %s%s; last good frame: %s", self.path, damage,
                           dropped, "none" if last is None else last)
        if pending is not None:
            yield pending[0], pending[1], f"{self.path} frame {pending[0]}"


def _tifffile() -> ModuleType | None:
    try:
        import tifffile
    except ImportError:  # pragma: no cover
        return None
    return tifffile


def _tiff_pages(path: Path) -> int:
    tifffile = _tifffile()
    try:
        if tifffile is not None:
            with tifffile.TiffFile(path) as tif:
                n = len(tif.pages)
        else:  # pragma: no cover
            n = int(cv2.imcount(str(path)))
    except Exception as exc:
        raise InputError(f"{path}: not a readable TIFF ({exc})") from exc
    if n < 1:
        raise InputError(f"{path}: TIFF without pages")
    return n


def _read_image(path: Path, *, gray: bool, warned: list[bool]) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{path}: cannot read image (corrupt or unsupported)")
    return _normalise(img, gray=gray, bgr=True, where=str(path), warned=warned)


def read_frames(
    source: str | os.PathLike[str],
    *,
    start: int = 0,
    stop: int | None = None,
    step: int = 1,
    fields: bool = False,
    gray: bool = True,
) -> FrameReader:
    """Open *source* for reading frames; see :class:`FrameReader` (same parameters).

    Parameters
    ----------
    source : str or os.PathLike
        A video file, a single image, a multi-page TIFF or a directory of images.
    start, stop, step : int
        Frames selected as ``range(start, stop, step)`` over frame indices (``stop=None``: to
        the end).
    fields : bool
        Split each frame into its top then bottom field, each half height (px_per_cm_y / 2).
    gray : bool
        Grey (H, W) uint8 frames; else RGB (H, W, 3).

    Returns
    -------
    FrameReader
        A re-iterable reader of :class:`Frame` (decodes again on each ``iter()``).
    """
    return FrameReader(source, start=start, stop=stop, step=step, fields=fields, gray=gray)


def _as_image(item: Frame | np.ndarray) -> np.ndarray:
    img = item.image if isinstance(item, Frame) else np.asarray(item)
    if img.dtype != np.uint8:
        raise InputError(f"frames to write must be uint8, got {img.dtype}")
    if img.ndim not in (2, 3) or (img.ndim == 3 and img.shape[2] != 3):
        raise InputError(f"frames to write must be (H, W) or (H, W, 3), got shape {img.shape}")
    return img


def write_video(
    frames: Iterable[Frame | np.ndarray],
    path: str | os.PathLike[str],
    *,
    fps: float = 25.0,
    codec: str | None = None,
) -> Path:
    """Write frames to a video file atomically (constant memory).

    Parameters
    ----------
    frames : iterable of Frame or ndarray
        uint8 grey (H, W) or RGB (H, W, 3) images, all the same size.
    path : str or path
        Output file; the extension picks the container and, unless *codec* is
        given, the fourcc from :data:`VIDEO_CODECS` (.avi MJPG, .mkv FFV1
        (lossless), .mp4 mp4v, .mpg MPEG-2, .dv DV at 720 x 576 only).
    fps : float
        Frame rate (frames/s) stored in the file.
    codec : str, optional
        Four-character code overriding the default.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        No frames, mixed sizes, unknown extension, or a codec this OpenCV build cannot write.
    """
    target = Path(path)
    ext = target.suffix.lower()
    fourcc = codec if codec is not None else VIDEO_CODECS.get(ext)
    if fourcc is None:
        raise InputError(f"{target}: no default codec for {ext or '(no extension)'!r} "
                         f"(use one of {', '.join(sorted(VIDEO_CODECS))} or pass codec=)")
    if len(fourcc) != 4:
        raise InputError(f"codec must be a four-character code, got {fourcc!r}")
    if not fps > 0:
        raise InputError(f"fps must be positive, got {fps!r}")
    writer: cv2.VideoWriter | None = None
    shape: tuple[int, ...] | None = None
    n = 0
    # the temporary keeps the extension: FFmpeg picks the container from it
    with atomic_path(target, keep_suffix=True) as tmp:
        try:
            for item in frames:
                img = _as_image(item)
                if shape is None:
                    shape = img.shape
                    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter.fourcc(*fourcc), float(fps),
                                             (img.shape[1], img.shape[0]), True)
                    if not writer.isOpened():
                        raise InputError(f"{target}: this OpenCV build cannot write {fourcc!r} video of size "
                                         f"{img.shape[1]}x{img.shape[0]} (DV needs 720x576)")
                elif img.shape != shape:
                    raise InputError(f"{target}: frame {n} has size {img.shape}, the first frame {shape}")
                assert writer is not None
                writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR if img.ndim == 2 else cv2.COLOR_RGB2BGR))
                n += 1
            if writer is None:
                raise InputError(f"{target}: no frames to write")
        finally:
            if writer is not None:
                writer.release()
    logger.info("wrote %d frames to %s (%s, %.3g fps)", n, target, fourcc, fps)
    return target


def write_frames(
    frames: Iterable[Frame | np.ndarray],
    directory: str | os.PathLike[str],
    pattern: str = "frame_{index:05d}.png",
) -> list[Path]:
    """Write frames as image files, one atomic write each.

    Parameters
    ----------
    frames : iterable of Frame or ndarray
        uint8 grey (H, W) or RGB (H, W, 3) images.
    directory : str or path
        Output folder (created).
    pattern : str
        File name; ``{index}`` is the frame's index (``Frame.index``, else its
        position), ``{field}`` its field (empty for whole frames). The extension
        picks the format (png, jpg, tif, bmp).

    Returns
    -------
    list of Path
        The files written, in order.
    """
    out = Path(directory)
    ext = Path(pattern).suffix.lower()
    if ext not in IMAGE_EXTENSIONS:
        raise InputError(f"pattern {pattern!r}: extension must be one of {', '.join(sorted(IMAGE_EXTENSIONS))}")
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    for pos, item in enumerate(frames):
        img = _as_image(item)
        index = item.index if isinstance(item, Frame) else pos
        field = "" if not isinstance(item, Frame) or item.field is None else item.field
        try:
            name = pattern.format(index=index, field=field)
        except (KeyError, IndexError, ValueError) as exc:
            raise InputError(f"pattern {pattern!r}: {exc}") from exc
        ok, buf = cv2.imencode(ext, img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        if not ok:  # pragma: no cover
            raise InputError(f"{out / name}: cannot encode image")
        target = write_bytes_atomic(out / name, buf.tobytes())
        written.append(target)
    if not written:
        raise InputError(f"{out}: no frames to write")
    return written
