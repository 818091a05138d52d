"""``pileimg demo`` as a new user runs it: the installed command, from an unrelated directory."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.browser import open_in_chromium


def _pileimg_command() -> list[str]:
    exe = Path(sys.executable).with_name("pileimg")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("pileimg")
    if found is None:
        pytest.fail("the pileimg console script is not installed next to this Python")
    return [found]


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory):
    work = tmp_path_factory.mktemp("elsewhere")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PILEIMG_")}
    env["PILEIMG_SHARED"] = str(work / "no-shared-here")  # must not be needed
    proc = subprocess.run(
        [*_pileimg_command(), "demo", "--out", "demo", "-q"],
        cwd=work, env=env, capture_output=True, text=True, timeout=600, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    (work / "demo.stdout").write_text(proc.stdout)
    return work / "demo"


def test_demo_ends_with_the_headline_then_the_report(demo_dir):
    """The answer on the terminal: verdict, gamma and l_e with their totals, the simulation's l_e/l."""
    lines = (demo_dir.parent / "demo.stdout").read_text().strip().splitlines()
    assert lines[-1] == "report: demo/report.html"
    head = lines[-2]
    fit = json.loads((demo_dir / "experiment" / "fit.json").read_text())
    assert head.startswith(f"experiment: {fit['selection']['chosen']}; gamma = ")
    assert "l_e = " in head and " cm; simulation: l_e/l = " in head
    for d in (demo_dir, demo_dir / "experiment", demo_dir / "simulation", demo_dir / "compare"):
        assert "INFO" in (d / "run.log").read_text(), d


def test_demo_writes_report_and_machine_readable_outputs(demo_dir):
    report = demo_dir / "report.html"
    assert report.is_file() and report.stat().st_size > 50_000
    text = report.read_text(encoding="utf-8")
    for section in ("Frame", "after horizontal alignment", "Deviation from the straight line", "Dry or wet", "Verdict:",
                    "Kink density", "Stages run", "Error against run time", "Provenance", "Experiment against simulation",
                    "Residuals x − x_model"):
        assert section in text, section
    run = json.loads((demo_dir / "run.json").read_text())
    assert run["command"] == "demo" and run["seed"] is not None
    for sub in ("experiment", "simulation", "compare"):
        assert (demo_dir / sub / "run.json").is_file(), sub
    assert (demo_dir / "experiment" / "fit.json").is_file()
    assert (demo_dir / "simulation" / "profiles.parquet").is_file()


def test_demo_story_is_right(demo_dir):
    """The bundled heap's model is the verdict, and the total ci95 hold its true gamma and l_e."""
    from pileimg.runs.demo import data_samples_dir

    truth = json.loads((data_samples_dir() / "truth.json").read_text())
    fit = json.loads((demo_dir / "experiment" / "fit.json").read_text())
    assert fit["selection"]["chosen"] == truth["model"]
    for name, key in (("gamma", "gamma"), ("l_e", "l_e_cm")):
        lo, hi = fit["params"][name]["ci95"]
        assert lo <= truth[key] <= hi, (name, lo, hi, truth[key])
        assert fit["params"][name]["budget"]["components"][0]["name"] == "statistical"
    text = (demo_dir / "report.html").read_text(encoding="utf-8")
    assert text.index('class="summary"') < text.index("1. Experiment")  # the answer first


@pytest.mark.browser
def test_demo_report_opens_in_chromium(demo_dir, tmp_path):
    page = open_in_chromium(demo_dir / "report.html", work_dir=tmp_path)
    assert page.console_errors == []
    assert len(page.images) >= 6
    for img in page.images:
        assert img["complete"] and img["w"] >= 200 and img["h"] >= 150, img


# --- the demo is staged: an earlier demo in DIR is replaced only when the new one succeeds -----------------------

def _tree(d: Path) -> dict[str, bytes]:
    """Every file under *d* and its bytes (the lock file, emptied by each run, left out)."""
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and p.relative_to(d) != Path(".pileimg", "lock")}


def _assert_paths_hold(demo: Path) -> None:
    """The paths the demo's outputs record lead to the right runs from where the outputs are now."""
    import re

    for p in demo.rglob("*"):
        if p.is_file() and p.suffix in (".json", ".html", ".csv") and ".pileimg" not in p.relative_to(demo).parts:
            assert ".pileimg" not in p.read_text(encoding="utf-8"), f"{p} names the staging directory"
    params = json.loads((demo / "compare" / "run.json").read_text())["parameters"]
    for key, command in (("exp_dir", "analyze"), ("sim_dir", "simulate")):
        target = demo / "compare" / params[key]
        assert json.loads((target / "run.json").read_text())["command"] == command, (key, params[key])
    named = re.findall(r"<h2>\d+\. \w+: <code>([^<]+)</code></h2>", (demo / "report.html").read_text(encoding="utf-8"))
    assert sorted(named) == ["bench", "compare", "experiment", "simulation"] or sorted(named) == ["compare", "experiment", "simulation"]
    for name in named:
        assert (demo / name / "run.json").is_file(), name


def test_demo_paths_are_relative_to_the_demo(demo_dir):
    _assert_paths_hold(demo_dir)


def _fake_stages(monkeypatch: pytest.MonkeyPatch, demo_dir: Path, fail_at: str, exc: BaseException) -> None:
    """Stages that write a new sub-run (a copy of the fixture's, marked) and the one at *fail_at* raising after writing."""
    def sub_run(name: str, out: Path) -> None:
        shutil.copytree(demo_dir / name, out, dirs_exist_ok=True)
        (out / "NEW").write_text("written by the failing demo")
        (out / "run.json").write_text((out / "run.json").read_text().replace('"seed"', '"new_seed"'))
        if fail_at == name:
            raise exc

    def analyze(video, scene, out, **kw):
        sub_run("experiment", Path(out))
        return {"fit": None}

    def simulate(params, out, **kw):
        sub_run("simulation", Path(out))

    def compare(exp, sim, *, out_dir, **kw):
        sub_run("compare", Path(out_dir))

    def render(runs, **kw):
        raise exc

    def no_bench(name):
        from pileimg.errors import InputError

        raise InputError("left out in this test")

    monkeypatch.setattr("pileimg.runs.demo.run_analyze", analyze)
    monkeypatch.setattr("pileimg.runs.demo.closing_line", lambda fit: "fake")
    monkeypatch.setattr("pileimg.runs.demo.simulate_to_dir", simulate)
    monkeypatch.setattr("pileimg.runs.demo.compare_run_dirs", compare)
    monkeypatch.setattr("pileimg.runs.demo.load_benchmark", no_bench)
    monkeypatch.setattr("pileimg.runs.demo.render_report", render)


@pytest.mark.parametrize(("fail_at", "exc", "code"), [
    ("experiment", "input", 2),
    ("simulation", "internal", 1),
    ("compare", "interrupt", 130),
    ("report", "input", 2),
])
def test_failed_demo_leaves_the_earlier_demo_byte_identical(fail_at, exc, code, demo_dir, tmp_path, monkeypatch, capsys):
    from pileimg.cli import main
    from pileimg.errors import InputError

    old = tmp_path / "demo"
    shutil.copytree(demo_dir, old)
    (old / "notes.txt").write_text("the user's")
    before = _tree(old)
    error = {"input": InputError("boom midway"), "internal": RuntimeError("boom midway"), "interrupt": KeyboardInterrupt()}[exc]
    _fake_stages(monkeypatch, demo_dir, fail_at, error)
    assert main(["demo", "--out", str(old), "-q"]) == code
    assert capsys.readouterr().err.count("\n") == 1
    assert _tree(old) == before
    # and the demo after it starts afresh (no checkpoint to --resume: the demo has no such option)
    assert not (old / ".pileimg" / "stage").exists()


def test_demo_rerun_replaces_every_output_and_its_paths_hold(demo_dir, tmp_path, monkeypatch):
    import time

    from pileimg.cli import main

    old = tmp_path / "demo"
    shutil.copytree(demo_dir, old)
    (old / "notes.txt").write_text("the user's")
    (old / "simulation" / "lattice_9.npz").write_bytes(b"stale")
    (old / "bench" / "bench_fit_stale.csv").write_text("stale")
    before = _tree(old)
    started = time.time()
    # a smaller simulation than the fixture's: seconds, and its outputs differ from the old ones
    monkeypatch.setattr("pileimg.runs.demo.DEMO_SIMULATION", {"L": 64, "particles": 1500, "inject_every": 8, "samples": 2})
    assert main(["demo", "--out", str(old), "-q", "--seed", "7"]) == 0
    after = _tree(old)
    assert after["notes.txt"] == b"the user's"
    for stale in ("simulation/lattice_9.npz", "simulation/lattice_3.npz", "bench/bench_fit_stale.csv"):
        assert stale not in after, stale
    for name in ("run.json", "experiment/run.json", "simulation/run.json", "compare/run.json", "report.html"):
        assert (old / name).stat().st_mtime >= started and after[name] != before[name], name
    assert json.loads(after["simulation/run.json"])["parameters"]["L"] == 64
    assert json.loads(after["run.json"])["seed"] == 7
    assert not (old / ".pileimg" / "stage").exists()
    _assert_paths_hold(old)


def test_stage_an_interrupted_demo_left_is_discarded_not_refused(demo_dir, tmp_path, monkeypatch, capsys):
    """The demo has no --resume or --fresh: a stage holding a checkpoint must not block the next demo."""
    from pileimg.cli import main
    from pileimg.errors import InputError

    old = tmp_path / "demo"
    shutil.copytree(demo_dir, old)
    before = _tree(old)
    left = old / ".pileimg" / "stage" / "experiment" / ".partial"
    left.mkdir(parents=True)
    (left / "state.csv").write_text("frame\n0\n")
    (old / ".pileimg" / "stage.json").write_text('{"command": "demo", "pid": 1}')
    _fake_stages(monkeypatch, demo_dir, "report", InputError("boom at the report"))
    assert main(["demo", "--out", str(old), "-q"]) == 2
    assert "boom at the report" in capsys.readouterr().err  # it ran (and failed at its last stage), not refused
    assert _tree(old) == before
