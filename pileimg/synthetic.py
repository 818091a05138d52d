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

Scene specs
-----------
A *spec* is plain data (a JSON/TOML-ready dict) naming a whole rendered experiment:
every :class:`HeapScene` option (``model``, ``gamma``, ``l_e_cm``, ``h_m_cm``,
``c_per_cm`` for a wet heap, ``grain_size_cm``, ``blur_sigma_px``, ``noise_sigma``,
``illumination_gradient``, ``tilt_deg``, ``jpeg_quality``, ``base_y_px``, ...) plus the
keys of :data:`SPEC_KEYS` (frames, and the analysis's view of the scene).
:func:`render_spec` turns a spec and a seed into frames with their truth;
:func:`render_heaps` renders independent heaps of one spec (seeds spawned from one root).

This module is array-only; :func:`write_scene` writes files through :mod:`pileimg.io`.
"""

from __future__ import annotations

import functools
import logging
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pileimg.errors import InputError
from pileimg.models import DryTail, WetTail

__all__ = [
    "HeapScene",
    "FrameTruth",
    "render_frame",
    "render_sequence",
    "grain_texture",
    "surface_rows",
    "frame_truth",
    "write_scene",
    "SPEC_KEYS",
    "RenderedScene",
    "scene_from_spec",
    "render_spec",
    "render_heaps",
    "Lens",
    "distort_image",
    "render_chessboard",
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


# --- scene specs (plain data) -------------------------------------------------------------------
#: Spec keys beyond the :class:`HeapScene` options, with their defaults:
#: ``n_frames`` (1), ``shift_step_px`` (1.0, outward shift per frame, px) and
#: ``shift_start_px`` (0.0), or ``shifts_px`` (a list, overriding the three);
#: ``base_offset_px`` (0.0): error of the base row handed to the analysis (px, positive
#: down), for studies of a mis-set ``base_y_px``; ``sides`` (``["left", "right"]``).
SPEC_KEYS: tuple[str, ...] = ("n_frames", "shift_step_px", "shift_start_px", "shifts_px", "base_offset_px", "sides")


def _spec_shifts(extra: Mapping[str, Any]) -> NDArray[np.float64]:
    if "shifts_px" in extra:
        s = np.asarray(extra["shifts_px"], dtype=float)
        if s.ndim != 1 or s.size == 0 or not np.all(np.isfinite(s)):
            raise InputError("spec: shifts_px must be a non-empty list of finite numbers")
        return s
    n = extra.get("n_frames", 1)
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise InputError(f"spec: n_frames must be a positive integer, got {n!r}")
    step = float(extra.get("shift_step_px", 1.0))
    start = float(extra.get("shift_start_px", 0.0))
    if not (math.isfinite(step) and math.isfinite(start)):
        raise InputError("spec: shift_step_px and shift_start_px must be finite")
    return start + step * np.arange(n, dtype=float)


def scene_from_spec(spec: Mapping[str, Any]) -> tuple[HeapScene, NDArray[np.float64], dict[str, Any]]:
    """Split a spec into its scene, its per-frame shifts and its other keys.

    Parameters
    ----------
    spec : mapping
        :class:`HeapScene` options and the keys of :data:`SPEC_KEYS`.

    Returns
    -------
    scene : HeapScene
        The rendering options (heap lengths in cm, image geometry in px).
    shifts_px : ndarray, shape (n_frames,)
        Outward shift of the sides per frame (px).
    extra : dict
        The :data:`SPEC_KEYS` entries given.

    Raises
    ------
    InputError
        An unknown key (named) or a bad value.
    """
    if not isinstance(spec, Mapping):
        raise InputError(f"spec must be a mapping, got {type(spec).__name__}")
    extra = {k: v for k, v in spec.items() if k in SPEC_KEYS}
    scene = HeapScene.from_dict({k: v for k, v in spec.items() if k not in SPEC_KEYS})
    off = extra.get("base_offset_px", 0.0)
    if not (isinstance(off, (int, float)) and math.isfinite(off)):
        raise InputError(f"spec: base_offset_px must be a finite number, got {off!r}")
    sides = extra.get("sides", ["left", "right"])
    if not sides or any(x not in ("left", "right") for x in sides):
        raise InputError(f"spec: sides must be a list of 'left'/'right', got {sides!r}")
    return scene, _spec_shifts(extra), extra


@dataclass(frozen=True)
class RenderedScene:
    """Frames of a spec with their truth (from :func:`render_spec`).

    Attributes
    ----------
    spec : dict
        The spec rendered (plain data).
    seed : int or None
        Root seed (None when rendered from a spawned SeedSequence: see ``entropy``).
    entropy : list of int
        ``(entropy, spawn_key)`` of the root SeedSequence, enough to render it again.
    scene : HeapScene
        The rendering options (heap lengths in cm, image geometry in px).
    shifts_px : ndarray, shape (n,)
    images : list of ndarray, shape (H, W), uint8
    truths : list of FrameTruth
    """

    spec: dict[str, Any]
    seed: int | None
    entropy: list[int]
    scene: HeapScene
    shifts_px: NDArray[np.float64]
    images: list[NDArray[np.uint8]]
    truths: list[FrameTruth]

    def scene_mapping(self) -> dict[str, Any]:
        """The analysis's scene file for these frames (a mapping for :func:`pileimg.scene.scene_from_mapping`).

        ``base_y_px`` is the true plate row plus the spec's ``base_offset_px``; it is left out
        for a tilted scene (a horizontal base would be wrong: the pipeline detects it).
        ``roi`` keeps the glass walls out when the scene has them.

        Returns
        -------
        dict
            ``{"scene": {...}}`` and, with a grain size, ``{"material": {"grain_size_cm": ...}}``.
        """
        sc = self.scene
        section: dict[str, Any] = {"heap_brightness": sc.heap_brightness,
                                   "sides": list(self.spec.get("sides", ["left", "right"]))}
        if sc.px_per_cm_x == sc.px_per_cm_y:
            section["px_per_cm"] = sc.px_per_cm_x
        else:
            section["px_per_cm_x"], section["px_per_cm_y"] = sc.px_per_cm_x, sc.px_per_cm_y
        if sc.tilt_deg == 0.0:
            section["base_y_px"] = sc.base_y + float(self.spec.get("base_offset_px", 0.0))
        if sc.cell_x_px is not None:
            left, right = sc.cell_x_px
            section["roi"] = [int(math.ceil(left + 4)), 0, int(math.floor(right - 4)), sc.height]
        out: dict[str, Any] = {"scene": section}
        if sc.grain_size_cm is not None:
            out["material"] = {"grain_size_cm": sc.grain_size_cm}
        return out

    def truth(self) -> dict[str, Any]:
        """JSON-ready truth: model parameters, the spec, the seed and per-frame geometry.

        Returns
        -------
        dict
            ``model``, ``gamma``, ``l_e_cm``, ``c_per_cm``, ``grain_size_cm``, ``spec``, ``seed``,
            ``entropy`` and ``frames`` (per frame: ``index``, ``h_m_cm`` and :meth:`FrameTruth.to_dict`).
        """
        sc = self.scene
        return {
            "model": sc.model, "gamma": sc.gamma, "l_e_cm": sc.l_e_cm, "c_per_cm": sc.c_per_cm,
            "grain_size_cm": sc.grain_size_cm, "spec": self.spec, "seed": self.seed, "entropy": self.entropy,
            "frames": [{"index": k, "h_m_cm": sc.apex_height_cm(shift_px=float(s)), **t.to_dict()}
                       for k, (s, t) in enumerate(zip(self.shifts_px, self.truths))],
        }


def render_spec(spec: Mapping[str, Any], *, seed: int | np.random.SeedSequence = 0) -> RenderedScene:
    """Render the frames of a scene spec (see the module notes) and their truth.

    Parameters
    ----------
    spec : mapping
        Plain data: :class:`HeapScene` options plus :data:`SPEC_KEYS`. For example a wet
        polenta heap, blurred, noisy and JPEG-compressed, growing over 8 frames::

            {"model": "wet", "c_per_cm": 0.01, "gamma": 0.98, "l_e_cm": 0.15, "h_m_cm": 8.0,
             "grain_size_cm": 0.05, "blur_sigma_px": 1.0, "noise_sigma": 3.0,
             "illumination_gradient": [0.2, 0.05], "tilt_deg": 1.0, "jpeg_quality": 80,
             "n_frames": 8, "shift_step_px": 1.5}

    seed : int or SeedSequence
        Root seed of the grain texture and the noise (as :func:`render_sequence`).

    Returns
    -------
    RenderedScene
    """
    scene, shifts, _ = scene_from_spec(spec)
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    images, truths = [], []
    for img, tr in render_sequence(scene, shifts, seed=ss):
        images.append(img)
        truths.append(tr)
    entropy = [int(cast(int, ss.entropy)), *(int(v) for v in ss.spawn_key)]
    return RenderedScene(spec=dict(spec), seed=None if isinstance(seed, np.random.SeedSequence) else int(seed),
                         entropy=entropy, scene=scene, shifts_px=shifts, images=images, truths=truths)


def render_heaps(spec: Mapping[str, Any], n: int, *, seed: int = 0) -> list[RenderedScene]:
    """``n`` independent heaps of one spec: the same geometry, their own grains and noise.

    Parameters
    ----------
    spec : mapping
        A scene spec: :class:`HeapScene` options plus :data:`SPEC_KEYS` (see :func:`render_spec`).
    n : int
        Number of heaps.
    seed : int
        Root seed; heap ``i`` renders from ``SeedSequence(seed).spawn(n)[i]``, so heap ``i``
        is the same whatever ``n``.

    Returns
    -------
    list of RenderedScene
        The ``n`` heaps, in order.
    """
    if n < 1:
        raise InputError(f"render_heaps: n must be >= 1, got {n}")
    return [render_spec(spec, seed=child) for child in np.random.SeedSequence(seed).spawn(n)]


# --- lens distortion and calibration targets -----------------------------------------------------
@dataclass(frozen=True)
class Lens:
    """A lens in OpenCV's model, to render what a real camera shows (see :mod:`pileimg.camera`).

    An undistorted (pinhole) image point at normalised ``(x, y) = ((u - c_x)/f, (v - c_y)/f)``
    is seen at ``x (1 + k1 r**2 + k2 r**4 + k3 r**6) + 2 p1 x y + p2 (r**2 + 2 x**2)`` (and the
    same for ``y``), ``r**2 = x**2 + y**2``.

    Parameters
    ----------
    k1, k2, k3 : float
        Radial coefficients (barrel: ``k1 < 0``).
    p1, p2 : float
        Tangential coefficients.
    focal_px : float or None
        The focal length ``f`` the coefficients refer to (px); None: the larger image side.
    center_offset_px : (float, float)
        The centre of distortion's offset from the image centre ``((W - 1)/2, (H - 1)/2)`` (px).
    """

    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    k3: float = 0.0
    focal_px: float | None = None
    center_offset_px: tuple[float, float] = (0.0, 0.0)

    def camera_matrix(self, size: tuple[int, int]) -> NDArray[np.float64]:
        """The 3 x 3 camera matrix for images of *size* = (width, height) px.

        Parameters
        ----------
        size : (int, int)
            Width and height (px).

        Returns
        -------
        ndarray, shape (3, 3)
        """
        w, h = size
        f = float(max(w, h)) if self.focal_px is None else float(self.focal_px)
        dx, dy = self.center_offset_px
        return np.array([[f, 0.0, (w - 1) / 2.0 + dx], [0.0, f, (h - 1) / 2.0 + dy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> NDArray[np.float64]:
        """``(k1, k2, p1, p2, k3)``, shape (5,)."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3], dtype=float)

    def undistort_points(self, points: ArrayLike, size: tuple[int, int]) -> NDArray[np.float64]:
        """Where points seen through the lens lie in the undistorted image.

        Parameters
        ----------
        points : array_like, shape (n, 2)
            ``(u, v)`` as seen (px).
        size : (int, int)
            Image width and height (px).

        Returns
        -------
        ndarray, shape (n, 2)
            Undistorted positions (px).
        """
        K = self.camera_matrix(size)
        p = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-13)
        return np.asarray(cv2.undistortPoints(p, K, self.dist_coeffs, R=None, P=K, criteria=crit), dtype=float).reshape(-1, 2)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready options.

        Returns
        -------
        dict
            Field name to value.
        """
        d = asdict(self)
        d["center_offset_px"] = list(self.center_offset_px)
        return d


@functools.lru_cache(maxsize=4)
def _lens_map(lens: Lens, size: tuple[int, int]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """For every pixel of the image as seen, where it lies in the undistorted image (remap tables)."""
    w, h = size
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    und = lens.undistort_points(np.column_stack([uu.ravel(), vv.ravel()]), size)
    return (np.ascontiguousarray(und[:, 0].reshape(h, w).astype(np.float32)),
            np.ascontiguousarray(und[:, 1].reshape(h, w).astype(np.float32)))


def distort_image(image: np.ndarray, lens: Lens) -> NDArray[np.float32]:
    """An undistorted (pinhole) image as seen through *lens*.

    Parameters
    ----------
    image : ndarray, shape (H, W)
        The undistorted image (any real dtype).
    lens : Lens
        The lens.

    Returns
    -------
    ndarray of float32, shape (H, W)
        Each pixel samples the undistorted image where the lens maps it from (bicubic).
    """
    h, w = image.shape[:2]
    mx, my = _lens_map(lens, (w, h))
    out = cv2.remap(np.asarray(image, dtype=np.float32), mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(out, dtype=np.float32)


def _lensed(img: NDArray[np.float32], lens: Lens | None) -> NDArray[np.float32]:
    return img if lens is None else distort_image(img, lens)


def render_chessboard(
    size: tuple[int, int],
    pattern: tuple[int, int],
    square_cm: float,
    *,
    px_per_cm: float | None = 40.0,
    px_per_cm_x: float | None = None,
    px_per_cm_y: float | None = None,
    tilt_deg: float = 0.0,
    center_px: tuple[float, float] | None = None,
    lens: Lens | None = None,
    dark: float = 35.0,
    light: float = 215.0,
    surround: float = 90.0,
    blur_sigma_px: float = 0.8,
    noise_sigma: float = 2.0,
    seed: int = 0,
) -> NDArray[np.uint8]:
    """A chessboard target in the cell's plane, photographed through a lens.

    The board has ``(cols + 1) x (rows + 1)`` squares (``pattern`` counts the inner corners,
    as OpenCV does) inside a light margin one square wide; it is centred at ``center_px``,
    rotated by ``tilt_deg`` (counter-clockwise as displayed) and imaged at ``px_per_cm``
    in the undistorted image. Each edge is anti-aliased by the fraction of the pixel's width
    on either side of it (exact for a straight edge seen along an axis), so corners have no
    sub-pixel bias.

    Parameters
    ----------
    size : (int, int)
        Width and height (px).
    pattern : (int, int)
        Inner corners (columns, rows).
    square_cm : float
        Side of a square (cm).
    px_per_cm : float or None
        Scale for square pixels (px/cm); or give both of
    px_per_cm_x, px_per_cm_y : float, optional
        Scales along columns and rows (px/cm).
    tilt_deg : float
        The board's rotation (degrees).
    center_px : (float, float), optional
        The board's centre in the undistorted image (px); default the image centre.
    lens : Lens, optional
        Seen through this lens.
    dark, light, surround : float
        Grey levels of the dark squares, the light squares and margin, and what lies around the board.
    blur_sigma_px : float
        Gaussian blur of the optics (px).
    noise_sigma : float
        Gaussian noise (grey levels).
    seed : int
        Seed of the noise.

    Returns
    -------
    ndarray of uint8, shape (H, W)
    """
    w, h = size
    cols, rows = pattern
    sx = px_per_cm_x if px_per_cm_x is not None else px_per_cm
    sy = px_per_cm_y if px_per_cm_y is not None else px_per_cm
    if sx is None or sy is None or not (sx > 0 and sy > 0 and square_cm > 0):
        raise InputError("render_chessboard: give a positive px_per_cm (or px_per_cm_x and px_per_cm_y) and square_cm")
    cx, cy = ((w - 1) / 2.0, (h - 1) / 2.0) if center_px is None else center_px
    if lens is None:
        ux = np.broadcast_to(np.arange(w, dtype=np.float64)[None, :], (h, w))
        uy = np.broadcast_to(np.arange(h, dtype=np.float64)[:, None], (h, w))
    else:
        mx, my = _lens_map(lens, (w, h))
        ux, uy = mx.astype(np.float64), my.astype(np.float64)
    a = math.radians(tilt_deg)
    ca, sa = math.cos(a), math.sin(a)
    px, py = (ux - cx) / sx, (uy - cy) / sy  # cm along the image axes
    # board coordinates in squares, from the board's outer corner
    tx = (ca * px - sa * py) / square_cm + (cols + 1) / 2.0
    ty = (sa * px + ca * py) / square_cm + (rows + 1) / 2.0
    half = 0.5 / (min(sx, sy) * square_cm)  # half a pixel, in squares

    def cover(d: NDArray[np.float64]) -> NDArray[np.float64]:
        """Fraction of a pixel on the inner side of an edge at signed distance d (squares)."""
        return np.clip(d / (2.0 * half) + 0.5, 0.0, 1.0)

    def wave(t: NDArray[np.float64]) -> NDArray[np.float64]:
        """+1 in even squares, -1 in odd ones, anti-aliased across the edges."""
        q = t - np.floor(t)
        sign = 1.0 - 2.0 * (np.floor(t) % 2)
        return sign * (2.0 * cover(np.minimum(q, 1.0 - q)) - 1.0)

    checker = wave(tx) * wave(ty)  # +1 on dark squares
    board = cover(np.minimum(np.minimum(tx, cols + 1 - tx), np.minimum(ty, rows + 1 - ty)))
    margin = cover(np.minimum(np.minimum(tx + 1, cols + 2 - tx), np.minimum(ty + 1, rows + 2 - ty)))
    squares = 0.5 * (light + dark) - 0.5 * (light - dark) * checker
    img = (surround * (1 - margin) + margin * (light * (1 - board) + board * squares)).astype(np.float32)
    if blur_sigma_px > 0:
        img = np.asarray(cv2.GaussianBlur(img, (0, 0), blur_sigma_px, borderType=cv2.BORDER_REPLICATE),
                         dtype=np.float32)
    if noise_sigma > 0:
        img = img + np.float32(noise_sigma) * np.random.default_rng(seed).standard_normal(img.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
