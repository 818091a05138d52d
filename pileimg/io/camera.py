"""``camera.toml``: what ``pileimg calibrate`` measured, read back by scenes that name it.

The file has one table, ``[camera]`` (:meth:`pileimg.camera.CameraModel.to_dict`), with a
comment header saying how it was made. A scene names it with ``camera = "camera.toml"``
(relative to the scene file).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pileimg.camera import CameraModel
from pileimg.errors import ConfigError, InputError
from pileimg.io.atomic import write_text_atomic
from pileimg.io.files import read_toml

__all__ = ["read_camera", "write_camera", "camera_toml", "toml_value"]

# the order the keys are written in (the others follow)
_ORDER = ("method", "source", "image_size", "px_per_cm_x", "px_per_cm_x_stderr", "px_per_cm_y", "px_per_cm_y_stderr",
          "px_per_cm_rel_uncertainty", "tilt_deg", "max_distortion_px", "residual_rms_px", "reprojection_rms_px",
          "n_points", "pattern", "square_cm", "coverage", "dist_coeffs", "fitted", "camera_matrix")

_COMMENTS = {
    "px_per_cm_x": "px/cm along the image's columns, undistorted image",
    "px_per_cm_y": "px/cm along the image's rows",
    "px_per_cm_rel_uncertainty": "relative 1-sigma, the larger axis's (corner residuals and square size)",
    "tilt_deg": "target against the image's x axis, counter-clockwise as displayed",
    "max_distortion_px": "largest displacement by the lens over the image",
    "coverage": "fraction of the image the target's points span: distortion is extrapolated outside",
    "dist_coeffs": "k1, k2, p1, p2, k3 (OpenCV), relative to camera_matrix",
    "camera_matrix": "f is nominal: one view of a plane does not tell it (docs: calibration)",
}


def toml_value(v: Any) -> str:
    """A value as TOML text (numbers, strings, booleans and lists of them).

    Parameters
    ----------
    v : bool, int, float, str or sequence
        The value.

    Returns
    -------
    str
        Its TOML form.

    Raises
    ------
    TypeError
        A value TOML has no plain form for.
    """
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, Sequence):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def camera_toml(camera: CameraModel, *, header: Sequence[str] = ()) -> str:
    """The text of ``camera.toml``.

    Parameters
    ----------
    camera : CameraModel
        The calibration.
    header : sequence of str
        Comment lines put first (without ``#``).

    Returns
    -------
    str
        TOML with one ``[camera]`` table; ``tomllib`` reads it back to the same model.
    """
    d = camera.to_dict()
    keys = [k for k in _ORDER if k in d] + [k for k in d if k not in _ORDER]
    lines = [f"# {h}" for h in header] + ["[camera]"]
    for k in keys:
        note = _COMMENTS.get(k)
        lines.append(f"{k} = {toml_value(d[k])}" + (f"  # {note}" if note else ""))
    return "\n".join(lines) + "\n"


def write_camera(path: str | os.PathLike[str], camera: CameraModel, *, header: Sequence[str] = ()) -> Path:
    """Write ``camera.toml`` atomically.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    camera : CameraModel
        The calibration.
    header : sequence of str
        Comment lines put first.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    return write_text_atomic(path, camera_toml(camera, header=header))


def read_camera(path: str | os.PathLike[str]) -> CameraModel:
    """Read ``camera.toml``.

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    CameraModel

    Raises
    ------
    ConfigError
        A missing or malformed file, an unknown or missing key (named), or a bad value.
    """
    p = Path(path)
    values = read_toml(p)
    extra = [k for k in values if k != "camera"]
    if extra:
        raise ConfigError(f"{p}: unknown table {extra[0]!r} (a camera file has one table, [camera])")
    table = values.get("camera")
    if not isinstance(table, Mapping):
        raise ConfigError(f"{p}: missing table [camera] (write it with 'pileimg calibrate')")
    try:
        return CameraModel.from_dict(table, where=str(p))
    except InputError as exc:
        raise ConfigError(str(exc)) from None
