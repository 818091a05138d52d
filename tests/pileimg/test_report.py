"""The HTML report: self-contained, escaped, sections only when the data exist, opens in a real browser."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd
import pytest

from pileimg.errors import InputError
from pileimg.io.atomic import write_json_atomic
from pileimg.io.rundir import load_run_dir
from pileimg.io.tables import write_profiles, write_table
from pileimg.profiles import make_profile_table
from pileimg.provenance import RunRecord
from pileimg.report import fit_deviation_curve, render_report
from tests.browser import open_in_chromium

EVIL = '<script>alert("x")</script>&'


def _fake_run(tmp_path, *, with_kinks: bool = False):
    d = tmp_path / "run"
    d.mkdir()
    h = np.linspace(0.2, 8.0, 60)
    x = (8.0 - h) / 0.98 + 0.15 * np.log(8.0 / h)
    table = make_profile_table(np.r_[h, h], np.r_[x, x + 0.01], side=np.array(["left"] * 60 + ["right"] * 60), units="cm")
    write_profiles(table, d / "profiles.csv")
    dev = pd.DataFrame({"h": h[::5], "mean": 0.15 * np.log(8.0 / h[::5]), "std": np.full(12, 0.01), "count": np.full(12, 2)})
    write_table(dev, d / "deviation.csv")
    fit = {
        "model": "dry", "method": "linear", "n_points": 120, "aic": -10.0, "bic": -5.0, "redchi": 1.0,
        "params": {"gamma": {"value": 0.98, "stderr": 0.001, "ci95": [0.978, 0.982]},
                   "l_e": {"value": 0.15, "stderr": 0.002, "ci95": [0.146, 0.154]}},
    }
    write_json_atomic(d / "fit.json", fit)
    write_json_atomic(d / "fit_wet.json", {**fit, "model": "wet", "aic": -8.0})
    rec = RunRecord("analyze", parameters={"input": EVIL, "notes": EVIL}, seed=None)
    rec.ran("surface", "always")
    rec.skipped("deinterlace", "scene is progressive")
    rec.extra["h_m"] = 8.0
    rec.write(d)
    if with_kinks:
        hk = np.arange(1.0, 50.0)
        write_table(pd.DataFrame({"h": hk, "rho": 3.0 / hk, "rho0": 0.001 * hk}), d / "kinks.csv")
    return d


def test_report_is_self_contained_and_escaped(tmp_path):
    run = load_run_dir(_fake_run(tmp_path, with_kinks=True))
    html_text = render_report([run], title=EVIL)
    assert "<script>" not in html_text
    assert "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt;&amp;" in html_text
    assert not re.search(r'src="(?!data:image/png;base64,)', html_text), "every image must be embedded"
    assert html_text.count("<img") == 3  # profiles, deviation with fit, kink density
    assert "Stages skipped" in html_text and "deinterlace" in html_text
    assert "Model comparison (AIC)" in html_text and "no verdict" in html_text


def test_sections_appear_only_with_their_data(tmp_path):
    d = _fake_run(tmp_path)
    (d / "fit_wet.json").unlink()
    html_text = render_report([load_run_dir(d)])
    assert "Model comparison" not in html_text
    assert "Kink density" not in html_text


def _budget_fit(model: str, chosen: str) -> dict:
    comps = [{"name": "statistical", "stderr": 0.0004, "method": "effective n (h-block sandwich)", "dof": 40},
             {"name": "base line", "stderr": 0.0011}]
    params = {"gamma": {"value": 0.98012, "stderr": 0.0011, "ci95": [0.978, 0.982],
                        "budget": {"components": comps, "total_stderr": 0.0011, "largest": "base line"}},
              "l_e": {"value": 0.150911, "stderr": 0.00123, "ci95": [0.1485, 0.1533],
                      "budget": {"components": comps, "total_stderr": 0.00123, "largest": "base line"}},
              "r": {"value": 1.33, "stderr": 0.01, "ci95": [1.31, 1.35]}}
    if model == "wet":
        params["c"] = {"value": 0.0, "stderr": 0.0002, "ci95": [0.0, 0.0004],
                       "budget": {"components": comps, "total_stderr": 0.0002, "largest": "statistical", "at_bound": True}}
    sel = {"chosen": chosen, "criterion": "Wald", "evidence": {"z": -0.4, "delta_aic_naive": 13.0},
           "reasons": f"{chosen.capitalize()}: c held at the bound."}
    return {"model": model, "method": "linear+budget", "params": params, "units": {"gamma": "1", "l_e": "cm", "c": "1/cm"},
            "selection": sel, "info": {"flags": ["r = l / l_e = 1.33 > 1: r is a trapping probability"]}}


def test_summary_box_opens_the_report_rounded_to_the_uncertainty(tmp_path):
    d = _fake_run(tmp_path)
    (d / "fit_wet.json").unlink()
    write_json_atomic(d / "fit.json", _budget_fit("dry", "dry"))
    text = render_report([load_run_dir(d)])
    box = text.index('class="summary"')
    assert box < text.index("1. Experiment") if "1. Experiment" in text else box < text.index("<h2>1.")
    assert "l_e</b> = 0.1509 +/- 0.0012 cm" in text and "gamma</b> = 0.9801 +/- 0.0011" in text
    assert "largest item: base line" in text and "Verdict:" in text
    assert "trapping probability" in text  # the r > 1 flag
    assert "covariance only" in text and "base line" in text  # the budget table


def test_report_of_a_dry_and_a_wet_run_of_one_input_compares_them(tmp_path):
    dirs = []
    for model in ("dry", "wet"):
        sub = tmp_path / model
        sub.mkdir()
        d = _fake_run(sub)
        (d / "fit_wet.json").unlink()
        write_json_atomic(d / "fit.json", _budget_fit(model, "dry"))
        dirs.append(d)
    text = render_report([load_run_dir(d) for d in dirs])
    assert "Dry against wet" in text and "Verdict: DRY" in text
    assert text.count('class="summary"') == 1  # one answer for the one input


def test_fit_curve_matches_eq3():
    h = np.array([0.5, 1.0, 4.0])
    fit = {"model": "dry", "params": {"gamma": {"value": 1.0}, "l_e": {"value": 0.3}}}
    np.testing.assert_allclose(fit_deviation_curve(fit, h, h_m=4.0), 0.3 * np.log(4.0 / h))


def test_empty_dir_is_an_input_error(tmp_path):
    with pytest.raises(InputError, match="holds no pileimg outputs"):
        load_run_dir(tmp_path)
    with pytest.raises(InputError, match="not a run directory"):
        load_run_dir(tmp_path / "nope")


@pytest.mark.browser
def test_report_opens_in_headless_chromium(tmp_path):
    run = load_run_dir(_fake_run(tmp_path, with_kinks=True))
    page_path = tmp_path / "report.html"
    page_path.write_text(render_report([run]), encoding="utf-8")
    page = open_in_chromium(page_path, work_dir=tmp_path)
    assert page.console_errors == []
    assert len(page.images) == 3
    for img in page.images:
        assert img["complete"] and img["w"] >= 200 and img["h"] >= 150, img
    assert page.screenshot is not None and page.screenshot.stat().st_size > 10_000
