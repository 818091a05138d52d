"""Lens distortion and calibration targets: what a real camera shows, for tests and benchmarks.

:class:`Lens` is a lens in OpenCV's model (radial and tangential terms); :func:`distort_image`
shows an undistorted (pinhole) image through it, and :func:`render_chessboard` renders a
chessboard target in the cell's plane photographed through it, with exact anti-aliased edges.
:mod:`pileimg.camera` measures the lens back from such a target; :func:`pileimg.synthetic.render_frame`
shows a heap through one (``lens=``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pileimg.errors import InputError

__all__ = ["Lens", "distort_image", "render_chessboard"]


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
