"""``run_demo``'s own logic with its stages faked: order, relative paths, stages left out, the data folder."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from pileimg.errors import InputError
from pileimg.provenance import RunRecord
from pileimg.runs import demo


def _fake_run(out, command: str) -> None:
    Path(out).mkdir(parents=True, exist_ok=True)
    RunRecord(command, parameters={}).write(Path(out))


@pytest.fixture
def faked(monkeypatch):
    """Every heavy stage replaced by one that writes an empty run and records what it was given."""
    calls: dict[str, object] = {}

    def analyze(video, scene, out, **kw):
        calls["experiment"] = (Path(video).name, kw)
        _fake_run(out, "analyze")
        return {"fit": None}

    def simulate(params, out, **kw):
        calls["simulation"] = (params.L, params.particles, kw)
        _fake_run(out, "simulate")

    def compare(exp, sim, *, out_dir, **kw):
        calls["compare"] = (exp.path, sim.path, kw)
        _fake_run(out_dir, "compare")

    def no_bench(name):
        raise InputError("benchmark scripts not found here")

    def render(runs, **kw):
        calls["report"] = [r.path for r in runs]
        return "<html></html>"

    monkeypatch.setattr(demo, "run_analyze", analyze)
    monkeypatch.setattr(demo, "closing_line", lambda fit: "fit line")
    monkeypatch.setattr(demo, "simulate_to_dir", simulate)
    monkeypatch.setattr(demo, "compare_run_dirs", compare)
    monkeypatch.setattr(demo, "load_benchmark", no_bench)
    monkeypatch.setattr(demo, "render_report", render)
    return calls


def test_run_demo_runs_its_stages_in_order_and_names_runs_relatively(faked, tmp_path):
    seen: list[str] = []
    report = demo.run_demo(tmp_path / "d", seed=5, on_stage=seen.append)
    assert seen == list(demo.DEMO_STAGES)
    assert report == tmp_path / "d" / "report.html" and report.read_text() == "<html></html>"
    assert faked["experiment"] == ("heap.avi", {"model": "auto"})
    assert faked["simulation"][:2] == (demo.DEMO_SIMULATION["L"], demo.DEMO_SIMULATION["particles"])
    assert faked["simulation"][2]["seed"] == 5
    # compare names its inputs from its own directory, the report from the demo's: both stay valid when moved
    assert faked["compare"][:2] == (Path("../experiment"), Path("../simulation"))
    assert faked["compare"][2]["model"] == "auto"
    assert faked["report"] == [Path("experiment"), Path("simulation"), Path("compare")]
    run = json.loads((tmp_path / "d" / "run.json").read_text())
    assert run["command"] == "demo" and run["seed"] == 5
    assert [s["stage"] for s in run["stages_run"]] == ["experiment", "simulation", "compare", "report"]
    assert run["stages_skipped"] == [{"stage": "bench", "why": "benchmark scripts not found here"}]
    assert "fit line" in run["stages_run"][0]["why"]


def test_data_samples_dir_override_and_error(tmp_path, monkeypatch):
    assert (demo.data_samples_dir() / "scene.toml").is_file()
    (tmp_path / "scene.toml").write_text("")
    monkeypatch.setenv("PILEIMG_DATA_SAMPLES", str(tmp_path))
    assert demo.data_samples_dir() == tmp_path
    monkeypatch.setattr(demo, "files", lambda name: (_ for _ in ()).throw(ModuleNotFoundError(name)))
    monkeypatch.setattr(demo, "__file__", os.fspath(tmp_path / "a" / "b" / "demo.py"))
    monkeypatch.setenv("PILEIMG_DATA_SAMPLES", str(tmp_path / "nowhere"))
    with pytest.raises(InputError, match="data samples not found"):
        demo.data_samples_dir()
