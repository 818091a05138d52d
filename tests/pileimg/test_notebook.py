"""Results in a notebook: short text forms, HTML summaries, Analysis.plot and in-memory reports."""

from __future__ import annotations

import numpy as np
import pytest

from pileimg.analysis import analyze
from pileimg.compare import compare_tables
from pileimg.fit import fit_profiles
from pileimg.fit.rounding import closing_line
from pileimg.models import DryTail
from pileimg.notebook import REPR_LIMIT
from pileimg.profiles import make_profile_table
from pileimg.report import render_report


def _table(n: int = 4, noise: float = 0.002, seed: int = 0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    h = np.linspace(0.02, 2.9, 300)
    x = np.concatenate([DryTail(0.98, 0.15, 3.0).x_of_h(h) + 0.01 * t + noise * rng.standard_normal(h.size)
                        for t in range(n)])
    return make_profile_table(np.tile(h, n), x, time=np.repeat(np.arange(n, dtype=float), h.size))


@pytest.fixture(scope="module")
def analysis():  # type: ignore[no-untyped-def]
    return analyze(_table(), model="auto", grain_size=0.05)


def test_fit_repr_is_the_closing_line_and_short(analysis) -> None:  # type: ignore[no-untyped-def]
    text = repr(analysis.fit)
    assert text.startswith("FitResult(") and closing_line(analysis.fit) in text and len(text) < REPR_LIMIT
    many = fit_profiles(_table(n=200), model="dry")  # many per-profile parameters stay out of it
    assert len(repr(many)) < 400 and "h_m[" not in repr(many)


def test_fit_html_has_the_summary_and_the_budget(analysis) -> None:  # type: ignore[no-untyped-def]
    html = analysis.fit._repr_html_()
    assert 'class="summary"' in html and "gamma" in html and "Verdict" in html
    assert "Error budget" in html and "statistical" in html
    assert "<script" not in html


def test_analysis_repr_html_and_plot(analysis) -> None:  # type: ignore[no-untyped-def]
    text = repr(analysis)
    assert text.startswith("Analysis(dry; gamma = ") and len(text) < REPR_LIMIT
    html = analysis._repr_html_()
    assert 'class="summary"' in html and "The wet fit, not chosen" in html
    ax = analysis.plot()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any("fit" in s for s in labels) and any("side" in s for s in labels)
    # the curve is the fit's delta(h): at the lowest bin it lies within the data's error bars
    line = ax.get_lines()[-1]
    d = analysis.deviation.sort_values("h")
    assert np.interp(d["h"].iloc[1], line.get_ydata()[::-1] if line.get_ydata()[0] > line.get_ydata()[-1]
                     else line.get_ydata(), line.get_xdata()) == pytest.approx(d["mean"].iloc[1], abs=0.01)
    import matplotlib.pyplot as plt  # an axes passed in is drawn on

    fig = plt.figure()
    try:
        assert analysis.plot(ax=fig.add_subplot()) is fig.axes[0]
    finally:
        plt.close(fig)


def test_comparison_repr_and_html() -> None:
    sim = make_profile_table(np.tile(np.arange(1.0, 60.0), 3),
                             np.concatenate([DryTail(3 ** 0.5, 2.3, 60.0).x_of_h(np.arange(1.0, 60.0)) + t
                                             for t in range(3)]),
                             time=np.repeat([0.0, 1.0, 2.0], 59))
    cmp = compare_tables(_table(), sim, exp_grain_size=0.05, models=("dry",), bootstrap=0)
    text = repr(cmp)
    import re

    m = re.match(r"Comparison\(dry: l_e/l experiment ([0-9.]+) \+/- [0-9.]+, simulation ([0-9.]+)", text)
    assert m is not None, text
    assert float(m.group(1)) == pytest.approx(3.0, abs=0.01) and float(m.group(2)) == pytest.approx(2.3)
    assert len(text) < REPR_LIMIT
    html = cmp._repr_html_()
    assert "Experiment against simulation" in html and "l_e_over_l" in html
    report = render_report([cmp], title="in memory")
    assert "Experiment against simulation" in report


def test_render_report_takes_in_memory_results_and_paths(analysis, tmp_path) -> None:  # type: ignore[no-untyped-def]
    html = render_report([analysis, analysis.fit], title="mixed")
    assert html.count('class="summary"') >= 1 and "Deviation from the straight line" in html
    assert "analysis (in memory)" in html and "fit (in memory)" in html
    from pileimg.errors import InputError

    with pytest.raises(InputError, match="cannot report a int"):
        render_report([3])
    with pytest.raises(InputError):
        render_report([tmp_path / "missing"])


def test_progress_true_draws_tqdm_bars(capsys) -> None:  # type: ignore[no-untyped-def]
    res = analyze(_table(n=2), model="auto", progress=True)
    assert res.fit.model in ("dry", "wet")
    assert "fit:" in capsys.readouterr().err  # one tqdm.auto bar per stage, on stderr outside a notebook


def test_param_repr_is_one_short_line(analysis) -> None:  # type: ignore[no-untyped-def]
    p = analysis.fit.params["l_e"]
    text = repr(p)
    assert text.startswith("Param(l_e = ") and "ci95 [" in text and "total; largest: " in text
    assert "\n" not in text and len(text) < 200 and "components" not in text
    assert repr(fit_profiles(_table(), model="dry", gamma=0.98).params["gamma"]) == "Param(gamma = 0.98, fixed)"
