"""A project's conventions (issue 18): licence, citation, one version, python -m, run.log, versions in run.json."""

from __future__ import annotations

import json
import logging
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

import pileimg
from pileimg.cli import main
from pileimg.io.runlog import capture_run_log
from pileimg.provenance import library_versions
from tests.pileimg._heaps import heap, write_sequence

REPO = Path(__file__).resolve().parents[2]


def test_licence_and_citation() -> None:
    text = (REPO / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License") and "Neither the name of the copyright holder" in text
    cff = (REPO / "CITATION.cff").read_text()
    assert "cff-version: 1.2.0" in cff and "doi: 10.1103/PhysRevLett.76.4911" in cff
    assert "Physical Review Letters" in cff and "volume: 76" in cff and "start: 4911" in cff
    assert f'version: "{pileimg.__version__}"' in cff


def test_the_version_is_defined_once() -> None:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert metadata.version("pileimg") == pileimg.__version__
    assert any("POSIX" in c for c in project["classifiers"])


def test_run_json_records_pyav_ffmpeg_and_pyarrow() -> None:
    v = library_versions()
    assert v["av"] != "not installed" and v["pyarrow"] != "not installed"
    assert v["ffmpeg (opencv)"].startswith("libavcodec") and "libavcodec" in v["ffmpeg (pyav)"]


def test_run_log_holds_what_dash_v_shows(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    src, _ = write_sequence(tmp_path, heap(), [0.0, 1.0])
    (tmp_path / "scene.toml").write_text('[scene]\npx_per_cm = 40.0\nheap_brightness = "brighter"\n')
    assert main(["profiles", str(src), "--scene", str(tmp_path / "scene.toml"), "--out", str(tmp_path / "out")]) == 0
    log = (tmp_path / "out" / "run.log").read_text()
    assert "stage base: ran" in log and "INFO" in log
    assert "stage base" not in capsys.readouterr().err  # without -v the terminal does not show it
    manifest = json.loads((tmp_path / "out" / ".pileimg" / "manifest.json").read_text())["outputs"]
    assert "run.log" in manifest


def test_capture_leaves_a_library_users_logging_alone(tmp_path: Path, monkeypatch) -> None:  # type: ignore[no-untyped-def]
    logger = logging.getLogger("pileimg")
    # a library user's set-up (an earlier CLI call in this process configured it otherwise)
    monkeypatch.setattr(logger, "handlers", [logging.NullHandler()])
    monkeypatch.setattr(logger, "propagate", True)
    monkeypatch.setattr(logger, "level", logging.NOTSET)
    before = (logger.level, list(logger.handlers))
    with capture_run_log(tmp_path) as path:
        logging.getLogger("pileimg.test").warning("seen")
        logging.getLogger("pileimg.test").info("quiet")
    assert (logger.level, list(logger.handlers)) == before
    text = path.read_text()
    assert "seen" in text and ("quiet" in text) is (logger.getEffectiveLevel() <= logging.INFO)
    assert logging.getLogger("pileimg").propagate


@pytest.mark.parametrize("name", ["calibrate", "init"])
def test_new_commands_have_examples(name: str, capsys) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(SystemExit):
        main([name, "--help"])
    assert "examples:" in capsys.readouterr().out
