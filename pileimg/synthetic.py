"""Synthetic frames of a 2-D heap with a known surface, for tests and benchmarks.

The heap is symmetric about a vertical apex axis; each side follows the tail
model of Alonso & Herrmann, eq. (3) (dry) or eq. (6) (wet), through
:class:`pileimg.models.DryTail` / :class:`pileimg.models.WetTail`, shifted
outwards by ``shift`` (translational growth)::

    x_side(h) = x_model(h) + shift          (cm, from the apex axis; h in cm above the base)

so that growing the heap by a shift ``s`` moves both straight flanks out by
``s`` and lifts the apex to the height where ``x_model(h) = -s``.

Geometry and ground truth
-------------------------
Pixel centres are at integer (row, column); column ``j`` covers ``x`` in
``[j - 0.5, j + 0.5]``, row 0's top edge is ``y = -0.5``; rows grow downwards.
The continuous surface is ``y_s(x) = base_y_px - px_per_cm_y * h(|x - apex_x_px| / px_per_cm_x)``.
Frames are box-filtered (anti-aliased): each pixel's heap coverage is the
fraction of its area below the surface, with the vertical integral exact and
``supersample`` sub-columns per pixel across.

**Definition of the true surface**: ``y_true[j]`` is the mean of ``y_s`` over
the column ``[j - 0.5, j + 0.5]`` (64-point midpoint rule; error < 0.005 px,
largest in the apex column). It is the row of the area-equivalent step edge,
i.e. where the column's coverage crosses 50%: in a noise-free, texture-free,
unblurred frame, ``y_true[j] = -0.5 + sum_i (1 - coverage[i, j])`` over the
rows above the plate. Blur, noise, texture and JPEG change the image, not the
truth. Columns outside the glass cell (or under its wall bars) have
``y_true = NaN``.

Tilt rotates the whole geometry (heap and base line) counter-clockwise as
displayed by ``tilt_deg`` (base line rising to the right) about the point
``(apex_x_px, base_y_px)``. Interlaced frames comb two fields rendered at two
shifts: frame rows 0, 2, ... (field 0) from the first, rows 1, 3, ... (field 1)
from the second.

This module is array-only; :func:`write_scene` writes files through :mod:`pileimg.io`.
Scenes given as plain data (specs) are rendered by :mod:`pileimg.specs`; lenses and
calibration targets are in :mod:`pileimg.targets`.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pileimg.errors import InputError
from pileimg.models import DryTail, WetTail
from pileimg.targets import Lens, distort_image

__all__ = [
    "HeapScene",
    "FrameTruth",
    "render_frame",
    "render_sequence",
    "grain_texture",
    "surface_rows",
    "frame_truth",
    "write_scene",
]

logger = logging.getLogger(__name__)

_TRUTH_SAMPLES = 64  # sub-columns of the midpoint rule defining y_true


@dataclass(frozen=True)
class HeapScene:
    """Everything that defines a synthetic heap scene (lengths in cm unless ``_px``).

    Parameters
    ----------
    model : {"dry", "wet"}
        Eq. (3) or eq. (6) of the paper.
    gamma, l_e_cm, h_m_cm, c_per_cm : float
        Model parameters: tan of the angle of repose, extra displacement ``l_e``
        (cm), apex height at zero shift ``h_m`` (cm), wet coefficient ``c`` (1/cm; wet only).
        Any ``c`` without an overhang below the apex is accepted, about ``c < 1 / (2 h_m)``.
        The paper's Fig. 4 strength, ``c = (sqrt(3)/2) c' eta`` with ``c' = 0.39`` and
        ``eta = 0.005``, is 0.0017 per grain: 0.034 /cm for 0.5 mm polenta, which a heap
        up to about 14.5 cm high takes (a 16 cm heap up to c = 0.031 /cm).
    px_per_cm_x, px_per_cm_y : float
        Image scale (px/cm).
    width, height : int
        Frame size (px).
    apex_x_px, base_y_px : float or None
        Apex column and plate-surface row (px); default: centre column, ``height - 60``.
    heap_brightness : {"brighter", "darker"}
        The heap against the background.
    background_level, contrast, plate_level : float
        Grey levels: background, heap minus background (absolute, sign from
        ``heap_brightness``), plate.
    grain_size_cm : float or None
        Grain diameter for the texture of packed spheres; None: uniform heap.
    texture_contrast : float
        Depth of the texture modulation of the heap level (0..1).
    illumination_gradient : (float, float)
        Relative change of the illumination across the width and down the height
        (e.g. ``(0.3, 0)``: 30% brighter at the right than at the left).
    noise_sigma : float
        Gaussian noise, grey levels (standard deviation).
    blur_sigma_px : float
        Gaussian blur of the optics (px); 0 = none.
    tilt_deg : float
        Rotation of the geometry (degrees, counter-clockwise as displayed).
    interlaced : bool
        Comb two fields from two times into each frame.
    jpeg_quality : int or None
        Re-encode each frame as JPEG at this quality (codec artefacts).
    plate : bool
        Draw the base plate below the base line (else background there).
    cell_x_px : (float, float) or None
        Inner faces of the left and right glass-cell walls (px); the heap lies between them.
    cell_wall_px : float
        Width of each wall bar (px): a dark bar with a bright line on its inner side.
    supersample : int
        Sub-columns per pixel for anti-aliasing.
    heap : bool
        Draw the heap; False gives an empty cell (background frames, "no heap" tests).
    """

    model: str = "dry"
    gamma: float = 0.98
    l_e_cm: float = 0.15
    h_m_cm: float = 9.0
    c_per_cm: float = 0.0
    px_per_cm_x: float = 40.0
    px_per_cm_y: float = 40.0
    width: int = 1200
    height: int = 1000
    apex_x_px: float | None = None
    base_y_px: float | None = None
    heap_brightness: str = "brighter"
    background_level: float = 50.0
    contrast: float = 130.0
    plate_level: float = 115.0
    grain_size_cm: float | None = None
    texture_contrast: float = 0.3
    illumination_gradient: tuple[float, float] = (0.0, 0.0)
    noise_sigma: float = 0.0
    blur_sigma_px: float = 0.0
    tilt_deg: float = 0.0
    interlaced: bool = False
    jpeg_quality: int | None = None
    plate: bool = True
    cell_x_px: tuple[float, float] | None = None
    cell_wall_px: float = 6.0
    supersample: int = 16
    heap: bool = True

    def __post_init__(self) -> None:
        if self.model not in ("dry", "wet"):
            raise InputError(f"model must be 'dry' or 'wet', got {self.model!r}")
        if self.heap_brightness not in ("brighter", "darker"):
            raise InputError(f"heap_brightness must be 'brighter' or 'darker', got {self.heap_brightness!r}")
        for name in ("gamma", "h_m_cm", "px_per_cm_x", "px_per_cm_y"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v!r}")
        if not (math.isfinite(self.l_e_cm) and self.l_e_cm >= 0):
            raise InputError(f"l_e_cm must be >= 0, got {self.l_e_cm!r}")
        if self.model == "dry" and self.c_per_cm != 0.0:
            raise InputError("c_per_cm is only used by the wet model; set model='wet'")
        if self.width < 8 or self.height < 8:
            raise InputError(f"frame too small: {self.width} x {self.height} px")
        if not 1 <= self.supersample <= 256:
            raise InputError(f"supersample must be in 1..256, got {self.supersample}")
        if abs(self.tilt_deg) > 20:
            raise InputError(f"tilt_deg must be within +-20 degrees, got {self.tilt_deg}")
        if self.grain_size_cm is not None and not self.grain_size_cm * min(self.px_per_cm_x, self.px_per_cm_y) >= 2:
            raise InputError("grain_size_cm must be at least 2 px at the image scale")
        if self.jpeg_quality is not None and not 1 <= self.jpeg_quality <= 100:
            raise InputError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")
        if not 0 <= self.texture_contrast <= 1:
            raise InputError(f"texture_contrast must be in 0..1, got {self.texture_contrast}")
        if self.noise_sigma < 0 or self.blur_sigma_px < 0:
            raise InputError("noise_sigma and blur_sigma_px must be >= 0")
        if self.cell_x_px is not None and not self.cell_x_px[0] < self.cell_x_px[1]:
            raise InputError(f"cell_x_px must be (left, right) with left < right, got {self.cell_x_px}")
        h_star = self.tail.overhang_h
        if h_star is not None:
            raise InputError(f"wet model overhangs (dx/dh changes sign at h = {h_star:.4g} cm < h_m = "
                             f"{self.h_m_cm:.4g} cm): lower c_per_cm")

    # --- derived quantities ----------------------------------------------------------------
    @property
    def tail(self) -> DryTail | WetTail:
        """The side profile model at zero shift (lengths in cm)."""
        if self.model == "dry":
            return DryTail(self.gamma, self.l_e_cm, self.h_m_cm)
        return WetTail(self.gamma, self.l_e_cm, self.h_m_cm, self.c_per_cm)

    @property
    def apex_x(self) -> float:
        """Apex column (px)."""
        return (self.width - 1) / 2.0 if self.apex_x_px is None else float(self.apex_x_px)

    @property
    def base_y(self) -> float:
        """Plate-surface row at the apex column (px)."""
        return self.height - 60.0 if self.base_y_px is None else float(self.base_y_px)

    @property
    def heap_level(self) -> float:
        """Grey level of the (untextured) heap."""
        sign = 1.0 if self.heap_brightness == "brighter" else -1.0
        return self.background_level + sign * self.contrast

    def x_of_h(self, h_cm: ArrayLike, *, shift_px: float = 0.0) -> NDArray[np.float64]:
        """True side profile ``x(h)`` at heights ``h_cm`` > 0 for a given shift.

        Parameters
        ----------
        h_cm : array_like
            Heights above the base (cm), ``> 0``, any shape.
        shift_px : float
            Outward shift of the sides (px along the base).

        Returns
        -------
        ndarray
            Distances from the apex axis (cm), shape of ``h_cm``.
        """
        return self.tail.x_of_h(h_cm) + shift_px / self.px_per_cm_x

    def apex_height_cm(self, *, shift_px: float = 0.0) -> float:
        """Height of the apex above the base for a given shift.

        Parameters
        ----------
        shift_px : float
            Outward shift of the sides (px along the base).

        Returns
        -------
        float
            The apex height (cm): the ``h_m`` of the shifted profile in eq. (3) / (6).
        """
        return float(self.tail.h_of_x(np.array([-shift_px / self.px_per_cm_x]))[0])

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> HeapScene:
        """Inverse of :meth:`to_dict` (lists become tuples).

        Parameters
        ----------
        values : dict
            Options by field name.

        Returns
        -------
        HeapScene

        Raises
        ------
        InputError
            An unknown key (named) or a bad value.
        """
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - names)
        if unknown:
            raise InputError(f"HeapScene: unknown option {unknown[0]!r}")
        kw = dict(values)
        for key in ("illumination_gradient", "cell_x_px"):
            if kw.get(key) is not None:
                kw[key] = tuple(float(v) for v in kw[key])
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict of all options.

        Returns
        -------
        dict
            Field name to value (tuples as lists).
        """
        d = asdict(self)
        d["illumination_gradient"] = list(self.illumination_gradient)
        if self.cell_x_px is not None:
            d["cell_x_px"] = list(self.cell_x_px)
        return d


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one rendered frame (px, frame coordinates).

    Attributes
    ----------
    y_true_px : ndarray, shape (W,)
        True surface row per column (column mean of the surface; NaN outside the cell).
    base_y_of_x : ndarray, shape (W,)
        Plate-surface row per column (px).
    apex_x_px, apex_y_px : float
        Position of the apex (px).
    base_y_px : float
        Plate-surface row at the apex column (px).
    shift_px : float
        Horizontal shift of the sides (px along the base).
    tilt_deg : float
        Tilt of the geometry (degrees).
    fields : tuple of FrameTruth or None
        For interlaced frames, the truth of field 0 (frame rows 0, 2, ...) and
        field 1 (rows 1, 3, ...), in frame rows; in a field's own half-height
        rows the surface is at ``(y - field) / 2``. The frame's ``y_true_px``,
        ``apex_*`` and ``shift_px`` are then the means of the two fields.
    """

    y_true_px: NDArray[np.float64]
    base_y_of_x: NDArray[np.float64]
    apex_x_px: float
    apex_y_px: float
    base_y_px: float
    shift_px: float
    tilt_deg: float
    fields: tuple[FrameTruth, FrameTruth] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (scalars; arrays as lists with NaN as None).

        Returns
        -------
        dict
            ``apex_x_px``, ``apex_y_px``, ``base_y_px``, ``shift_px``, ``tilt_deg`` (px, degrees)
            and, for an interlaced frame, the fields' summaries.
        """
        d: dict[str, Any] = {
            "apex_x_px": self.apex_x_px, "apex_y_px": self.apex_y_px, "base_y_px": self.base_y_px,
            "shift_px": self.shift_px, "tilt_deg": self.tilt_deg,
        }
        if self.fields is not None:
            d["fields"] = [f.to_dict() for f in self.fields]
        return d


# --- geometry ------------------------------------------------------------------------------------
def surface_rows(scene: HeapScene, x_px: ArrayLike, *, shift_px: float = 0.0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Continuous surface and base rows at image abscissae *x_px* (px).

    Parameters
    ----------
    scene : HeapScene
        The rendering options (heap lengths in cm, image geometry in px).
    x_px : array_like
        Horizontal positions (px, any shape).
    shift_px : float
        Outward shift of both sides (px).

    Returns
    -------
    y_surface, y_base : ndarray
        Rows (px, sub-pixel) of the heap surface and the plate surface; the
        surface is ``+inf`` where there is no heap (outside the glass cell, or ``heap=False``).
    """
    x = np.asarray(x_px, dtype=float)
    sx, sy = scene.px_per_cm_x, scene.px_per_cm_y
    xa, yb = scene.apex_x, scene.base_y
    tail = scene.tail
    s_cm = shift_px / sx
    alpha = math.radians(scene.tilt_deg)
    if alpha == 0.0:
        h = tail.h_of_x(np.abs(x - xa) / sx - s_cm)
        ys = yb - sy * h
        yb_arr = np.full_like(x, yb)
    else:
        ys, yb_arr = _tilted_surface(scene, x, s_cm, alpha)
    if scene.cell_x_px is not None:
        left, right = scene.cell_x_px
        ys = np.where((x < left) | (x > right), np.inf, ys)
    if not scene.heap:
        ys = np.full_like(ys, np.inf)
    return ys, yb_arr


def _tilted_surface(scene: HeapScene, x: NDArray[np.float64], s_cm: float, alpha: float
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    # Parametric curve (u, v) = (+-d, h(d)) in px, rotated, then read as y(x) by interpolation
    # on a 1/20 px grid (linear interpolation error ~ curvature * 3e-4 px^2: negligible).
    sx, sy = scene.px_per_cm_x, scene.px_per_cm_y
    xa, yb = scene.apex_x, scene.base_y
    reach = float(np.max(np.abs(x - xa))) / math.cos(alpha) + 4 * scene.width * abs(math.sin(alpha)) + 4.0
    d = np.arange(0.0, reach + 0.05, 0.05)
    v = sy * scene.tail.h_of_x(d / sx - s_cm)
    u = np.concatenate([-d[::-1], d[1:]])
    v = np.concatenate([v[::-1], v[1:]])
    ca, sa = math.cos(alpha), math.sin(alpha)
    xr = xa + u * ca - v * sa
    yr = yb - (u * sa + v * ca)
    if np.any(np.diff(xr) <= 0):
        raise InputError("tilt too large for this heap: the tilted surface is not a function of x")
    ys = np.interp(x, xr, yr)
    yb_arr = yb - (x - xa) * math.tan(alpha)
    return ys, yb_arr


def _subcolumns(width: int, n: int) -> NDArray[np.float64]:
    """Sub-column centres, shape (W, n)."""
    j = np.arange(width, dtype=float)[:, None]
    return j - 0.5 + (np.arange(n, dtype=float)[None, :] + 0.5) / n


def _coverage_below(y_sub: NDArray[np.float64], height: int, top: int = 0) -> NDArray[np.float32]:
    """Fraction of each pixel below the curve sampled at sub-columns ``y_sub`` (W, n), for rows
    ``top .. height - 1``: shape (height - top, W).

    The vertical integral is exact: ``cov[i, j] = mean_k clip(i + 0.5 - y[j, k], 0, 1)``.
    Only a band of rows around the curve is computed per column.
    """
    ymin = np.min(y_sub, axis=1)
    ymax = np.max(y_sub, axis=1)
    big = float(height + 2)
    r0 = np.clip(np.floor(np.clip(ymin, -2.0, big) + 0.5), top, height).astype(np.int64)  # rows < r0: 0
    r1 = np.clip(np.ceil(np.clip(ymax, -2.0, big) + 0.5), top, height).astype(np.int64)   # rows >= r1: 1
    rows = np.arange(top, height)[:, None]
    cov = (rows >= r1[None, :]).astype(np.float32)
    band = int(np.max(r1 - r0)) if r1.size else 0
    if band > 0:
        b = np.arange(band)[:, None]
        ri = r0[None, :] + b  # (band, W)
        yc = np.clip(y_sub, -2.0, big)
        vals = np.clip(ri[:, :, None] + 0.5 - yc[None, :, :], 0.0, 1.0).mean(axis=2)
        inside = ri < r1[None, :]
        cols = np.broadcast_to(np.arange(y_sub.shape[0])[None, :], ri.shape)
        cov[ri[inside] - top, cols[inside]] = vals[inside]
    return cov


def _column_box(width: int, a: float, b: float) -> NDArray[np.float32]:
    """Fraction of each column covered by the interval [a, b] (px), shape (W,)."""
    j = np.arange(width, dtype=float)
    return np.clip(np.minimum(b, j + 0.5) - np.maximum(a, j - 0.5), 0.0, 1.0).astype(np.float32)


def frame_truth(scene: HeapScene, shift_px: float = 0.0) -> FrameTruth:
    """Ground truth of a (non-interlaced) frame at *shift_px* without rendering it (see the module notes).

    Parameters
    ----------
    scene : HeapScene
        The rendering options.
    shift_px : float
        Outward shift of the sides (px along the base).

    Returns
    -------
    FrameTruth
        True surface row per column (px) and the apex and base positions.
    """
    xs = _subcolumns(scene.width, _TRUTH_SAMPLES)
    ys, yb = surface_rows(scene, xs, shift_px=shift_px)
    y_true = ys.mean(axis=1)
    if scene.cell_x_px is not None:
        left, right = scene.cell_x_px
        j = np.arange(scene.width, dtype=float)
        y_true = np.where((j - 0.5 < left) | (j + 0.5 > right), np.nan, y_true)
    h_apex = scene.apex_height_cm(shift_px=shift_px) * scene.px_per_cm_y if scene.heap else math.nan
    if not scene.heap:
        y_true = np.full(scene.width, np.nan)
    alpha = math.radians(scene.tilt_deg)
    return FrameTruth(
        y_true_px=y_true,
        base_y_of_x=yb.mean(axis=1),
        apex_x_px=scene.apex_x - h_apex * math.sin(alpha),
        apex_y_px=scene.base_y - h_apex * math.cos(alpha),
        base_y_px=scene.base_y,
        shift_px=float(shift_px),
        tilt_deg=scene.tilt_deg,
    )


# --- texture and image ---------------------------------------------------------------------------
def grain_texture(shape: tuple[int, int], grain_px: float, *, rng: np.random.Generator) -> NDArray[np.float32]:
    """Texture of packed spheres seen from the front: 1 at sphere centres, 0 in the gaps.

    Parameters
    ----------
    shape : (H, W)
        Image shape (px).
    grain_px : float
        Sphere diameter (px).
    rng : numpy.random.Generator
        Source of the jitter of the hexagonal packing and of the sizes.

    Returns
    -------
    ndarray of float32, shape (H, W), values in [0, 1]
    """
    H, W = shape
    if grain_px < 2:
        raise InputError(f"grain size must be at least 2 px, got {grain_px}")
    dy = grain_px * math.sqrt(3) / 2
    nr = int(math.ceil(H / dy)) + 5
    nc = int(math.ceil(W / grain_px)) + 4
    jitter = 0.12 * grain_px
    # the packing's origin is random: a fixed one would put the rows of grains at the same
    # height above the plate in every heap (a bias common to all renders of a scene)
    ox, oy = rng.uniform(0.0, grain_px), rng.uniform(0.0, 2.0 * dy)
    cx = (np.arange(nc)[None, :] - 1) * grain_px + (np.arange(nr)[:, None] % 2) * grain_px / 2 - ox
    cx = cx + rng.uniform(-jitter, jitter, (nr, nc))
    cy = (np.arange(nr)[:, None] - 1) * dy - oy + rng.uniform(-jitter, jitter, (nr, nc))
    rad = grain_px / 2 * rng.uniform(0.85, 1.0, (nr, nc))
    yy = np.arange(H, dtype=np.float32)[:, None]
    xx = np.arange(W, dtype=np.float32)[None, :]
    best = np.zeros((H, W), dtype=np.float32)
    r_guess = np.clip(np.rint((yy + oy) / dy).astype(np.int64) + 1, 0, nr - 1)
    for dr in (-1, 0, 1):
        r = np.clip(r_guess + dr, 0, nr - 1)
        off = (r % 2) * grain_px / 2
        c_guess = np.rint((xx + ox - off) / grain_px).astype(np.int64) + 1
        for dc in (-1, 0, 1):
            c = np.clip(c_guess + dc, 0, nc - 1)
            d2 = (xx - cx[r, c]) ** 2 + (yy - cy[r, c]) ** 2
            shade = np.sqrt(np.clip(1.0 - d2 / rad[r, c] ** 2, 0.0, 1.0))
            np.maximum(best, shade.astype(np.float32), out=best)
    return best


def _clean_image(scene: HeapScene, shift_px: float, texture: NDArray[np.float32] | None) -> NDArray[np.float32]:
    """Noise-free float image of the scene at one shift (optics blur included)."""
    H, W = scene.height, scene.width
    xs = _subcolumns(W, scene.supersample)
    ys, yb = surface_rows(scene, xs, shift_px=shift_px)
    ys = np.minimum(ys, yb)  # outside the cell: no heap, the plate still below the base line
    bg = np.float32(scene.background_level)
    plate = np.float32(scene.plate_level if scene.plate else scene.background_level)
    img = np.full((H, W), bg, dtype=np.float32)
    # rows above the apex hold background only: compute the slab below it
    top = int(np.clip(np.floor(np.min(ys) + 0.5), 0, H))
    if top < H:
        below_surface = _coverage_below(ys, H, top)
        below_base = _coverage_below(yb, H, top)
        slab = img[top:]
        # bg (1 - A_s) + heap (A_s - A_b) + plate A_b, with A_s >= A_b (the surface never dips below the base)
        if texture is None:
            heap = np.float32(scene.heap_level)
            slab += (heap - bg) * below_surface
            slab += (plate - heap) * below_base
        else:
            heap_arr = np.float32(scene.heap_level) * (np.float32(1.0 - scene.texture_contrast)
                                                       + np.float32(scene.texture_contrast) * texture[top:])
            tmp = heap_arr - bg
            tmp *= below_surface
            slab += tmp
            np.subtract(plate, heap_arr, out=tmp)
            tmp *= below_base
            slab += tmp
    if scene.cell_x_px is not None:
        left, right = scene.cell_x_px
        w = scene.cell_wall_px
        for a, b, level in ((left - w, left, 15.0), (left - 1.5, left, 235.0),
                            (right, right + w, 15.0), (right, right + 1.5, 235.0)):
            box = _column_box(W, a, b)
            idx = np.nonzero(box)[0]
            img[:, idx] = img[:, idx] * (1.0 - box[idx]) + np.float32(level) * box[idx]
    gx, gy = scene.illumination_gradient
    if gx:
        img *= (1.0 + gx * (np.arange(W, dtype=np.float32) / max(W - 1, 1) - 0.5)).astype(np.float32)[None, :]
    if gy:
        img *= (1.0 + gy * (np.arange(H, dtype=np.float32) / max(H - 1, 1) - 0.5)).astype(np.float32)[:, None]
    if scene.blur_sigma_px > 0:
        # cv2's stubs type every image as MatLike; the blur keeps the 2-D float32 image
        img = cast("np.ndarray[tuple[int, int], np.dtype[np.float32]]",
                   cv2.GaussianBlur(img, (0, 0), scene.blur_sigma_px, borderType=cv2.BORDER_REPLICATE))
    return img


def _lensed(img: NDArray[np.float32], lens: Lens | None) -> NDArray[np.float32]:
    return img if lens is None else distort_image(img, lens)


def render_frame(
    scene: HeapScene,
    shift_px: float = 0.0,
    *,
    rng: np.random.Generator | None = None,
    texture: NDArray[np.float32] | None = None,
    shift_px_bottom: float | None = None,
    float_image: bool = False,
    lens: Lens | None = None,
) -> tuple[NDArray[Any], FrameTruth]:
    """Render one frame and its ground truth.

    Parameters
    ----------
    scene : HeapScene
        The rendering options (heap lengths in cm, image geometry in px).
    shift_px : float
        Outward shift of both sides (px), of field 0 for interlaced scenes.
    rng : numpy.random.Generator, optional
        Source of noise (and of the texture if *texture* is None). Required when
        the scene has noise or texture.
    texture : ndarray (H, W), optional
        Grain texture from :func:`grain_texture` (keeps grains fixed across frames).
    shift_px_bottom : float, optional
        Shift of field 1 for interlaced scenes (default: *shift_px*).
    float_image : bool
        Return the float32 image before noise, rounding and JPEG (for tests).
    lens : Lens, optional
        Seen through this lens (:func:`distort_image`, before the noise); the truth stays in
        the undistorted (pinhole) image's pixels.

    Returns
    -------
    image : ndarray, shape (H, W), uint8 (float32 if *float_image*)
    truth : FrameTruth
    """
    needs_rng = scene.noise_sigma > 0 or (scene.grain_size_cm is not None and texture is None)
    if needs_rng and rng is None:
        raise InputError("render_frame: this scene has noise or texture; pass rng=np.random.default_rng(seed)")
    if texture is None and scene.grain_size_cm is not None:
        assert rng is not None
        texture = grain_texture((scene.height, scene.width),
                                scene.grain_size_cm * min(scene.px_per_cm_x, scene.px_per_cm_y), rng=rng)
    if texture is not None and texture.shape != (scene.height, scene.width):
        raise InputError(f"texture shape {texture.shape} differs from the frame ({scene.height}, {scene.width})")
    if scene.interlaced:
        s1 = shift_px if shift_px_bottom is None else float(shift_px_bottom)
        top = _lensed(_clean_image(scene, shift_px, texture), lens)
        bottom = _lensed(_clean_image(scene, s1, texture), lens)
        img = top
        img[1::2] = bottom[1::2]
        t0, t1 = frame_truth(scene, shift_px), frame_truth(scene, s1)
        truth = FrameTruth(
            y_true_px=(t0.y_true_px + t1.y_true_px) / 2, base_y_of_x=t0.base_y_of_x,
            apex_x_px=(t0.apex_x_px + t1.apex_x_px) / 2, apex_y_px=(t0.apex_y_px + t1.apex_y_px) / 2,
            base_y_px=t0.base_y_px, shift_px=(t0.shift_px + t1.shift_px) / 2, tilt_deg=scene.tilt_deg,
            fields=(t0, t1),
        )
    else:
        img = _lensed(_clean_image(scene, shift_px, texture), lens)
        truth = frame_truth(scene, shift_px)
    if float_image:
        return img, truth
    if scene.noise_sigma > 0:
        assert rng is not None
        noise = rng.standard_normal(img.shape, dtype=np.float32)
        noise *= np.float32(scene.noise_sigma)
        img = img + noise
    np.rint(img, out=img)
    out = np.clip(img, 0, 255).astype(np.uint8)
    if scene.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(scene.jpeg_quality)])
        if not ok:  # pragma: no cover
            raise InputError("JPEG encoding failed")
        decoded = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        assert decoded is not None  # the buffer was just encoded from a valid image
        out = cast("NDArray[np.uint8]", decoded)
    return out, truth


def render_sequence(
    scene: HeapScene,
    shifts_px: ArrayLike,
    *,
    seed: int | np.random.SeedSequence = 0,
    lens: Lens | None = None,
) -> Iterator[tuple[NDArray[np.uint8], FrameTruth]]:
    """Render a growing heap frame by frame (a generator: constant memory).

    Parameters
    ----------
    scene : HeapScene
        The rendering options (heap lengths in cm, image geometry in px).
    shifts_px : array_like, shape (n,) or (n, 2)
        Shift of each frame (px); for interlaced scenes either (top, bottom)
        pairs, or one value per frame with the bottom field half-way to the
        next frame's shift (the last frame continues the last increment).
    seed : int or SeedSequence
        Root seed: the grain texture (fixed for the sequence) and each frame's
        noise come from its ``spawn``-ed children, so frame k is the same
        whatever the number of frames.
    lens : Lens, optional
        Seen through this lens (:func:`render_frame`).

    Yields
    ------
    image : ndarray of uint8, shape (H, W)
    truth : FrameTruth
    """
    s = np.asarray(shifts_px, dtype=float)
    if s.ndim == 1 and scene.interlaced:
        if s.size == 0:
            raise InputError("render_sequence: no shifts")
        step = np.diff(s, append=s[-1] + (s[-1] - s[-2] if s.size > 1 else 0.0))
        s = np.stack([s, s + step / 2], axis=1)
    if s.ndim not in (1, 2) or (s.ndim == 2 and s.shape[1] != 2) or s.shape[0] == 0:
        raise InputError(f"shifts_px must have shape (n,) or (n, 2), got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise InputError("shifts_px has NaN or infinite values")
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    tex_seq, frames_seq = ss.spawn(2)
    texture = None
    if scene.grain_size_cm is not None:
        texture = grain_texture((scene.height, scene.width),
                                scene.grain_size_cm * min(scene.px_per_cm_x, scene.px_per_cm_y),
                                rng=np.random.default_rng(tex_seq))
    for k, child in enumerate(frames_seq.spawn(s.shape[0])):
        rng = np.random.default_rng(child)
        if s.ndim == 2:
            yield render_frame(scene, float(s[k, 0]), rng=rng, texture=texture, shift_px_bottom=float(s[k, 1]),
                               lens=lens)
        else:
            yield render_frame(scene, float(s[k]), rng=rng, texture=texture, lens=lens)


def write_scene(
    scene: HeapScene,
    shifts_px: ArrayLike,
    out: str | os.PathLike[str],
    *,
    seed: int = 0,
    fps: float = 25.0,
    video_name: str | None = "heap.avi",
    frames_pattern: str | None = None,
    frames_at: Sequence[int] | None = None,
    lens: Lens | None = None,
) -> dict[str, Any]:
    """Render a sequence and write it as a video and/or image files, with the truth.

    Parameters
    ----------
    scene : HeapScene
        The rendering options (heap lengths in cm, image geometry in px).
    shifts_px : array_like
        As in :func:`render_sequence`.
    out : str or path
        Output folder.
    seed : int
        Root seed.
    fps : float
        Video frame rate (frames/s).
    video_name : str or None
        Video file in *out* (extension picks the codec, see :func:`pileimg.io.write_video`); None: no video.
    frames_pattern : str or None
        Image files in *out* (e.g. ``"frame_{index:03d}.png"``); None: none.
    frames_at : sequence of int, optional
        Frame numbers written as images (default: all, when *frames_pattern* is given).
    lens : Lens, optional
        Seen through this lens (:func:`render_frame`); recorded in the returned truth.

    Returns
    -------
    dict
        Truth: scene options, seed and per-frame ``shift_px``, ``apex_x_px``,
        ``apex_y_px`` (also returned are the ``y_true_px`` arrays under ``"y_true_px"``).
    """
    from pileimg.io.frames import write_frames, write_video

    chosen = None if frames_at is None else {int(k) for k in frames_at}
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    truths: list[FrameTruth] = []
    images_written: list[str] = []

    def frames() -> Iterator[NDArray[np.uint8]]:
        for k, (img, truth) in enumerate(render_sequence(scene, shifts_px, seed=seed, lens=lens)):
            truths.append(truth)
            if frames_pattern is not None and (chosen is None or k in chosen):
                name = frames_pattern.format(index=k, field="")
                write_frames([img], out_dir, name.replace("{", "{{").replace("}", "}}"))
                images_written.append(name)
            yield img

    logger.debug("rendering %d frames of %s into %s", np.shape(shifts_px)[0], scene.model, out_dir)
    if video_name is not None:
        write_video(frames(), out_dir / video_name, fps=fps)
    else:
        for _ in frames():
            pass
    return {
        "scene": scene.to_dict(),
        "seed": seed,
        "fps": fps,
        "video": video_name,
        "images": images_written,
        "frames": [{"index": k, **t.to_dict()} for k, t in enumerate(truths)],
        "y_true_px": [t.y_true_px for t in truths],
        **({"lens": lens.to_dict()} if lens is not None else {}),
    }
