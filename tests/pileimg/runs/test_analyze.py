"""The analyze run end to end: its files, the edge-method spread on the run's own calibration, the sample video."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import pileimg.runs.profiles as runs_profiles
from pileimg.io.tables import read_profiles, read_table
from pileimg.runs.analyze import AnalyzeRun, edge_frames, run_analyze

from .._heaps import heap, scene, write_sequence

REPO = Path(__file__).resolve().parents[3]
SAMPLE = REPO / "data_samples"


def test_analyze_writes_the_fit_and_its_diagnostics(tmp_path):
    src, _ = write_sequence(tmp_path, heap(), [0.0, 1.3, 2.7])
    res = run_analyze(src, scene(tmp_path, scene={"base_y_px": 360.0, "sides": ["left", "right"]},
                                 material={"grain_size_cm": 0.05}), tmp_path / "out")
    assert isinstance(res, AnalyzeRun) and res["fit"] is res.analysis.fit is res.fit
    out = tmp_path / "out"
    for name in ("fit.json", "fit_dry.json", "fit_wet.json", "deviation.csv", "residuals.csv", "run.json"):
        assert (out / name).is_file(), name
    al, _ = read_table(out / "alignment.csv")
    assert {"frame", "sample", "time", "side", "shift_cm", "residual_rms_cm"} <= set(al.columns)
    assert len(read_profiles(out / "profiles_aligned.csv").data) == len(res.profiles_run.table.data)
    rec = json.loads((out / "run.json").read_text())
    ran = {s["stage"] for s in rec["stages_run"]}
    assert {"base", "align:left", "align:right", "fit", "average", "edge-spread"} <= ran
    assert rec["selection"] == json.loads((out / "fit.json").read_text())["selection"]
    assert set(rec["budget"]["systematics"]["edge_method"]) == {"dry", "wet"}


def test_the_edge_spread_reuses_the_runs_calibration(tmp_path, monkeypatch):
    # one calibration per run: the other sub-pixel methods see the same base, tilt and fields
    src, _ = write_sequence(tmp_path, heap(tilt_deg=1.0), [0.0, 1.0, 2.0, 3.0])
    calls = []
    real = runs_profiles.calibrate

    def counted(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(runs_profiles, "calibrate", counted)
    res = run_analyze(src, scene(tmp_path), tmp_path / "out")
    assert len(calls) == 1
    why = next(s["why"] for s in res.profiles_run.record.stages_run if s["stage"] == "edge-spread")
    assert "on frame(s) 0, 2, 3" in why and "linear is replaced by area, parabola, erf, mass" in why


def test_edge_frames_spread_over_the_run():
    import pandas as pd

    fr = pd.DataFrame({"frame": [0, 1, 2, 3, 4, 5, 6], "status": ["ok"] * 6 + ["skipped"]})
    assert edge_frames(fr) == [0, 2, 5]
    assert edge_frames(fr.iloc[:1]) == [0] and edge_frames(fr.iloc[6:]) == []


@pytest.mark.skipif(not (SAMPLE / "heap.avi").is_file(), reason="data_samples/heap.avi not generated")
def test_lead_sphere_sample_gamma_and_l_e(tmp_path):
    from pileimg.scene import load_scene

    truth = json.loads((SAMPLE / "truth.json").read_text())
    res = run_analyze(SAMPLE / "heap.avi", load_scene(SAMPLE / "scene.toml"), tmp_path / "lead")
    fit = res.fit
    assert fit.params["gamma"].value == pytest.approx(truth["gamma"], rel=0.01)
    assert fit.params["l_e"].value == pytest.approx(truth["l_e_cm"], rel=0.05)
    fitj = json.loads((tmp_path / "lead" / "fit.json").read_text())
    assert fitj["model"] == "dry" and fitj["units"]["l_e"] == "cm"
    assert np.isfinite(fitj["params"]["l_e"]["stderr"])


def test_the_edge_spread_takes_its_frames_from_the_decoding_pass(tmp_path, monkeypatch):
    # the frames of the edge spread are kept while the run decodes: the input is not read again
    import pileimg.runs.analyze as runs_analyze
    from pileimg.io.frames import FrameSelection
    from pileimg.runs.profiles import planned_frames

    assert planned_frames(FrameSelection(), 100, 7) == (0, 16, 33, 50, 66, 82, 99)
    assert planned_frames(FrameSelection(10, 20, 2), 100, 3) == (10, 14, 18)
    assert planned_frames(FrameSelection(), None, 7) == ()
    src, _ = write_sequence(tmp_path, heap(), [0.0, 0.7, 1.4, 2.1, 2.8])

    def no_second_read(*a, **k):
        raise AssertionError("the edge spread read the input again")

    monkeypatch.setattr(runs_analyze, "FrameReader", no_second_read)
    res = run_analyze(src, scene(tmp_path, scene={"base_y_px": 360.0}, material={"grain_size_cm": 0.05}),
                      tmp_path / "out")
    assert set(res.profiles_run.kept_frames) == {0, 1, 2, 3, 4}
    rec = json.loads((tmp_path / "out" / "run.json").read_text())
    spread = next(s for s in rec["stages_run"] if s["stage"] == "edge-spread")
    assert "on frame(s) 0, 2, 4" in spread["why"]
