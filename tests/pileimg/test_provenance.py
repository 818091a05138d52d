"""run.json records and atomic writes."""

from __future__ import annotations

import json

import pytest

from pileimg import __version__
from pileimg.io.atomic import atomic_path, write_json_atomic
from pileimg.provenance import RunRecord


def test_run_record_has_provenance(tmp_path):
    rec = RunRecord("test", parameters={"a": 1}, seed=42)
    with rec.timer.stage("work"):
        sum(range(1000))
    rec.ran("work", "always")
    rec.skipped("deinterlace", "scene is progressive")
    data = json.loads(rec.write(tmp_path).read_text())
    assert data["version"] == __version__
    assert data["seed"] == 42 and data["parameters"] == {"a": 1}
    assert data["timings_s"]["work"] >= 0.0
    assert data["stages_skipped"] == [{"stage": "deinterlace", "why": "scene is progressive"}]
    assert isinstance(data["git_sha"], str) and data["git_sha"]
    assert "numpy" in data["versions"]


def test_atomic_write_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "out.json"
    write_json_atomic(target, {"ok": 1})
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("crash mid-write")
    assert json.loads(target.read_text()) == {"ok": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


def test_json_refuses_nan(tmp_path):
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "x.json", {"v": float("nan")})


def test_atomic_outputs_have_umask_permissions(tmp_path):
    import os

    mask = os.umask(0o022)
    try:
        path = write_json_atomic(tmp_path / "p.json", {})
    finally:
        os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o644
