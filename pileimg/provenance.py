"""Provenance records: every run writes ``run.json``.

The record holds the package version, the git SHA of the source tree (when it
is a checkout), library versions, the parameters, the seed, the stages that
ran or were skipped, and timings.
"""

from __future__ import annotations

import datetime as _dt
import functools
import os
import platform
import re
import subprocess
import sys
import time
from contextlib import contextmanager
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from pileimg.io.atomic import write_json_atomic

__all__ = ["git_sha", "library_versions", "ffmpeg_versions", "RunRecord", "Timer"]

_LIBRARIES = ("numpy", "scipy", "pandas", "numba", "opencv-python-headless", "scikit-image", "matplotlib", "av",
              "pyarrow")


def git_sha(path: str | os.PathLike[str] | None = None) -> str:
    """SHA of HEAD of the git checkout holding *path* (default: this package), or ``"unknown"``.

    Parameters
    ----------
    path : str or os.PathLike, optional
        A directory inside the checkout.

    Returns
    -------
    str
        The 40-hex-digit SHA, or ``"unknown"`` outside a checkout or without git.
    """
    where = Path(path) if path is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=where, capture_output=True, text=True, timeout=5, check=False
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    sha = out.stdout.strip()
    return sha if out.returncode == 0 and sha else "unknown"


def library_versions() -> dict[str, str]:
    """Installed versions of the scientific libraries a run depends on.

    Returns
    -------
    dict of str to str
        Python, pileimg and each library (``"not installed"`` where absent), PyAV (``av``) and
        pyarrow among them, and the FFmpeg builds of OpenCV and PyAV (:func:`ffmpeg_versions`).
    """
    versions = {"python": sys.version.split()[0], "pileimg": _own_version()}
    for name in _LIBRARIES:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = "not installed"
    versions.update(ffmpeg_versions())
    return versions


@functools.lru_cache(maxsize=1)
def ffmpeg_versions() -> dict[str, str]:
    """The FFmpeg builds that decode video: OpenCV's and PyAV's (each bundles its own).

    Returns
    -------
    dict of str to str
        ``ffmpeg (opencv)``: the libav* versions in OpenCV's build information;
        ``ffmpeg (pyav)``: PyAV's FFmpeg release and its libav* versions; ``"not available"``
        where a library is missing or was built without FFmpeg.
    """
    out = {"ffmpeg (opencv)": "not available", "ffmpeg (pyav)": "not available"}
    try:
        import cv2

        info = cv2.getBuildInformation()
        video = info[info.find("Video I/O:"):]
        libs = re.findall(r"^\s*(avcodec|avformat|avutil|swscale):\s*YES \(([^)]*)\)", video, flags=re.M)
        if libs:
            out["ffmpeg (opencv)"] = ", ".join(f"lib{k} {v}" for k, v in libs)
    except ImportError:  # pragma: no cover - a dependency
        pass
    try:
        import av

        release = getattr(av, "ffmpeg_version_info", None)
        libs_av = getattr(av, "library_versions", {}) or {}
        text = ", ".join(f"{k} {'.'.join(map(str, v))}" for k, v in libs_av.items()
                         if k in ("libavcodec", "libavformat", "libavutil"))
        out["ffmpeg (pyav)"] = f"{release or '?'} ({text})" if text else str(release or "?")
    except ImportError:  # pragma: no cover - a dependency
        pass
    return out


def _own_version() -> str:
    from pileimg import __version__

    return __version__


class Timer:
    """Collects named wall-clock timings (s) of the stages of a run."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}

    def add(self, name: str, seconds: float) -> None:
        """Add *seconds* measured elsewhere to ``timings[name]``.

        Parameters
        ----------
        name : str
            Stage name; repeated stages add up.
        seconds : float
            Wall-clock time (s).
        """
        self.timings[name] = self.timings.get(name, 0.0) + float(seconds)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time the enclosed block and add it to ``timings[name]``.

        Parameters
        ----------
        name : str
            Stage name; repeated stages add up.

        Yields
        ------
        None
            Control to the timed block.
        """
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0


@dataclass
class RunRecord:
    """What a run did, written as ``run.json``.

    Parameters
    ----------
    command : str
        The command or function that ran (e.g. ``"simulate"``).
    parameters : mapping
        All parameters, JSON-serialisable.
    seed : int or None
        The root seed, if the run is random.
    stages_run, stages_skipped : list of dict
        ``{"stage", "why"}`` entries, filled by :meth:`ran` and :meth:`skipped`.
    timer : Timer
        Stage timings (s).
    extra : dict
        Further top-level entries of ``run.json`` (counters, outputs ...).
    started : str
        Start time, ISO 8601 in UTC (default: now).
    """

    command: str
    parameters: Mapping[str, Any] = field(default_factory=dict)
    seed: int | None = None
    stages_run: list[dict[str, str]] = field(default_factory=list)
    stages_skipped: list[dict[str, str]] = field(default_factory=list)
    timer: Timer = field(default_factory=Timer)
    extra: dict[str, Any] = field(default_factory=dict)
    started: str = field(default_factory=lambda: _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))

    def ran(self, stage: str, why: str) -> None:
        """Record that *stage* ran, and why the scene or options called for it.

        Parameters
        ----------
        stage : str
            Stage name (e.g. ``"deinterlace"``).
        why : str
            The reason, for the log and ``run.json``.
        """
        self.stages_run.append({"stage": stage, "why": why})

    def skipped(self, stage: str, why: str) -> None:
        """Record that *stage* was left out, and why.

        Parameters
        ----------
        stage : str
            Stage name.
        why : str
            Why the scene or options did not need it.
        """
        self.stages_skipped.append({"stage": stage, "why": why})

    def to_dict(self) -> dict[str, Any]:
        """The record as a JSON-ready dict.

        Returns
        -------
        dict
            ``command``, ``version``, ``git_sha``, ``versions``, ``platform``, ``started``,
            ``finished``, ``parameters``, ``seed``, ``stages_run``, ``stages_skipped``,
            ``timings_s`` and the ``extra`` entries.
        """
        return {
            "command": self.command,
            "version": _own_version(),
            "git_sha": git_sha(),
            "versions": library_versions(),
            "platform": platform.platform(),
            "started": self.started,
            "finished": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "parameters": dict(self.parameters),
            "seed": self.seed,
            "stages_run": list(self.stages_run),
            "stages_skipped": list(self.stages_skipped),
            "timings_s": dict(self.timer.timings),
            **self.extra,
        }

    def write(self, out_dir: str | os.PathLike[str], name: str = "run.json") -> Path:
        """Write the record to ``out_dir/name`` atomically.

        Parameters
        ----------
        out_dir : str or os.PathLike
            The run's output directory.
        name : str
            File name.

        Returns
        -------
        pathlib.Path
            The file written.
        """
        return write_json_atomic(Path(out_dir) / name, self.to_dict())
