"""The camera: px/cm, lens distortion and the target's tilt, from a chessboard or a ruler photo.

The target lies **in the cell's plane** (a chessboard held against the glass, a ruler along
the plate), so the scale it gives is the scale of the heap.

What one view of a plane can tell
---------------------------------
The model is OpenCV's pinhole camera with radial and tangential distortion: a point at
normalised coordinates ``x = (u - c_x)/f_x``, ``y = (v - c_y)/f_y`` is seen at
``x (1 + k1 r**2 + k2 r**4 + k3 r**6) + 2 p1 x y + p2 (r**2 + 2 x**2)`` (and the same for
``y``), ``r**2 = x**2 + y**2``. From a single view of a planar board, nearly parallel to the
image plane:

* the **focal length** is not identifiable (a board twice as far away, seen through a lens
  twice as long, gives the same image), and ``k1``, ``k2`` act on ``r/f``: the distortion *in
  pixels* depends only on ``k1/f**2`` and ``k2/f**4``. So ``f`` is fixed at a nominal value
  (:data:`NOMINAL_FOCAL` times the larger image side) and ``k1``, ``k2`` refer to it: only
  the pixel map they make together is physical, and it is exact whatever ``f`` is chosen;
* the **principal point** (the centre of distortion) is weakly identifiable and trades off
  against the tangential terms: it is fixed at the image centre;
* ``k3`` trades off against ``k2`` over a board that does not reach the corners: fixed at 0;
* the **tangential** terms ``p1``, ``p2`` trade off against a slight perspective tilt of
  the board (both are quadratic in the image coordinates to first order): fixed at 0 unless
  asked for (``tangential=True``).

``k1`` is then fitted by :func:`cv2.calibrateCamera`, and ``k2`` too where the corners call
for it (an F test on their residuals, :data:`K2_F_LIMIT`: a ``k2`` the board does not need
makes the map worse outside the board); the corners come from
:func:`cv2.findChessboardCornersSB` (sub-pixel, with the ``ACCURACY`` flag). The scale is
an affine least-squares fit of the undistorted corners to the board's coordinates, which
gives px/cm along the image's x and y and the board's tilt. Their uncertainties come from
the corner residuals (independent corner errors assumed), propagated twice: through that
affine fit, and through the calibration itself, where the scale is the fixed focal length
over the board's distance, whose marginal standard deviation
(:func:`cv2.calibrateCameraExtended`) carries its correlation with ``k1`` and ``k2`` (a
radial term also scales the image on average); both are added in quadrature with the square
size's own uncertainty. Other terms, for example a target not exactly in the cell's plane (a relative
scale error of its distance offset divided by the camera's distance), are the user's to add.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from pileimg.errors import InputError

__all__ = ["CameraModel", "Undistorter", "calibrate_chessboard", "calibrate_ruler", "distortion_field",
           "NOMINAL_FOCAL", "SHARPNESS_LIMIT_PX", "PERSPECTIVE_LIMIT_PX", "K2_F_LIMIT"]

#: The fixed focal length, in units of the larger image side (not identifiable from one view; see the module notes).
NOMINAL_FOCAL = 1.0
#: Largest mean edge width of the board's squares (px, :func:`cv2.estimateChessboardSharpness`) accepted:
#: above it the corners are too blurred to be located to a fraction of a pixel.
SHARPNESS_LIMIT_PX = 5.0
#: F statistic of the corners' residuals above which ``k2`` is fitted besides ``k1`` (p < 0.001 for
#: one more parameter): a ``k2`` the corners do not call for only adds error outside the board.
K2_F_LIMIT = 10.8
#: Residual RMS (px) of the affine scale fit above which the board is reported as seen in perspective
#: (not parallel to the image plane: px/cm then changes across the image).
PERSPECTIVE_LIMIT_PX = 0.3

_ITER = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)


@dataclass(frozen=True)
class CameraModel:
    """What ``pileimg calibrate`` found: the camera's scale and lens, as ``camera.toml`` holds it.

    Attributes
    ----------
    image_size : (int, int)
        Width and height of the calibrated images (px); frames must have this size.
    camera_matrix : tuple of tuple of float
        The 3 x 3 matrix ``[[f_x, 0, c_x], [0, f_y, c_y], [0, 0, 1]]`` (px); ``f`` is nominal (module notes).
    dist_coeffs : tuple of float
        ``(k1, k2, p1, p2, k3)``, OpenCV's order, relative to ``camera_matrix``.
    px_per_cm_x, px_per_cm_y : float
        Scale along the image's columns and rows in the undistorted image (px/cm).
    px_per_cm_x_stderr, px_per_cm_y_stderr : float
        Their standard uncertainties (px/cm).
    tilt_deg : float
        The target's rotation against the image's x axis (degrees, counter-clockwise as displayed).
    residual_rms_px : float
        RMS distance of the undistorted corners (points) from the fitted affine scale (px).
    max_distortion_px : float
        Largest displacement of the lens over the image (px); 0 without distortion.
    method : {"chessboard", "ruler"}
        The target.
    n_points : int
        Corners (or ruler points) used.
    fitted : tuple of str
        Distortion coefficients fitted (the others are fixed; see the module notes).
    source : str
        The image's name.
    pattern : (int, int) or None
        Inner corners of the chessboard (columns, rows).
    square_cm : float or None
        Side of a square (cm), or the ruler's distance.
    coverage : float
        Fraction of the image's area inside the points' bounding box: the distortion is
        measured there and extrapolated outside.
    reprojection_rms_px : float
        RMS reprojection error of :func:`cv2.calibrateCamera` (px); NaN for a ruler.
    """

    image_size: tuple[int, int]
    camera_matrix: tuple[tuple[float, float, float], ...]
    dist_coeffs: tuple[float, float, float, float, float]
    px_per_cm_x: float
    px_per_cm_y: float
    px_per_cm_x_stderr: float
    px_per_cm_y_stderr: float
    tilt_deg: float
    residual_rms_px: float
    max_distortion_px: float
    method: str
    n_points: int
    fitted: tuple[str, ...] = ()
    source: str = ""
    pattern: tuple[int, int] | None = None
    square_cm: float | None = None
    coverage: float = math.nan
    reprojection_rms_px: float = math.nan

    def __post_init__(self) -> None:
        if self.method not in ("chessboard", "ruler"):
            raise InputError(f"camera: method must be 'chessboard' or 'ruler', got {self.method!r}")
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise InputError(f"camera: image_size must be [width, height] in px, got {list(self.image_size)!r}")
        if np.asarray(self.camera_matrix, dtype=float).shape != (3, 3):
            raise InputError("camera: camera_matrix must be 3 x 3")
        if len(self.dist_coeffs) != 5 or not all(math.isfinite(v) for v in self.dist_coeffs):
            raise InputError("camera: dist_coeffs must be five finite numbers (k1, k2, p1, p2, k3)")
        for name in ("px_per_cm_x", "px_per_cm_y"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"camera: {name} must be a positive number, got {v!r}")
        for name in ("px_per_cm_x_stderr", "px_per_cm_y_stderr"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"camera: {name} must be a number >= 0, got {v!r}")

    @property
    def K(self) -> NDArray[np.float64]:
        """The camera matrix, shape (3, 3)."""
        return np.asarray(self.camera_matrix, dtype=float)

    @property
    def D(self) -> NDArray[np.float64]:
        """The distortion coefficients ``(k1, k2, p1, p2, k3)``, shape (5,)."""
        return np.asarray(self.dist_coeffs, dtype=float)

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(v != 0.0 for v in self.dist_coeffs)

    @property
    def px_per_cm_rel_uncertainty(self) -> float:
        """Relative 1-sigma uncertainty of the scale, the larger of the two axes'."""
        return max(self.px_per_cm_x_stderr / self.px_per_cm_x, self.px_per_cm_y_stderr / self.px_per_cm_y)

    def undistort_points(self, points: ArrayLike) -> NDArray[np.float64]:
        """Where image points would be seen without the lens's distortion.

        Parameters
        ----------
        points : array_like, shape (n, 2)
            ``(u, v)`` = (column, row) in the distorted image (px).

        Returns
        -------
        ndarray, shape (n, 2)
            The same points in the undistorted image (px, same camera matrix).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 1, 2)
        if not self.has_distortion:
            return p.reshape(-1, 2).copy()
        out = cv2.undistortPoints(p, self.K, self.D, R=None, P=self.K, criteria=_ITER)
        return np.asarray(out, dtype=float).reshape(-1, 2)

    def summary_line(self) -> str:
        """The one line ``pileimg calibrate`` prints.

        Returns
        -------
        str
            px/cm along x and y with their uncertainty, the largest distortion and the tilt.
        """
        from pileimg.fit.rounding import format_measurement

        sx = format_measurement(self.px_per_cm_x, self.px_per_cm_x_stderr)
        sy = format_measurement(self.px_per_cm_y, self.px_per_cm_y_stderr)
        what = "board" if self.method == "chessboard" else "ruler"
        dist = (f"max distortion {self.max_distortion_px:.2f} px" if self.method == "chessboard"
                else "distortion not measured (ruler)")
        return (f"px/cm = {sx} (x), {sy} (y); {dist}; {what} tilt {self.tilt_deg:+.2f} deg; "
                f"{self.n_points} points, residual RMS {self.residual_rms_px:.3f} px")

    def to_dict(self) -> dict[str, Any]:
        """The ``[camera]`` table of ``camera.toml`` (plain lists and numbers).

        Returns
        -------
        dict
            Every attribute, tuples as lists; ``pattern`` and ``square_cm`` left out when None,
            and ``px_per_cm_rel_uncertainty`` added.
        """
        d = asdict(self)
        d["image_size"] = list(self.image_size)
        d["camera_matrix"] = [list(map(float, row)) for row in self.camera_matrix]
        d["dist_coeffs"] = [float(v) for v in self.dist_coeffs]
        d["fitted"] = list(self.fitted)
        d["pattern"] = list(self.pattern) if self.pattern is not None else None
        d["px_per_cm_rel_uncertainty"] = self.px_per_cm_rel_uncertainty
        return {k: v for k, v in d.items() if v is not None}

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], *, where: str = "camera") -> CameraModel:
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        values : mapping
            The ``[camera]`` table.
        where : str
            Name of the source for messages.

        Returns
        -------
        CameraModel

        Raises
        ------
        InputError
            An unknown or missing key (named), or a bad value.
        """
        names = set(cls.__dataclass_fields__)
        derived = {"px_per_cm_rel_uncertainty"}
        unknown = sorted(set(values) - names - derived)
        if unknown:
            raise InputError(f"{where}: unknown key {unknown[0]!r} in [camera]")
        required = [n for n, f in cls.__dataclass_fields__.items()
                    if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        missing = [n for n in required if n not in values]
        if missing:
            raise InputError(f"{where}: missing key {missing[0]!r} in [camera]")
        kw = {k: v for k, v in values.items() if k not in derived}
        try:
            kw["image_size"] = tuple(int(v) for v in kw["image_size"])
            kw["camera_matrix"] = tuple(tuple(float(v) for v in row) for row in kw["camera_matrix"])
            kw["dist_coeffs"] = tuple(float(v) for v in kw["dist_coeffs"])
            kw["fitted"] = tuple(str(v) for v in kw.get("fitted", ()))
            if kw.get("pattern") is not None:
                kw["pattern"] = tuple(int(v) for v in kw["pattern"])
            for k in ("px_per_cm_x", "px_per_cm_y", "px_per_cm_x_stderr", "px_per_cm_y_stderr", "tilt_deg",
                      "residual_rms_px", "max_distortion_px", "coverage", "reprojection_rms_px"):
                if k in kw:
                    kw[k] = float(kw[k])
        except (TypeError, ValueError) as exc:
            raise InputError(f"{where}: bad value in [camera] ({exc})") from None
        return cls(**kw)


class Undistorter:
    """Undoes a camera's lens distortion on frames or fields, with maps computed once per process.

    The maps (:func:`cv2.initUndistortRectifyMap`, same camera matrix in and out, so the scale
    is the camera file's px/cm) are built on first use and not pickled: a worker process
    builds its own.

    Parameters
    ----------
    camera : CameraModel
        The camera; frames must have its ``image_size``.
    """

    def __init__(self, camera: CameraModel) -> None:
        self.camera = camera
        self._maps: dict[int | None, tuple[np.ndarray, np.ndarray]] = {}

    def __getstate__(self) -> dict[str, Any]:
        return {"camera": self.camera}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.camera = state["camera"]
        self._maps = {}

    def __repr__(self) -> str:
        return f"Undistorter(max distortion {self.camera.max_distortion_px:.2f} px, {self.camera.source or 'camera'})"

    def maps(self, field: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The remap tables of whole frames, or of one field (rows ``field::2``, in field rows).

        Parameters
        ----------
        field : int or None
            None for whole frames, 0 (top) or 1 (bottom) for a field.

        Returns
        -------
        map_x, map_y : ndarray of float32, shape (H, W) or (H_field, W)
            Where each output pixel samples its input (px).
        """
        if field not in self._maps:
            if None not in self._maps:
                w, h = self.camera.image_size
                mx, my = cv2.initUndistortRectifyMap(self.camera.K, self.camera.D, None, self.camera.K, (w, h),
                                                     cv2.CV_32FC1)
                self._maps[None] = (mx, my)
            if field is not None:
                mx, my = self._maps[None]
                self._maps[field] = (np.ascontiguousarray(mx[field::2]),
                                     np.ascontiguousarray((my[field::2] - np.float32(field)) / np.float32(2.0)))
        return self._maps[field]

    def apply(self, image: np.ndarray, *, field: int | None = None) -> np.ndarray:
        """The image as the camera would show it without distortion.

        Parameters
        ----------
        image : ndarray, shape (H, W) or (H, W, 3)
            A whole frame, or one field (then ``H`` is half the frame's, rounded up for field 0).
        field : int or None
            Which field *image* is, None for a whole frame.

        Returns
        -------
        ndarray
            Same shape and dtype (uint8 rounded, other types as float32); bicubic interpolation,
            edges replicated.

        Raises
        ------
        InputError
            The frame's size differs from the camera file's ``image_size``.
        """
        mx, _ = self.maps(field)
        if image.shape[:2] != mx.shape:
            w, h = self.camera.image_size
            raise InputError(f"the camera file was calibrated on {w}x{h} px images but the frames are "
                             f"{image.shape[1]}x{image.shape[0] if field is None else 2 * image.shape[0]} px")
        src = np.asarray(image)
        mx, my = self.maps(field)
        out = np.asarray(cv2.remap(src.astype(np.float32, copy=False), mx, my, cv2.INTER_CUBIC,
                                   borderMode=cv2.BORDER_REPLICATE), dtype=np.float32)
        if src.dtype == np.uint8:  # rounding adds 0.29 grey levels RMS: far below any camera's noise
            return np.clip(np.rint(out), 0, 255).astype(np.uint8)
        return out


def distortion_field(camera: CameraModel, *, n: int = 41) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The lens's displacement on a grid over the image: distorted points and where they belong.

    Parameters
    ----------
    camera : CameraModel
        The camera.
    n : int
        Grid points along each side (the border included).

    Returns
    -------
    distorted, undistorted : ndarray, shape (n * n, 2)
        Grid points ``(u, v)`` of the image as seen (px) and their undistorted positions (px).
    """
    w, h = camera.image_size
    uu, vv = np.meshgrid(np.linspace(0, w - 1, n), np.linspace(0, h - 1, n))
    pts = np.column_stack([uu.ravel(), vv.ravel()])
    return pts, camera.undistort_points(pts)


def _gray_u8(image: np.ndarray) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_RGB2GRAY)
    if a.ndim != 2 or min(a.shape) < 16:
        raise InputError(f"expected a grey or colour image of at least 16 x 16 px, got shape {a.shape}")
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    return a


@dataclass(frozen=True)
class _Affine:
    """Least-squares ``(u, v) = A (X, Y) + t`` with the covariance of ``A``'s entries."""

    A: NDArray[np.float64]
    t: NDArray[np.float64]
    cov: NDArray[np.float64]  # (2, 3, 3): per image axis, of (a_X, a_Y, t)
    rms: float
    resid: NDArray[np.float64] = field(repr=False)

    def scales(self) -> tuple[float, float, float, float]:
        """px/cm along x and y (row norms of A) and their standard errors."""
        out = []
        for i in (0, 1):
            a = self.A[i]
            s = float(np.hypot(a[0], a[1]))
            g = np.array([a[0] / s, a[1] / s])
            out.append((s, float(math.sqrt(max(g @ self.cov[i, :2, :2] @ g, 0.0)))))
        return out[0][0], out[1][0], out[0][1], out[1][1]

    def tilt_deg(self) -> float:
        """Rotation of the target's axes against the image's (degrees, counter-clockwise as displayed),
        reduced to (-45, 45]: a board's axes are defined up to quarter turns."""
        sx, sy, _, _ = self.scales()
        R = np.diag([1 / sx, 1 / sy]) @ self.A
        if np.linalg.det(R) < 0:
            R[:, 1] *= -1
        ang = -math.degrees(math.atan2(R[1, 0], R[0, 0]))  # image rows grow downwards
        return float((ang + 45.0) % 90.0 - 45.0) if ((ang + 45.0) % 90.0) != 0.0 else 45.0


def _affine_fit(obj: NDArray[np.float64], img: NDArray[np.float64]) -> _Affine:
    M = np.column_stack([obj[:, 0], obj[:, 1], np.ones(len(obj))])
    coef, *_ = np.linalg.lstsq(M, img, rcond=None)  # (3, 2)
    resid = img - M @ coef
    dof = 2 * len(obj) - 6
    s2 = float(np.sum(resid**2) / dof) if dof > 0 else math.nan
    inv = np.linalg.inv(M.T @ M)
    cov = np.stack([s2 * inv, s2 * inv])
    return _Affine(A=coef[:2].T.copy(), t=coef[2].copy(), cov=cov,
                   rms=float(np.sqrt(np.mean(np.sum(resid**2, axis=1)))), resid=resid)


def _coverage(points: NDArray[np.float64], size: tuple[int, int]) -> float:
    w, h = size
    span = np.ptp(points, axis=0)
    return float(min(1.0, span[0] * span[1] / (w * h)))


def _find_corners(gray: np.ndarray, pattern: tuple[int, int], source: str) -> NDArray[np.float64]:
    """The board's inner corners (px), row by row: found by OpenCV's detector (the classic one, else
    the sector-based one), refined by :func:`cv2.cornerSubPix`."""
    cols, rows = pattern
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                               | cv2.CALIB_CB_NORMALIZE_IMAGE)
    for sb_flags in (0, cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_NORMALIZE_IMAGE):  # boards without a light margin
        if not found:
            found, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=sb_flags)
    if not found and min(cols, rows) > 3 and cv2.findChessboardCorners(gray, (cols - 1, rows - 1))[0]:
        raise InputError(f"{source}: no chessboard of {cols}x{rows} inner corners, but one of {cols - 1}x{rows - 1}: "
                         f"--chessboard counts the inner corners, one less than the squares along each side")
    if not found:
        raise InputError(
            f"{source}: no chessboard of {cols}x{rows} inner corners found (check --chessboard: it counts the "
            f"corners where four squares meet, one less than the squares along each side; the whole board, with "
            f"a light margin, must be in the image, evenly lit and in focus)")
    corners = np.asarray(corners, dtype=np.float32).reshape(-1, 1, 2)
    sharp = cv2.estimateChessboardSharpness(gray, (cols, rows), corners)
    edge_width = float(cast(Any, sharp)[0][0])  # ((edge width, ...), ...)
    if not math.isfinite(edge_width) or edge_width > SHARPNESS_LIMIT_PX:
        raise InputError(f"{source}: the chessboard is too blurred: its edges are {edge_width:.1f} px wide "
                         f"(at most {SHARPNESS_LIMIT_PX:g} px are accepted); focus on the board and take it again")
    c = corners.reshape(rows, cols, 2)
    square_px = float(np.median(np.hypot(*(np.diff(c, axis=1).reshape(-1, 2).T))))
    win = int(np.clip(round(0.3 * square_px), 3, 15))
    refined = cv2.cornerSubPix(gray, corners, (win, win), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-5))
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class _LensFit:
    K: NDArray[np.float64]
    D: NDArray[np.float64]
    fit: _Affine
    reprojection_rms: float
    rel_scale: float


def _fit_lens(obj: NDArray[np.float64], corners: NDArray[np.float64], size: tuple[int, int], f: float,
              flags: int) -> _LensFit:
    """:func:`cv2.calibrateCameraExtended` on one view with the focal length fixed at *f*, and the
    affine scale of the undistorted corners; the pixel aspect, from that scale, fixes ``f_y / f_x``
    for the next of three rounds."""
    w, h = size
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    obj3 = np.column_stack([obj, np.zeros(len(obj))]).astype(np.float32).reshape(-1, 1, 3)
    img2 = corners.astype(np.float32).reshape(-1, 1, 2)
    fit = _affine_fit(obj, corners)
    K, D = np.eye(3), np.zeros(5)
    reproj = rel_scale = math.nan
    for _ in range(3):
        sx, sy, _, _ = fit.scales()
        K = np.array([[f, 0.0, cx], [0.0, f * sy / sx, cy], [0.0, 0.0, 1.0]])
        reproj, K_fit, D_fit, _, tvecs, _, std_ext, _ = cv2.calibrateCameraExtended(
            [obj3], [img2], (w, h), K, np.zeros(5), flags=flags, criteria=_ITER)
        K, D = np.asarray(K_fit, dtype=float), np.asarray(D_fit, dtype=float).ravel()[:5]
        # with f fixed, the scale is f / distance: the distance's marginal uncertainty holds that of k1, k2
        tz, sd_tz = float(np.ravel(tvecs[0])[2]), float(np.ravel(std_ext)[5])
        rel_scale = sd_tz / tz if tz > 0 and math.isfinite(sd_tz) else math.nan
        und = cv2.undistortPoints(corners.reshape(-1, 1, 2), K, D, R=None, P=K, criteria=_ITER).reshape(-1, 2)
        fit = _affine_fit(obj, np.asarray(und, dtype=float))
    return _LensFit(np.asarray(K, dtype=float), D, fit, float(reproj), rel_scale)


def calibrate_chessboard(image: np.ndarray, pattern: tuple[int, int], square_cm: float, *,
                         square_cm_uncertainty: float = 0.0, tangential: bool = False,
                         source: str = "image") -> CameraModel:
    """px/cm, lens distortion and tilt from a photo of a chessboard in the cell's plane.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3)
        The photo (grey, or RGB), at the video's resolution.
    pattern : (int, int)
        Inner corners along the board's two sides (columns, rows), as OpenCV counts them.
    square_cm : float
        Side of one square (cm).
    square_cm_uncertainty : float
        Standard uncertainty of ``square_cm`` (cm), added to the scale's uncertainty.
    tangential : bool
        Also fit the tangential coefficients ``p1``, ``p2`` (see the module notes).
    source : str
        The image's name, for messages and the camera file.

    Returns
    -------
    CameraModel

    Raises
    ------
    InputError
        No board of that pattern in the image, a blurred board, or bad arguments.

    Examples
    --------
    >>> from pileimg.targets import Lens, render_chessboard
    >>> lens = Lens(k1=-0.06, focal_px=700.0)
    >>> img = render_chessboard((640, 400), (12, 7), 1.0, px_per_cm=40.0, lens=lens, seed=0)
    >>> cam = calibrate_chessboard(img, (12, 7), 1.0)
    >>> round(cam.px_per_cm_x, 1), round(cam.px_per_cm_y, 1)
    (40.0, 40.0)
    """
    cols, rows = (int(v) for v in pattern)
    if cols < 3 or rows < 3:
        raise InputError(f"the chessboard pattern must have at least 3x3 inner corners, got {cols}x{rows}")
    if not (math.isfinite(square_cm) and square_cm > 0):
        raise InputError(f"the square size must be a positive number of cm, got {square_cm!r}")
    if not (math.isfinite(square_cm_uncertainty) and square_cm_uncertainty >= 0):
        raise InputError(f"the square size's uncertainty must be >= 0 cm, got {square_cm_uncertainty!r}")
    gray = _gray_u8(image)
    h, w = gray.shape
    corners = _find_corners(gray, (cols, rows), source)
    k = np.arange(cols * rows)
    obj = np.column_stack([(k % cols) * square_cm, (k // cols) * square_cm]).astype(np.float64)
    f = NOMINAL_FOCAL * max(w, h)
    flags = (cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_PRINCIPAL_POINT | cv2.CALIB_FIX_FOCAL_LENGTH
             | cv2.CALIB_FIX_K3 | (0 if tangential else cv2.CALIB_ZERO_TANGENT_DIST))
    radial = _fit_lens(obj, corners, (w, h), f, flags | cv2.CALIB_FIX_K2)
    both = _fit_lens(obj, corners, (w, h), f, flags)
    n_free = 6 + (3 if not tangential else 5)  # the board's pose, then k1, k2 (and p1, p2)
    rss1, rss2 = radial.reprojection_rms**2 * len(obj), both.reprojection_rms**2 * len(obj)
    f_stat = (rss1 - rss2) / (rss2 / max(2 * len(obj) - n_free, 1)) if rss2 > 0 else math.inf
    lens = both if f_stat > K2_F_LIMIT else radial  # k2 only where the corners show it
    K, D, fit, reproj, rel_scale = lens.K, lens.D, lens.fit, lens.reprojection_rms, lens.rel_scale
    fitted = ("k1",) + (("k2",) if lens is both else ()) + (("p1", "p2") if tangential else ())
    sx, sy, ex, ey = fit.scales()
    rel = math.hypot(square_cm_uncertainty / square_cm, rel_scale if math.isfinite(rel_scale) else 0.0)
    ex, ey = math.hypot(ex, sx * rel), math.hypot(ey, sy * rel)
    cam = CameraModel(
        image_size=(w, h),
        camera_matrix=cast("tuple[tuple[float, float, float], ...]", tuple(tuple(float(v) for v in row) for row in K)),
        dist_coeffs=cast("tuple[float, float, float, float, float]", tuple(float(v) for v in D)),
        px_per_cm_x=sx, px_per_cm_y=sy, px_per_cm_x_stderr=ex, px_per_cm_y_stderr=ey, tilt_deg=fit.tilt_deg(),
        residual_rms_px=fit.rms, max_distortion_px=0.0, method="chessboard", n_points=len(obj), fitted=fitted,
        source=source, pattern=(cols, rows), square_cm=float(square_cm), coverage=_coverage(corners, (w, h)),
        reprojection_rms_px=float(reproj))
    d, u = distortion_field(cam)
    return dataclasses.replace(cam, max_distortion_px=float(np.max(np.hypot(*(d - u).T))))


def calibrate_ruler(image_size: tuple[int, int], p1: Sequence[float], p2: Sequence[float], distance_cm: float, *,
                    point_uncertainty_px: float = 0.5, distance_uncertainty_cm: float = 0.0,
                    source: str = "image") -> CameraModel:
    """px/cm from two points of a ruler photo a known distance apart (square pixels, no distortion).

    Parameters
    ----------
    image_size : (int, int)
        Width and height of the photo (px), which must be the video's.
    p1, p2 : (float, float)
        The two marks, ``(column, row)`` in px.
    distance_cm : float
        Their distance on the ruler (cm).
    point_uncertainty_px : float
        Standard uncertainty of each mark's position along the ruler (px).
    distance_uncertainty_cm : float
        Standard uncertainty of the distance (cm).
    source : str
        The image's name.

    Returns
    -------
    CameraModel
        ``px_per_cm_x = px_per_cm_y`` (one direction measured: square pixels assumed), no
        distortion, ``tilt_deg`` the ruler's angle.

    Raises
    ------
    InputError
        Points outside the image, coincident points, or a bad distance.

    Examples
    --------
    >>> cam = calibrate_ruler((800, 600), (100.0, 500.0), (700.0, 500.0), 15.0)
    >>> cam.px_per_cm_x, round(cam.px_per_cm_rel_uncertainty, 5)
    (40.0, 0.00118)
    """
    w, h = (int(v) for v in image_size)
    a, b = np.asarray(p1, dtype=float), np.asarray(p2, dtype=float)
    if a.shape != (2,) or b.shape != (2,) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError("the ruler's points must be two numbers each: column,row (px)")
    for p in (a, b):
        if not (-0.5 <= p[0] <= w - 0.5 and -0.5 <= p[1] <= h - 0.5):
            raise InputError(f"the ruler point {p[0]:g},{p[1]:g} lies outside the {w}x{h} px image")
    if not (math.isfinite(distance_cm) and distance_cm > 0):
        raise InputError(f"the ruler's distance must be a positive number of cm, got {distance_cm!r}")
    length = float(np.hypot(*(b - a)))
    if length < 10:
        raise InputError(f"the ruler's points are {length:.1f} px apart: pick marks at least 10 px (better: most "
                         "of the image) apart")
    if not (point_uncertainty_px >= 0 and distance_uncertainty_cm >= 0):
        raise InputError("uncertainties must be >= 0")
    s = length / distance_cm
    rel = math.hypot(math.sqrt(2.0) * point_uncertainty_px / length, distance_uncertainty_cm / distance_cm)
    d = b - a if b[0] >= a[0] else a - b
    tilt = -math.degrees(math.atan2(d[1], d[0]))
    f = NOMINAL_FOCAL * max(w, h)
    K = ((f, 0.0, (w - 1) / 2.0), (0.0, f, (h - 1) / 2.0), (0.0, 0.0, 1.0))
    return CameraModel(image_size=(w, h), camera_matrix=K, dist_coeffs=(0.0, 0.0, 0.0, 0.0, 0.0), px_per_cm_x=s,
                       px_per_cm_y=s, px_per_cm_x_stderr=s * rel, px_per_cm_y_stderr=s * rel, tilt_deg=tilt,
                       residual_rms_px=float(point_uncertainty_px), max_distortion_px=0.0, method="ruler",
                       n_points=2, source=source, square_cm=float(distance_cm),
                       coverage=float(min(1.0, length / math.hypot(w, h))))
