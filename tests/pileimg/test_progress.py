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
