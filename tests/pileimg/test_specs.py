"""Scene specs: a spec renders what its scene renders, the analysis's scene file, independent heaps, bad specs."""

from __future__ import annotations

import numpy as np
import pytest

from pileimg.errors import InputError
from pileimg.specs import render_heaps, render_spec, scene_from_spec
from pileimg.synthetic import HeapScene, render_sequence

# small frames keep the tests fast (as in test_synthetic.py)
SMALL = dict(width=400, height=300, h_m_cm=5.0, base_y_px=260.5, apex_x_px=200.0)

SPEC = {**SMALL, "grain_size_cm": 0.05, "noise_sigma": 2.0, "blur_sigma_px": 0.8, "n_frames": 3, "shift_step_px": 1.5}


def test_spec_renders_what_the_scene_renders() -> None:
    r = render_spec(SPEC, seed=7)
    scene = HeapScene(**{k: v for k, v in SPEC.items() if k not in ("n_frames", "shift_step_px")})
    assert r.scene == scene
    np.testing.assert_array_equal(r.shifts_px, [0.0, 1.5, 3.0])
    for (img, tr), got, got_t in zip(render_sequence(scene, [0.0, 1.5, 3.0], seed=7), r.images, r.truths):
        np.testing.assert_array_equal(img, got)
        np.testing.assert_array_equal(tr.y_true_px, got_t.y_true_px)
    t = r.truth()
    assert t["seed"] == 7 and t["spec"] == SPEC and len(t["frames"]) == 3
    assert t["frames"][2]["h_m_cm"] == pytest.approx(scene.apex_height_cm(shift_px=3.0))


def test_spec_wet_tilted_jpeg_and_scene_mapping() -> None:
    from pileimg.scene import scene_from_mapping

    spec = {**SMALL, "model": "wet", "c_per_cm": 0.05, "tilt_deg": 1.5, "jpeg_quality": 70,
            "illumination_gradient": [0.3, 0.1], "shifts_px": [0.0, 2.0], "cell_x_px": [10.0, 390.0]}
    r = render_spec(spec, seed=1)
    assert r.scene.model == "wet" and r.scene.tilt_deg == 1.5 and r.images[0].dtype == np.uint8
    m = r.scene_mapping()
    assert "base_y_px" not in m["scene"]  # tilted: the pipeline detects the base
    assert m["scene"]["roi"] == [14, 0, 386, SMALL["height"]]
    scene_from_mapping(m)
    flat = render_spec({**SMALL, "base_offset_px": -0.5}, seed=1).scene_mapping()
    assert flat["scene"]["base_y_px"] == SMALL["base_y_px"] - 0.5
    assert "material" not in flat


@pytest.mark.parametrize("h_m, c", [(14.5, 0.034), (16.0, 0.031)])
def test_wet_heap_of_fig4_strength_renders(h_m: float, c: float) -> None:
    # the paper's Fig. 4 (c' = 0.39, eta = 0.005) for 0.5 mm grains: c = 0.034 /cm
    spec = {"model": "wet", "c_per_cm": c, "h_m_cm": h_m, "px_per_cm_x": 10.0, "px_per_cm_y": 10.0,
            "width": 400, "height": 200, "base_y_px": 180.5}
    r = render_spec(spec, seed=0)
    assert r.truths[0].apex_y_px == pytest.approx(180.5 - 10.0 * h_m)
    assert c * 2 * h_m > 0.9  # strongly wet: c (h + h_m) near 1 at the apex
    with pytest.raises(InputError, match="overhang"):
        scene_from_spec({**spec, "c_per_cm": 1.1 * c})


def test_independent_heaps_differ_only_in_grains_and_noise() -> None:
    spec = {**SPEC, "n_frames": 1}
    hs = render_heaps(spec, 3, seed=4)
    assert render_heaps(spec, 2, seed=4)[1].images[0].tobytes() == hs[1].images[0].tobytes()  # heap i fixed
    np.testing.assert_array_equal(hs[0].truths[0].y_true_px, hs[2].truths[0].y_true_px)
    assert np.abs(hs[0].images[0].astype(int) - hs[1].images[0]).mean() > 1.0
    # the entropy record renders the heap again
    again = render_spec(spec, seed=np.random.SeedSequence(hs[2].entropy[0], spawn_key=tuple(hs[2].entropy[1:])))
    np.testing.assert_array_equal(again.images[0], hs[2].images[0])


@pytest.mark.parametrize("bad, match", [
    ({"colour": "red"}, "colour"),
    ({"n_frames": 0}, "n_frames"),
    ({"shifts_px": []}, "shifts_px"),
    ({"sides": ["up"]}, "sides"),
    ({"base_offset_px": "x"}, "base_offset_px"),
])
def test_bad_spec(bad: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        scene_from_spec({**SMALL, **bad})
    with pytest.raises(InputError, match="n must be"):
        render_heaps(SMALL, 0)
