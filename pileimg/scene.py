"""The scene file: what the camera saw and what the analysis needs to know.

A scene is a TOML file such as::

    [scene]
    px_per_cm = 40.0              # or px_per_cm_x / px_per_cm_y for non-square pixels
    heap_brightness = "brighter"  # or "darker": the pile against the background
    # optional:
    base_y_px = 812.5             # the plate's surface row (px, full frame); detected when absent
    roi = [40, 100, 1160, 900]    # x0, y0, x1, y1 (px, full frame, half-open)
    background = "empty_cell.png" # relative to the scene file
    interlaced = true             # split each frame into its two fields; absent: the container's flag,
                                  # else combing measured in the frames decides; false: never split
    field_order = "bottom"        # "top" or "bottom" field first in time; default: the container's, else top
    frame_rate = 25.0             # frames/s; default: the container's (profile times stay in frames)
    px_per_cm_rel_uncertainty = 0.005  # relative 1-sigma of the px/cm calibration (default 0)
    camera = "camera.toml"        # from 'pileimg calibrate', relative to the scene file: px/cm, its
                                  # uncertainty and the lens distortion (undone before extraction)
    sides = ["left", "right"]     # default: ["right"] only (the paper's x > 0)
    notes = "lead spheres, run 3"

    [material]
    grain_size_cm = 0.2

With ``camera``, px/cm along x and y and ``px_per_cm_rel_uncertainty`` come from the camera
file unless the scene gives them; a scene value that contradicts the camera file (by more
than :data:`CAMERA_SCALE_TOLERANCE`, or three combined standard uncertainties when larger)
is an error. Every key a stage depends on is optional except the two required ones (px/cm
may come from the camera file), and a stage whose key is absent does not run (see :mod:`pileimg.calibration` and :mod:`pileimg.extraction`).  Unknown
keys are a :class:`~pileimg.errors.ConfigError` that names them.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from typing import TYPE_CHECKING

from pileimg.config import from_mapping, read_toml
from pileimg.errors import ConfigError

if TYPE_CHECKING:
    from pileimg.camera import CameraModel

__all__ = ["Scene", "SceneSection", "MaterialSection", "load_scene", "scene_from_mapping", "CAMERA_SCALE_TOLERANCE"]

#: Relative difference between a scene's px/cm and its camera file's that is accepted as rounding.
CAMERA_SCALE_TOLERANCE = 1e-3

_BRIGHTNESS = ("brighter", "darker")
_SIDES = ("left", "right")
_FIELD_ORDERS = ("top", "bottom")


@dataclass(frozen=True)
class SceneSection:
    """The ``[scene]`` table. Lengths in px of the full (not field-split) frame.

    ``interlaced`` is None when the scene is silent (the container's flag, else combing in the
    frames, decides); ``field_order`` None: the container's, else top first. ``frame_rate``
    (frames/s) None: the container's. ``px_per_cm_rel_uncertainty`` is the relative 1-sigma
    uncertainty of the px/cm calibration (both axes), 0 by default; read it as
    ``Scene.scene.px_per_cm_rel_uncertainty``.

    Parameters
    ----------
    heap_brightness : {"brighter", "darker"}
        The pile against the background.
    px_per_cm : float, optional
        Scale for square pixels (px/cm); or give both of
    px_per_cm_x, px_per_cm_y : float, optional
        Scales along columns and rows (px/cm).
    base_y_px : float, optional
        Row of the plate's surface (px); detected when absent.
    roi : (int, int, int, int), optional
        ``x0, y0, x1, y1`` of the region analysed (px).
    background : str, optional
        Image of the empty cell, relative to the scene file; background correction runs only with it.
    interlaced : bool, optional
        Whether the frames are interlaced.
    field_order : {"top", "bottom"}, optional
        Field first in time.
    frame_rate : float, optional
        Frames per second.
    px_per_cm_rel_uncertainty : float
        Relative 1-sigma uncertainty of the px/cm calibration.
    camera : str, optional
        Camera file (``pileimg calibrate``), relative to the scene file.
    sides : tuple of {"left", "right"}, optional
        Sides to process (default the right one).
    notes : str
        Free text recorded in ``run.json``.
    """

    heap_brightness: str
    px_per_cm: float | None = None
    px_per_cm_x: float | None = None
    px_per_cm_y: float | None = None
    base_y_px: float | None = None
    roi: tuple[int, int, int, int] | None = None
    background: str | None = None
    interlaced: bool | None = None
    field_order: str | None = None
    frame_rate: float | None = None
    px_per_cm_rel_uncertainty: float = 0.0
    camera: str | None = None
    sides: tuple[str, ...] | None = None
    notes: str = ""

    def __post_init__(self) -> None:
        if self.heap_brightness not in _BRIGHTNESS:
            raise ValueError(f"heap_brightness must be 'brighter' or 'darker', got {self.heap_brightness!r}")
        if self.px_per_cm is not None and (self.px_per_cm_x is not None or self.px_per_cm_y is not None):
            raise ValueError("give either px_per_cm or px_per_cm_x and px_per_cm_y, not both")
        if self.px_per_cm is None and (self.px_per_cm_x is None or self.px_per_cm_y is None):
            raise ValueError("missing px_per_cm (or both px_per_cm_x and px_per_cm_y, or a camera file: camera = ...)")
        for name in ("px_per_cm", "px_per_cm_x", "px_per_cm_y"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")
        if self.base_y_px is not None and not (math.isfinite(self.base_y_px) and self.base_y_px >= 0):
            raise ValueError(f"base_y_px must be a non-negative number, got {self.base_y_px!r}")
        if self.field_order is not None and self.field_order not in _FIELD_ORDERS:
            raise ValueError(f"field_order must be 'top' or 'bottom', got {self.field_order!r}")
        if self.field_order is not None and self.interlaced is False:
            raise ValueError("field_order is given but interlaced = false: drop one of them")
        if self.frame_rate is not None and not (math.isfinite(self.frame_rate) and self.frame_rate > 0):
            raise ValueError(f"frame_rate must be a positive number (frames/s), got {self.frame_rate!r}")
        u = self.px_per_cm_rel_uncertainty
        if isinstance(u, bool) or not (math.isfinite(u) and u >= 0):
            raise ValueError(f"px_per_cm_rel_uncertainty must be a number >= 0, got {u!r}")
        if u >= 1:  # a percentage typed as such (5.0 for 5 %) would pass as 500 %
            raise ValueError(f"px_per_cm_rel_uncertainty is a fraction (0.005 for 0.5 %) and must be < 1, got {u!r}")
        if self.roi is not None:
            if len(self.roi) != 4:
                raise ValueError(f"roi must be [x0, y0, x1, y1], got {list(self.roi)!r}")
            x0, y0, x1, y1 = self.roi
            if min(self.roi) < 0 or x1 <= x0 or y1 <= y0:
                raise ValueError(f"roi must satisfy 0 <= x0 < x1 and 0 <= y0 < y1, got {list(self.roi)!r}")
        if self.sides is not None:
            bad = [s for s in self.sides if s not in _SIDES]
            if bad or not self.sides or len(set(self.sides)) != len(self.sides):
                raise ValueError(f"sides must be a non-empty list of distinct 'left'/'right', got {list(self.sides)!r}")


@dataclass(frozen=True)
class MaterialSection:
    """The ``[material]`` table.

    Parameters
    ----------
    grain_size_cm : float, optional
        Grain diameter (cm), > 0.
    """

    grain_size_cm: float | None = None

    def __post_init__(self) -> None:
        g = self.grain_size_cm
        if g is not None and not (math.isfinite(g) and g > 0):
            raise ValueError(f"grain_size_cm must be a positive number, got {g!r}")


@dataclass(frozen=True)
class _TopLevel:
    scene: dict[str, Any]
    material: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Scene:
    """A validated scene.

    Attributes
    ----------
    scene : SceneSection
        The ``[scene]`` table.
    material : MaterialSection
        The ``[material]`` table (all optional).
    base_dir : pathlib.Path or None
        Folder relative paths (``background``, ``camera``) are resolved against: the scene file's folder.
    camera : CameraModel or None
        The camera file the scene names, read (:func:`pileimg.io.camera.read_camera`).
    """

    scene: SceneSection
    material: MaterialSection = field(default_factory=MaterialSection)
    base_dir: Path | None = None
    camera: CameraModel | None = None

    @property
    def px_per_cm_x(self) -> float:
        """Horizontal scale (px/cm)."""
        return float(self.scene.px_per_cm if self.scene.px_per_cm is not None else self.scene.px_per_cm_x)  # type: ignore[arg-type]

    @property
    def px_per_cm_y(self) -> float:
        """Vertical scale (px/cm) of the full frame."""
        return float(self.scene.px_per_cm if self.scene.px_per_cm is not None else self.scene.px_per_cm_y)  # type: ignore[arg-type]

    @property
    def heap_is_brighter(self) -> bool:
        """True when the pile is brighter than the background."""
        return self.scene.heap_brightness == "brighter"

    @property
    def sides(self) -> tuple[str, ...]:
        """Sides to analyse; ``("right",)`` unless the scene asks for more."""
        return self.scene.sides if self.scene.sides is not None else ("right",)

    @property
    def background_path(self) -> Path | None:
        """The empty-cell image, resolved against the scene's folder, or None."""
        if self.scene.background is None:
            return None
        p = Path(self.scene.background)
        if not p.is_absolute() and self.base_dir is not None:
            p = self.base_dir / p
        return p

    @property
    def grain_px(self) -> float | None:
        """Grain diameter in px (horizontal scale), or None when not given."""
        g = self.material.grain_size_cm
        return None if g is None else g * self.px_per_cm_x

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for ``run.json``): only the keys the file set, plus derived scales.

        Returns
        -------
        dict
            The ``[scene]`` keys set, ``px_per_cm_x_effective``, ``px_per_cm_y_effective``
            (px/cm), ``sides_effective``, and ``grain_size_cm``, ``base_dir`` and the camera
            file's contents (``camera_file``) when known.
        """
        out: dict[str, Any] = {
            k: (list(v) if isinstance(v, tuple) else v)
            for k, v in vars(self.scene).items()
            if v is not None and not (k == "notes" and v == "")
        }
        out["px_per_cm_x_effective"] = self.px_per_cm_x
        out["px_per_cm_y_effective"] = self.px_per_cm_y
        out["sides_effective"] = list(self.sides)
        if self.material.grain_size_cm is not None:
            out["grain_size_cm"] = self.material.grain_size_cm
        if self.base_dir is not None:
            out["base_dir"] = str(self.base_dir)
        if self.camera is not None:
            out["camera_file"] = self.camera.to_dict()
        return out


def scene_from_mapping(values: Mapping[str, Any], *, base_dir: str | os.PathLike[str] | None = None,
                       where: str = "scene") -> Scene:
    """Build a :class:`Scene` from a parsed TOML mapping.

    Parameters
    ----------
    values : mapping
        The tables ``scene`` (required) and ``material``.
    base_dir : str or os.PathLike, optional
        Folder that relative paths (``background``) resolve against.
    where : str
        Name of the source for error messages (the file name).

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        Unknown tables or keys (named), missing required keys, bad values, a missing camera
        file or one that the scene's px/cm contradicts.
    """
    if not isinstance(values, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(values).__name__}")
    if "scene" not in values:
        unknown = [k for k in values if k not in ("scene", "material")]
        if unknown:
            raise ConfigError(f"{where}: unknown table {unknown[0]!r} (allowed: material, scene)")
        raise ConfigError(f"{where}: missing required table [scene] (with px_per_cm and heap_brightness)")
    top = from_mapping(_TopLevel, values, where=where)
    for name, table in (("scene", top.scene), ("material", top.material)):
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where}: [{name}] must be a table")
    table = dict(top.scene)
    camera = None
    if table.get("camera") is not None:
        camera = _read_camera(table["camera"], base_dir, where)
        table = _with_camera(table, camera, where)
    scene = from_mapping(SceneSection, table, where=f"{where} [scene]")
    material = from_mapping(MaterialSection, top.material, where=f"{where} [material]")
    return Scene(scene=scene, material=material, base_dir=Path(base_dir) if base_dir is not None else None,
                 camera=camera)


def _read_camera(name: Any, base_dir: str | os.PathLike[str] | None, where: str) -> CameraModel:
    from pileimg.io.camera import read_camera

    if not isinstance(name, str) or not name.strip():
        raise ConfigError(f"{where} [scene]: key 'camera' must be the camera file's name, got {name!r}")
    p = Path(name)
    if not p.is_absolute() and base_dir is not None:
        p = Path(base_dir) / p
    if not p.is_file():
        raise ConfigError(f"{where} [scene]: camera = {name!r}: no such file {p} (write it with 'pileimg calibrate')")
    return read_camera(p)


def _with_camera(table: dict[str, Any], camera: CameraModel, where: str) -> dict[str, Any]:
    """The ``[scene]`` table with px/cm and its uncertainty filled in from the camera file where the
    scene is silent; a scene value that contradicts the camera file is an error."""
    cam = {"x": (camera.px_per_cm_x, camera.px_per_cm_x_stderr / camera.px_per_cm_x),
           "y": (camera.px_per_cm_y, camera.px_per_cm_y_stderr / camera.px_per_cm_y)}
    given = {"x": table.get("px_per_cm", table.get("px_per_cm_x")), "y": table.get("px_per_cm", table.get("px_per_cm_y"))}
    u_scene = table.get("px_per_cm_rel_uncertainty", 0.0)
    u_scene = float(u_scene) if isinstance(u_scene, (int, float)) and not isinstance(u_scene, bool) else 0.0
    for axis, value in given.items():
        if not isinstance(value, (int, float)) or isinstance(value, bool) or value <= 0:
            continue  # absent (filled in below) or refused by SceneSection itself
        c, u_cam = cam[axis]
        diff = value / c - 1.0
        tol = max(CAMERA_SCALE_TOLERANCE, 3.0 * math.hypot(u_cam, u_scene))
        if abs(diff) > tol:
            key = "px_per_cm" if "px_per_cm" in table else f"px_per_cm_{axis}"
            raise ConfigError(
                f"{where} [scene]: {key} = {value:g} contradicts the camera file's px_per_cm_{axis} = {c:.6g} "
                f"(+-{100 * u_cam:.2g} %) by {100 * diff:+.2f} %: drop {key} from the scene (the camera file gives "
                f"it) or calibrate again")
    out = dict(table)
    if "px_per_cm" not in out and "px_per_cm_x" not in out and "px_per_cm_y" not in out:
        out["px_per_cm_x"], out["px_per_cm_y"] = camera.px_per_cm_x, camera.px_per_cm_y
    out.setdefault("px_per_cm_rel_uncertainty", camera.px_per_cm_rel_uncertainty)
    return out


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Read and validate a scene TOML file; relative paths in it resolve against its folder.

    Parameters
    ----------
    path : str or os.PathLike
        The scene file.

    Returns
    -------
    Scene

    Raises
    ------
    ConfigError
        A missing or malformed file, an unknown key (named) or a bad value.
    """
    p = Path(path)
    return scene_from_mapping(read_toml(p), base_dir=p.resolve().parent, where=str(p))
