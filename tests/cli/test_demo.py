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
    return work / "demo"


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
    from pileimg.demo import data_samples_dir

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
