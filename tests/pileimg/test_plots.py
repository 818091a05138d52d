"""Plot functions: Agg only, ax=None makes a figure, the axes come back, PNGs decode."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.axes import Axes

from pileimg import plots


def test_each_plot_returns_axes_and_draws_on_a_given_one():
    ax = plots.new_axes()
    d = pd.DataFrame({"h": [1.0, 2.0], "mean": [0.3, 0.1], "std": [0.01, 0.02], "count": [3, 3]})
    assert plots.plot_deviation(d, ax=ax) is ax
    prof = pd.DataFrame({"sample": "s", "time": 0.0, "side": ["left", "right"] * 3, "h": np.arange(6.0), "x": np.arange(6.0)})
    made = [
        plots.plot_profiles(prof),
        plots.plot_residuals(np.arange(5.0), np.zeros(5)),
        plots.plot_kink_density(np.arange(1.0, 6.0), 3.0 / np.arange(1.0, 6.0), rho0=np.full(5, 0.01)),
        plots.plot_frame_surface(np.zeros((20, 30), np.uint8), np.arange(30.0), np.full(30, 10.0), valid=np.arange(30) % 2 == 0),
        plots.plot_overlay_deviation({"a": d, "b": d}),
    ]
    for a in made:
        assert isinstance(a, Axes)
        assert plots.figure_png(a)[:8] == b"\x89PNG\r\n\x1a\n"


def test_work_precision_picks_the_error_column():
    t = pd.DataFrame({"method": ["a", "b"], "time_s": [0.1, 1.0], "N": [10, 20], "ci95_width_samples": [0.5, 0.1]})
    ax = plots.plot_work_precision(t)
    assert ax.get_ylabel() == "ci95_width_samples"
    with pytest.raises(ValueError, match="no error column"):
        plots.plot_work_precision(t.drop(columns="ci95_width_samples"))


def test_figures_live_on_an_agg_canvas():
    ax = plots.new_axes()
    assert ax.figure.canvas.__class__.__name__ == "FigureCanvasAgg"
