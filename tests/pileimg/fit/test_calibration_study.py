"""A small, fast version of benchmarks/calibration.py: rendered heaps through the pipeline and the budget.

Six stills (three dry, three wet, 0.5 and 2 mm grains, scene or detected base, blur, noise, JPEG):
the verdict must be right on each, and the total ci95 must hold the truth for gamma, l_e (and c on
the wet ones) with at most one miss in the 15 checks, at useful widths (the acceptance limits
1.5 %, 15 %, 40 % of the half-width). The full study (120 scenes, videos too) is in docs/calibration.md.
"""

from __future__ import annotations

import importlib.util

import pytest

from pileimg.runs.bench import benchmarks_dir

_WIDTH = {"gamma": 0.015, "l_e": 0.15, "c": 0.40}


def _calibration():
    spec = importlib.util.spec_from_file_location("pileimg_calibration", benchmarks_dir() / "calibration.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _spec(i: int, *, wet: bool, grain: float, base: str, blur: float, jpeg: int | None) -> dict:
    gamma, l_e, h_m = 0.98, 0.15, 6.0
    width, height = int(2 * (h_m / gamma * 40 + 40 * l_e * 40 + 120)), int(h_m * 40 + 90)
    scene = {"model": "wet" if wet else "dry", "gamma": gamma, "l_e_cm": l_e, "h_m_cm": h_m,
             "c_per_cm": 0.25 / (2 * h_m) if wet else 0.0, "px_per_cm_x": 40.0, "px_per_cm_y": 40.0,
             "width": width, "height": height, "base_y_px": height - 40.5, "grain_size_cm": grain,
             "texture_contrast": 0.3, "noise_sigma": 3.0, "blur_sigma_px": blur,
             "illumination_gradient": (0.2, 0.05), "tilt_deg": 0.0, "jpeg_quality": jpeg,
             "cell_x_px": (20.0, width - 20.0)}
    return {"scene": scene, "frames": 1, "video": None, "base": base, "base_offset_px": 0.2 if base == "scene" else 0.0,
            "heaps": 1, "seed": 1000 + i}


SPECS = [
    _spec(0, wet=False, grain=0.05, base="scene", blur=0.8, jpeg=None),
    _spec(1, wet=False, grain=0.2, base="detect", blur=1.2, jpeg=80),
    _spec(2, wet=False, grain=0.05, base="detect", blur=1.5, jpeg=None),
    _spec(3, wet=True, grain=0.05, base="detect", blur=0.8, jpeg=None),
    _spec(4, wet=True, grain=0.2, base="scene", blur=1.0, jpeg=None),
    _spec(5, wet=True, grain=0.05, base="scene", blur=1.4, jpeg=85),
]


@pytest.fixture(scope="module")
def rows(tmp_path_factory):
    cal = _calibration()
    out = []
    for i, spec in enumerate(SPECS):
        out.extend(r | {"i": i} for r in cal.run_spec(spec, tmp_path_factory.mktemp(f"s{i}"), methods=("budget",)))
    return [r for r in out if r["method"] == "budget"]


def test_verdict_right_on_every_heap(rows):
    verdicts = {r["i"]: (r["verdict"], r["model"]) for r in rows}
    assert len(verdicts) == len(SPECS)
    assert all(v == m for v, m in verdicts.values()), verdicts


def test_total_intervals_hold_the_truth_and_stay_useful(rows):
    checks = [r for r in rows if r["parameter"] in _WIDTH]
    assert len(checks) == 15
    misses = [(r["i"], r["parameter"], r["value"], r["lo"], r["hi"], r["truth"]) for r in checks
              if not r["lo"] <= r["truth"] <= r["hi"]]
    assert len(misses) <= 1, misses
    wide = [(r["i"], r["parameter"], (r["hi"] - r["lo"]) / 2 / r["truth"]) for r in checks
            if (r["hi"] - r["lo"]) / 2 / abs(r["truth"]) > _WIDTH[r["parameter"]]]
    assert not wide, wide

