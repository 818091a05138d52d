from __future__ import annotations

from pathlib import Path

import pytest

from pileimg.errors import ConfigError
from pileimg.scene import load_scene, scene_from_mapping


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


def test_minimal_scene_defaults(tmp_path):
    s = load_scene(_write(tmp_path, '[scene]\npx_per_cm = 40.0\nheap_brightness = "brighter"\n'))
    assert s.px_per_cm_x == s.px_per_cm_y == 40.0
    assert s.heap_is_brighter
    assert s.sides == ("right",)
    assert s.background_path is None
    assert s.scene.base_y_px is None and s.scene.roi is None and not s.scene.interlaced
    assert s.grain_px is None


def test_full_scene(tmp_path):
    s = load_scene(_write(tmp_path, """
[scene]
px_per_cm_x = 40.0
px_per_cm_y = 20
heap_brightness = "darker"
base_y_px = 800
roi = [10, 20, 1000, 900]
background = "empty.png"
interlaced = true
sides = ["left", "right"]
notes = "lead"
[material]
grain_size_cm = 0.2
"""))
    assert (s.px_per_cm_x, s.px_per_cm_y) == (40.0, 20.0)
    assert not s.heap_is_brighter
    assert s.scene.roi == (10, 20, 1000, 900)
    assert s.background_path == tmp_path.resolve() / "empty.png"
    assert s.sides == ("left", "right")
    assert s.grain_px == pytest.approx(8.0)
    d = s.to_dict()
    assert d["roi"] == [10, 20, 1000, 900] and d["notes"] == "lead" and d["grain_size_cm"] == 0.2


@pytest.mark.parametrize(
    "text, words",
    [
        ('[scene]\npx_per_cm = 40\nheap_brightness = "brighter"\nfoo = 1\n', ["foo"]),
        ('[scene]\npx_per_cm = 40\nheap_brightness = "brighter"\n[material]\ncolour = 1\n', ["colour"]),
        ('[scene]\npx_per_cm = 40\nheap_brightness = "brighter"\n[camera]\nx = 1\n', ["camera"]),
        ('[scene]\nheap_brightness = "brighter"\n', ["px_per_cm"]),
        ('[scene]\npx_per_cm = 40\n', ["heap_brightness"]),
        ('[scene]\npx_per_cm = 40\nheap_brightness = "shiny"\n', ["heap_brightness"]),
        ('[scene]\npx_per_cm = -4\nheap_brightness = "darker"\n', ["px_per_cm"]),
        ('[scene]\npx_per_cm = 4\npx_per_cm_x = 4\nheap_brightness = "darker"\n', ["px_per_cm"]),
        ('[scene]\npx_per_cm_x = 4\nheap_brightness = "darker"\n', ["px_per_cm"]),
        ('[scene]\npx_per_cm = 4\nheap_brightness = "darker"\nroi = [5, 5, 1, 10]\n', ["roi"]),
        ('[scene]\npx_per_cm = 4\nheap_brightness = "darker"\nroi = [0, 1, 2]\n', ["roi"]),
        ('[scene]\npx_per_cm = 4\nheap_brightness = "darker"\nsides = ["up"]\n', ["sides"]),
        ('[scene]\npx_per_cm = 4\nheap_brightness = "darker"\ninterlaced = "yes"\n', ["interlaced"]),
        ('[material]\ngrain_size_cm = 0.2\n', ["[scene]"]),
        ('[scene]\npx_per_cm = 4\nheap_brightness = "darker"\n[material]\ngrain_size_cm = 0\n', ["grain_size_cm"]),
        ("[scene\n", ["TOML"]),
    ],
)
def test_bad_scenes_name_the_problem(tmp_path, text, words):
    with pytest.raises(ConfigError) as info:
        load_scene(_write(tmp_path, text))
    msg = str(info.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_scene(tmp_path / "nope.toml")


def test_from_mapping_without_base_dir():
    s = scene_from_mapping({"scene": {"px_per_cm": 11.36, "heap_brightness": "brighter", "background": "/abs/bg.png"}})
    assert s.background_path == Path("/abs/bg.png")


def test_video_keys():
    s = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter"}})
    assert s.scene.interlaced is None and s.scene.field_order is None and s.scene.frame_rate is None
    assert s.scene.px_per_cm_rel_uncertainty == 0.0
    s = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter", "interlaced": True,
                                      "field_order": "bottom", "frame_rate": 25.0,
                                      "px_per_cm_rel_uncertainty": 0.01}})
    assert s.scene.field_order == "bottom" and s.scene.px_per_cm_rel_uncertainty == 0.01
    for bad, word in (({"field_order": "left"}, "field_order"), ({"frame_rate": 0.0}, "frame_rate"),
                      ({"px_per_cm_rel_uncertainty": -0.1}, "px_per_cm_rel_uncertainty"),
                      ({"interlaced": False, "field_order": "top"}, "field_order")):
        with pytest.raises(ConfigError, match=word):
            scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter", **bad}})
