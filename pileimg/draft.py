"""A draft scene file from the frames themselves: what ``pileimg init`` writes.

Everything the frames tell is detected, never asked, and written with a comment saying how
it was found:

* the **heap's brightness** against the background (:func:`pileimg.probe.detect_heap_brightness`);
* the **region of interest**, inside the cell's walls (:func:`pileimg.probe.roi_inside_walls`);
* the **plate's row and tilt** (:func:`pileimg.calibration.calibrate`, which detects them on
  the first frames). They are written as a comment only: ``analyze`` detects the plate on
  every run and carries its uncertainty into the error budget, which a typed row would not;
* **interlacing and field order** (the container's flag, else the combing of the fields) and
  the **frame rate** (the container's);
* the **sides** whose tail ends inside the region of interest.

Only the scale cannot be seen: it comes from a camera file (``pileimg calibrate``) or a
px/cm value. The grain size is left as a comment to fill in (it gives ``r = l / l_e``).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pileimg.calibration import Calibration, calibrate
from pileimg.errors import InputError
from pileimg.extraction import extract_frame
from pileimg.io.frames import Frame, FrameReader
from pileimg.probe import detect_cell_walls, detect_heap_brightness, roi_inside_walls
from pileimg.scene import Scene, scene_from_mapping
from pileimg.surface import Surface

__all__ = ["SceneDraft", "draft_scene", "DRAFT_FRAMES", "DRAFT_SCAN"]

log = logging.getLogger(__name__)

#: Every so many frames from the start of the input is looked at for a heap (its brightness) ...
DRAFT_FRAMES = 5
#: ... up to this many frames (a heap that grows from nothing shows only later).
DRAFT_SCAN = 100


@dataclass(frozen=True)
class SceneDraft:
    """A scene found in the frames, with how each value was found.

    Attributes
    ----------
    values : dict
        ``{"scene": {...}, "material": {...}}``: the keys written as TOML.
    notes : dict of str to str
        Key -> how it was found (the TOML comment).
    commented : dict of str to str
        Lines written commented out, ``"TABLE:key = value"`` -> why.
    scene : Scene
        The draft loaded, as ``analyze`` will see it.
    calibration : Calibration
        What :func:`pileimg.calibration.calibrate` found with it (plate, fields, rate).
    image : ndarray, shape (H, W)
        The first frame that shows the heap (undistorted when a camera file says so), for the preview.
    surface : Surface or None
        The surface detected on it.
    walls : (float or None, float or None)
        The cell walls' inner faces (px).
    source : str
        The input.
    """

    values: dict[str, dict[str, Any]]
    notes: dict[str, str]
    commented: dict[str, str]
    scene: Scene
    calibration: Calibration
    image: np.ndarray = field(repr=False)
    surface: Surface | None = field(default=None, repr=False)
    walls: tuple[float | None, float | None] = (None, None)
    source: str = ""

    def to_toml(self) -> str:
        """The draft scene file's text: every value with how it was found.

        Returns
        -------
        str
            TOML readable by :func:`pileimg.scene.load_scene`.
        """
        from pileimg.io.camera import toml_value

        lines = [f"# Draft scene for {self.source}, written by 'pileimg init' from the frames themselves.",
                 "# Every value says how it was found; check them against the preview image, then run",
                 "# 'pileimg analyze INPUT --scene THIS_FILE --out DIR'.", "[scene]"]
        for table in ("scene", "material"):
            if table == "material":
                lines += ["", "[material]"]
            for key, value in self.values.get(table, {}).items():
                note = self.notes.get(key)
                lines.append(f"{key} = {toml_value(value)}" + (f"  # {note}" if note else ""))
            for key, why in self.commented.items():
                where, _, text = key.partition(":")
                if where == table:
                    lines.append(f"# {text}  # {why}")
        return "\n".join(lines) + "\n"

    def summary_line(self) -> str:
        """One line for the terminal: brightness, plate, roi, fields, rate.

        Returns
        -------
        str
            The line.
        """
        sc = self.values["scene"]
        cal = self.calibration
        s = self.scene
        roi = sc.get("roi")
        fields = f"interlaced, {sc.get('field_order')} field first" if sc.get("interlaced") else "progressive"
        rate = sc.get("frame_rate")
        at = cal.base_apex_column if cal.base_apex_column is not None else 0.0
        return (f"heap {sc['heap_brightness']}; plate at row {float(cal.base.y_at(at)):.2f}"
                f" (tilt {cal.base.tilt_deg(s.px_per_cm_x, s.px_per_cm_y):+.3f} deg); "
                f"roi {list(roi) if roi is not None else 'whole frame'}; {fields}; "
                f"{f'{rate:g} frames/s' if rate else 'frame rate unknown'}; sides {', '.join(s.sides)}")


def _heap_frame(source: str | os.PathLike[str], undistort: Any) -> tuple[Frame, np.ndarray, Any, Any, str]:
    """The first frame (of every :data:`DRAFT_FRAMES`-th, up to :data:`DRAFT_SCAN` frames) that shows
    a heap whose brightness can be told: the frame, its (undistorted) image, the roi, the guess, why."""
    seen = 0
    roi: Any = None
    roi_why = ""
    for fr in FrameReader(source, fields=False, gray=True):
        if seen >= DRAFT_SCAN:
            break
        seen += 1
        if (seen - 1) % DRAFT_FRAMES:
            continue
        img = fr.image if undistort is None else undistort.apply(fr.image)
        if seen == 1:
            roi, roi_why = roi_inside_walls(img)
        guess = detect_heap_brightness(img, roi=roi)
        if guess is not None:
            return fr, img, roi, guess, roi_why
    if not seen:
        raise InputError(f"{source}: no frames to read")
    raise InputError(f"{source}: none of the first {seen} frame(s) shows a heap whose edge with the background can "
                     f"be told apart (a heap on a plate below a plain background); check the input")


def _sides(surface: Surface | None) -> tuple[list[str], str]:
    if surface is None:
        return ["right"], "no surface on the first frame: the default side"
    cut = [side for side, hit in (("left", surface.touches_left), ("right", surface.touches_right)) if hit]
    keep = [s for s in ("left", "right") if s not in cut]
    if not keep:
        return ["right"], "both tails reach the roi's edges (cut): the default side; widen the view if you can"
    if cut:
        return keep, f"the {cut[0]} tail reaches the roi's edge (cut) on the first frame"
    return keep, "both tails end inside the roi on the first frame"


def draft_scene(source: str | os.PathLike[str], *, out_dir: str | os.PathLike[str] = ".",
                camera: str | os.PathLike[str] | None = None, px_per_cm: float | None = None) -> SceneDraft:
    """Detect the scene of an input (video, image, image folder or multi-page TIFF).

    Parameters
    ----------
    source : str or os.PathLike
        The input.
    out_dir : str or os.PathLike
        Folder the scene file will be written to: the camera file's name is made relative to it.
    camera : str or os.PathLike, optional
        Camera file (``pileimg calibrate``): scale, its uncertainty and the lens. Or give
    px_per_cm : float, optional
        The scale (px/cm, square pixels).

    Returns
    -------
    SceneDraft

    Raises
    ------
    InputError
        No scale given (or both), no frames, or frames that do not show a heap against a
        background clearly enough to tell its brightness.
    """
    if (camera is None) == (px_per_cm is None):
        raise InputError("give the scale: a camera file (--camera camera.toml, from 'pileimg calibrate') or "
                         "--px-per-cm V, not both")
    if px_per_cm is not None and not (math.isfinite(px_per_cm) and px_per_cm > 0):
        raise InputError(f"--px-per-cm must be a positive number, got {px_per_cm!r}")
    src = str(source)
    out = Path(out_dir)
    section: dict[str, Any] = {}
    notes: dict[str, str] = {}
    cam_model = None
    if camera is not None:
        from pileimg.io.camera import read_camera

        cam_model = read_camera(camera)
        section["camera"] = os.path.relpath(Path(camera).resolve(), out.resolve())
        notes["camera"] = (f"px/cm {cam_model.px_per_cm_x:.5g} (x), {cam_model.px_per_cm_y:.5g} (y), "
                           f"lens up to {cam_model.max_distortion_px:.1f} px undone (pileimg calibrate)")
    else:
        section["px_per_cm"] = float(px_per_cm)  # type: ignore[arg-type]
        notes["px_per_cm"] = "given to pileimg init"
    und = None
    if cam_model is not None and cam_model.has_distortion:
        from pileimg.camera import Undistorter

        und = Undistorter(cam_model)
    first, image, roi, guess, roi_why = _heap_frame(source, und)
    section["heap_brightness"] = guess.heap_brightness
    notes["heap_brightness"] = guess.why
    if roi is not None:
        section["roi"] = list(roi)
        notes["roi"] = roi_why
    provisional = scene_from_mapping({"scene": {**section, "sides": ["left", "right"]}}, base_dir=out)
    container = None
    reader = FrameReader(source, fields=False, gray=True)
    if reader.kind == "video":
        from pileimg.io.container import probe_container

        try:
            container = probe_container(source)
        except (InputError, ImportError) as exc:
            log.warning("%s: container not readable by PyAV (%s): field order and rate unknown", src, exc)
    cal = calibrate(reader, provisional, container=container, source=src)
    surface = None
    try:
        res = extract_frame(dataclasses.replace(first, field=None), provisional,
                            dataclasses.replace(cal, fields=False))
        surface = res.surface
    except InputError as exc:
        log.info("%s: no surface on frame %d for the preview (%s)", src, first.index, exc)
    sides, sides_why = _sides(surface)
    section["sides"] = sides
    notes["sides"] = sides_why
    info = cal.info
    section["interlaced"] = bool(cal.fields)
    notes["interlaced"] = f"detected: {info.get('fields_why', '')}"
    if cal.fields:
        section["field_order"] = {"tff": "top", "bff": "bottom"}[cal.field_order]
        notes["field_order"] = f"detected: {info.get('field_order_why', '')}"
    commented: dict[str, str] = {}
    if cam_model is None:
        commented["scene:px_per_cm_rel_uncertainty = 0.002"] = (
            "the scale's relative 1-sigma: without it the error budget's px/cm term is 0 (a camera file from "
            "'pileimg calibrate' gives it)")
    if cal.frame_rate is not None:
        section["frame_rate"] = float(cal.frame_rate)
        notes["frame_rate"] = f"detected: {info.get('frame_rate_source', '')}"
    else:
        commented["scene:frame_rate = 25.0"] = "the input does not say: set it for times in seconds"
    b = cal.base
    tilt = b.tilt_deg(provisional.px_per_cm_x, provisional.px_per_cm_y)
    at = cal.base_apex_column if cal.base_apex_column is not None else 0.0
    commented[f"scene:base_y_px = {float(b.y_at(at)):.2f}"] = (
        f"detected (not set: analyze detects the plate on every run and puts its uncertainty in the budget): "
        f"{cal.base_why}; tilt {tilt:+.3f} deg")
    commented["material:grain_size_cm = 0.05"] = "not visible in the frames: the grain diameter (cm) gives r = l/l_e"
    values = {"scene": section, "material": {}}
    scene = scene_from_mapping({"scene": section}, base_dir=out)
    return SceneDraft(values=values, notes=notes, commented=commented, scene=scene, calibration=cal, image=image,
                      surface=surface, walls=detect_cell_walls(image), source=src)
