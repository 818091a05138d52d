"""Synthetic heaps and scenes shared by the image pipeline's tests (calibration, extraction, runs)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pileimg.io.frames import write_frames
from pileimg.scene import Scene, scene_from_mapping
from pileimg.synthetic import FrameTruth, HeapScene, render_frame, render_sequence


def heap(**kw) -> HeapScene:
    """A 640x400 px heap 6 cm tall at 40 px/cm, plate at row 360."""
    base = dict(width=640, height=400, h_m_cm=6.0, base_y_px=360.0, noise_sigma=3.0, blur_sigma_px=1.0)
    base.update(kw)
    return HeapScene(**base)


def scene(base_dir: Path | None = None, **keys) -> Scene:
    """A scene at 40 px/cm with a brighter heap; ``scene={...}`` adds ``[scene]`` keys."""
    return scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter", **keys.pop("scene", {})},
                               **keys}, base_dir=base_dir)


def frames(hs: HeapScene, shifts, *, seed: int = 0) -> tuple[list[np.ndarray], list[FrameTruth]]:
    """Rendered frames and their truths."""
    out = list(render_sequence(hs, shifts, seed=seed))
    return [img for img, _ in out], [t for _, t in out]


def empty_cell(hs: HeapScene, *, seed: int = 9) -> np.ndarray:
    """The cell without a heap (the plate only)."""
    empty = HeapScene(**{**hs.to_dict(), "h_m_cm": 0.05, "l_e_cm": 0.0, "apex_x_px": -5000.0})
    return render_frame(empty, 0.0, rng=np.random.default_rng(seed))[0]


def write_sequence(directory: Path, hs: HeapScene, shifts, *, seed: int = 0,
                   name: str = "seq") -> tuple[Path, list[FrameTruth]]:
    """The frames as PNG files in ``directory/name``."""
    imgs, truths = frames(hs, shifts, seed=seed)
    d = directory / name
    write_frames(imgs, d, "f_{index:03d}.png")
    return d, truths
