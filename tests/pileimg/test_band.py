"""The refinement band: gathering and smoothing match their plain references bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from pileimg import _band


def _gather_reference(img: np.ndarray, start: np.ndarray, n: int, width: int) -> np.ndarray:
    """Column averages of clipped rows, summed in float32 from the leftmost column (the definition)."""
    h, w = img.shape
    half = width // 2
    rows = np.clip(start[None, :] + np.arange(n)[:, None], 0, h - 1)
    cols = np.arange(w)
    acc = np.zeros(rows.shape, dtype=np.float32)
    for d in range(-half, half + 1):
        acc += img[rows, np.clip(cols + d, 0, w - 1)[None, :]]
    return (acc * np.float32(1.0 / (2 * half + 1))).T


@pytest.mark.parametrize("dtype", [np.uint8, np.float32, np.float64])
@pytest.mark.parametrize("width", [1, 3, 5])
def test_gather_matches_the_reference_bit_for_bit(dtype, width):
    rng = np.random.default_rng(width)
    frame = rng.integers(0, 256, (90, 130)).astype(dtype)
    img = frame[7:83, 5:121]  # a region of interest: a strided view, not a copy
    h, w = img.shape
    n = 21
    start = rng.integers(-6, h - n + 7, w)  # some runs leave the image at the top or bottom
    avg, centre = _band.gather(img, start, n, width)
    assert avg.dtype == np.float32 and avg.shape == (w, n)
    np.testing.assert_array_equal(avg, _gather_reference(img, start, n, width))
    rows = np.clip(start[:, None] + np.arange(n)[None, :], 0, h - 1)
    np.testing.assert_array_equal(centre, img[rows, np.arange(w)[:, None]])


def test_smooth3_matches_the_reference():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(50, 17)).astype(np.float32)
    for passes in (0, 1, 2):
        ref = a.T.copy()
        for _ in range(passes):
            b = ref.copy()
            b[1:-1] = 0.25 * ref[:-2] + 0.5 * ref[1:-1] + 0.25 * ref[2:]
            ref = b
        ref = ref[passes: ref.shape[0] - passes].T
        np.testing.assert_array_equal(_band.smooth3(a, passes), ref)
