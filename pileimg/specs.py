"""Scene specs: plain data naming a whole rendered experiment, rendered into frames with their truth.

A *spec* is a JSON/TOML-ready dict: every :class:`pileimg.synthetic.HeapScene` option
(``model``, ``gamma``, ``l_e_cm``, ``h_m_cm``, ``c_per_cm`` for a wet heap,
``grain_size_cm``, ``blur_sigma_px``, ``noise_sigma``, ``illumination_gradient``,
``tilt_deg``, ``jpeg_quality``, ``base_y_px``, ...) plus the keys of :data:`SPEC_KEYS`
(frames, and the analysis's view of the scene). :func:`render_spec` turns a spec and a seed
into frames with their truth (a :class:`RenderedScene`, which also writes the analysis's scene
file for them); :func:`render_heaps` renders independent heaps of one spec (seeds spawned from
one root). The frames are :func:`pileimg.synthetic.render_sequence`'s, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from pileimg.errors import InputError
from pileimg.synthetic import FrameTruth, HeapScene, render_sequence

__all__ = ["SPEC_KEYS", "RenderedScene", "scene_from_spec", "render_spec", "render_heaps"]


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
