"""Renders of growing heaps encoded through FFmpeg (imageio-ffmpeg's binary) into real lab formats.

Interlaced formats get two fields per frame taken half a frame apart, in the format's field order:
the field captured first shows shift ``s_k``, the other ``s_k + step / 2``. The DV case is PAL
720 x 576 with 16:15 pixels: the scene is rendered with ``px_per_cm_x = px_per_cm_y * 15 / 16``.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pileimg.synthetic import HeapScene, render_sequence

__all__ = ["FORMATS", "VideoCase", "encode", "ffmpeg_exe"]


@dataclass(frozen=True)
class VideoCase:
    """One format: file suffix, FFmpeg output options, field order (None: progressive), size, SAR."""

    name: str
    suffix: str
    args: tuple[str, ...]
    field_order: str | None = None  # "tff" / "bff"
    size: tuple[int, int] | None = None  # (W, H) forced by the format
    sar: tuple[int, int] = (1, 1)


FORMATS: dict[str, VideoCase] = {
    "png": VideoCase("png", "", ()),
    "mjpg": VideoCase("mjpg", ".avi", ("-c:v", "mjpeg", "-q:v", "2", "-pix_fmt", "yuvj420p")),
    "h264": VideoCase("h264", ".mp4", ("-c:v", "libx264", "-crf", "10", "-pix_fmt", "yuv420p")),
    "mpeg2_tff": VideoCase("mpeg2_tff", ".mpg", ("-vf", "setfield=tff", "-c:v", "mpeg2video", "-q:v", "2",
                                                 "-flags", "+ildct+ilme", "-alternate_scan", "1"), "tff"),
    "dv_bff": VideoCase("dv_bff", ".dv", ("-vf", "setsar=16/15,setfield=bff", "-pix_fmt", "yuv420p", "-c:v",
                                          "dvvideo"), "bff", (720, 576), (16, 15)),
    "h264_mkv_tff": VideoCase("h264_mkv_tff", ".mkv", ("-vf", "setfield=tff", "-c:v", "libx264", "-crf", "10",
                                                       "-flags", "+ildct+ilme", "-pix_fmt", "yuv420p"), "tff"),
}


def ffmpeg_exe() -> str:
    """Path of imageio-ffmpeg's bundled FFmpeg."""
    import imageio_ffmpeg

    return str(imageio_ffmpeg.get_ffmpeg_exe())


def field_shifts(shifts: np.ndarray, field_order: str | None) -> np.ndarray:
    """(n,) frame shifts -> (n, 2) (top, bottom) shifts with the first field at ``s_k``."""
    s = np.asarray(shifts, dtype=float)
    if field_order is None:
        return s
    step = np.diff(s, append=s[-1] + (s[-1] - s[-2] if s.size > 1 else 0.0))
    later = s + step / 2
    return np.stack([s, later], axis=1) if field_order == "tff" else np.stack([later, s], axis=1)


def encode(case: VideoCase, hs: HeapScene, shifts: np.ndarray, out: Path, *, seed: int = 0) -> Path:
    """Render *hs* at *shifts* (px per frame) and write it in *case*'s format; PNG: a folder."""
    interlaced = case.field_order is not None
    hs = HeapScene(**{**hs.to_dict(), "interlaced": interlaced,
                      "illumination_gradient": tuple(hs.illumination_gradient),
                      **({"cell_x_px": tuple(hs.cell_x_px)} if hs.cell_x_px is not None else {})})
    frames = [img for img, _ in render_sequence(hs, field_shifts(shifts, case.field_order), seed=seed)]
    if case.suffix == "":
        from pileimg.io.frames import write_frames

        write_frames(frames, out, "f_{index:03d}.png")
        return out
    path = out.with_suffix(case.suffix)
    cmd = [ffmpeg_exe(), "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "gray", "-s",
           f"{hs.width}x{hs.height}", "-r", "25", "-i", "-", *case.args, str(path)]
    subprocess.run(cmd, input=np.ascontiguousarray(np.stack(frames)).tobytes(), check=True)
    return path
