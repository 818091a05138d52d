"""The real photo (DarSIA FluidFlower, 11.36 px/cm): the top sand surface across the whole cell.

The reference is traced here independently and simply: per column, the maximum of the vertical
gradient of the Gaussian-smoothed grey image in the band of rows where the top surface lies
(below the colour checker, above the lower sand layers).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from pileimg.io.frames import FrameReader
from pileimg.scene import scene_from_mapping
from pileimg.surface import extract_surface

PHOTO = "real_images/darsia_fluidflower_baseline.jpg"


@pytest.fixture(scope="module")
def photo(shared_dir):
    path = shared_dir / PHOTO
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    frame = next(iter(FrameReader(path, gray=False)))
    return frame.image  # RGB, (1788, 3180, 3)


@pytest.fixture(scope="module")
def surface(photo):
    scene = scene_from_mapping({"scene": {"px_per_cm": 11.36, "heap_brightness": "brighter"}})
    return extract_surface(photo, heap_brighter=scene.heap_is_brighter)


def _gray(photo: np.ndarray) -> np.ndarray:
    return photo.astype(float) @ np.array([0.299, 0.587, 0.114])


def _cell_columns(gray: np.ndarray) -> np.ndarray:
    """Columns of lit sand: mean grey of the lower part of the photo above 20 (the dark frame is < 15)."""
    return gray[800:1600].mean(axis=0) > 20


def _reference(gray: np.ndarray) -> np.ndarray:
    sm = ndimage.gaussian_filter(gray, sigma=(2.0, 4.0))
    band = slice(230, 700)  # below the colour checker (rows < 230), above the lower layers
    grad = np.diff(sm[band], axis=0)  # between row r and r + 1, i.e. at r + 0.5
    return band.start + np.argmax(grad, axis=0) + 0.5


def test_photo_shape(photo):
    assert photo.shape == (1788, 3180, 3)


def test_surface_is_continuous_across_the_cell(photo, surface):
    gray = _gray(photo)
    cell = _cell_columns(gray)
    idx = np.flatnonzero(cell)
    assert idx.size > 3000  # the cell spans nearly the whole width
    span = np.zeros_like(cell)
    span[idx[0] : idx[-1] + 1] = True
    assert surface.valid[span].mean() >= 0.99
    y = surface.y[span & surface.valid]
    assert np.abs(np.diff(y)).max() < 5.0  # no jumps: one surface, not pieces of others
    assert 230 < np.nanmin(y) and np.nanmax(y) < 330


def test_colour_checker_and_dark_frame_are_not_the_surface(photo, surface):
    gray = _gray(photo)
    # the colour checker: bright patches in the dark top rows
    checker_cols = np.flatnonzero(gray[:230].max(axis=0) > 100)
    assert checker_cols.size > 100
    checker_bottom = np.max(np.flatnonzero(gray[:260, checker_cols].max(axis=1) > 100))
    ys = surface.y[checker_cols]
    assert surface.valid[checker_cols].mean() > 0.95
    assert np.nanmin(ys) > checker_bottom + 20
    # the black frame left and right of the cell (mean grey < 5): flagged, never given a surface
    mean = gray[800:1600].mean(axis=0)
    frame_cols = mean < 5
    assert frame_cols.sum() > 20
    assert not surface.valid[frame_cols].any()
    # between frame and lit sand lies a strip of sand in the frame's shadow (grey ~10): where a
    # surface is found there it continues the lit cell's surface, no jump
    valid_idx = np.flatnonzero(surface.valid)
    y = surface.y[valid_idx]
    jumps = np.abs(np.diff(y))[np.diff(valid_idx) == 1]
    assert jumps.max() < 5.0


def test_agrees_with_an_independent_trace(photo, surface):
    gray = _gray(photo)
    ref = _reference(gray)
    cell = _cell_columns(gray) & surface.valid
    d = np.abs(surface.y - ref)[cell]
    assert np.median(d) <= 2.0
    assert np.mean(d <= 5.0) >= 0.95
