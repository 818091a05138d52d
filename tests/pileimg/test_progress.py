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
    assert getattr(bars, "_bar") is None
    bars("budget", 1, None)
    assert getattr(bars, "_stage") == "budget"
    bars("fit", 0, 2)  # a new stage closes the old bar
    assert getattr(bars, "_stage") == "fit"
    getattr(bars, "close")()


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
