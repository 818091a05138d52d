"""The progress callback protocol (pileimg.progress)."""

from __future__ import annotations

import pytest

from pileimg.progress import report, resolve


def test_report_calls_the_callback_and_ignores_none() -> None:
    seen: list[tuple[str, int, int | None]] = []
    report(lambda s, d, t: seen.append((s, d, t)), "fit", 1, 3)
    report(None, "fit", 2, 3)
    assert seen == [("fit", 1, 3)]


def test_resolve() -> None:
    assert resolve(None) is None and resolve(False) is None
    fn = lambda s, d, t: None  # noqa: E731
    assert resolve(fn) is fn
    with pytest.raises(TypeError, match="progress must be"):
        resolve(3)  # type: ignore[arg-type]


def test_auto_bars_follow_the_stages(capsys: pytest.CaptureFixture[str]) -> None:
    bars = resolve(True)
    assert bars is not None
    bars("extract", 0, 4)
    bars("extract", 4, 4)  # reaching the total closes the bar
    assert bars._bar is None
    bars("budget", 1, None)
    assert bars._stage == "budget"
    bars("fit", 0, 2)  # a new stage closes the old bar
    assert bars._stage == "fit"
    bars.close()


def test_analyze_reports_the_fit_stage() -> None:
    import numpy as np

    from pileimg.analysis import analyze
    from pileimg.models import DryTail
    from pileimg.profiles import make_profile_table

    h = np.linspace(0.02, 2.9, 150)
    x = np.concatenate([DryTail(0.98, 0.15, 3.0).x_of_h(h) + 0.01 * t for t in range(3)])
    table = make_profile_table(np.tile(h, 3), x, time=np.repeat([0.0, 1.0, 2.0], h.size))
    seen: list[tuple[str, int, int | None]] = []
    analyze(table, model="auto", grain_size=0.05, progress=lambda s, d, t: seen.append((s, d, t)))
    fit_calls = [c for c in seen if c[0] == "fit"]
    assert fit_calls[0] == ("fit", 0, 2) and fit_calls[-1] == ("fit", 2, 2)


def test_stage_bars_one_bar_per_stage(monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from pileimg.cli._progress import StageBars

    err = io.StringIO()
    monkeypatch.setattr("sys.stderr", err)
    bars = StageBars(delay=0.0, prefix="heap.avi: ")
    bars("extract", 0, 4)
    bars("extract", 2, 4)
    bars("fit", 0, 2)  # a stage inside another gets its own bar; the first stays
    assert set(bars._bars) == {"extract", "fit"}
    bars("extract", 4, 4)
    assert set(bars._bars) == {"fit"}
    bars("budget:dry", 3, 3)  # ended before it was seen running: no bar
    assert "budget:dry" not in bars._bars
    bars("calibrate", 0, None)
    bars.close()
    assert bars._bars == {}
    text = err.getvalue()
    assert "heap.avi: extract" in text and "frame" in text and "heap.avi: fit" in text


def test_stage_bars_only_on_a_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from pileimg.cli._progress import stage_bars

    with stage_bars(argparse.Namespace(quiet=False)) as bars:  # pytest's stderr is no terminal
        assert bars is None
    monkeypatch.setattr("sys.stderr.isatty", lambda: True, raising=False)
    with stage_bars(argparse.Namespace(quiet=True)) as bars:
        assert bars is None
