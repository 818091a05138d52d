"""``pileimg report`` from the command line."""

from __future__ import annotations

import pytest

from pileimg.cli import main
from tests.pileimg.test_report import _fake_run


def test_report_command_writes_html(tmp_path):
    run_dir = _fake_run(tmp_path)
    out = tmp_path / "r" / "report.html"
    assert main(["report", str(run_dir), "--out", str(out), "-q"]) == 0
    text = out.read_text()
    assert text.startswith("<!DOCTYPE html>") and "data:image/png;base64," in text


def test_report_on_missing_dir_is_one_line_error(tmp_path, capsys):
    code = main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "r.html")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "not a run directory" in err and "Traceback" not in err


def test_help_has_examples(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["report", "--help"])
    assert exc.value.code == 0
    assert "examples:" in capsys.readouterr().out
