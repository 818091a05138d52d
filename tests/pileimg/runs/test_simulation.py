"""A simulated run directory carries what the report needs to draw the paper's Figs. 3 and 4."""

from __future__ import annotations

import math
from html import escape as html_escape

import numpy as np

from pileimg.io.rundir import load_run_dir
from pileimg.report import render_report, simulation_curves
from sim.params import SimParams
from pileimg.runs.simulation import simulate_to_dir


def test_wet_run_reports_delta_against_paper_and_fitted_models_and_rho0(tmp_path):
    out = tmp_path / "run"
    simulate_to_dir(SimParams(L=48, particles=700, eta=0.02), out, samples=4, seed=11, n_jobs=1, kink_bin=2.0)
    assert (out / "fit.json").is_file() and (out / "fit_wet.json").is_file()
    run = load_run_dir(out)
    curves, h_m = simulation_curves(run)
    assert set(curves) == {"eq. (3), paper: γ = √3, l_e = 3", "eq. (3), fitted",
                           "eq. (6), paper: c′ = 0.39, r = 0.35", "eq. (6), fitted"}
    h, delta = curves["eq. (3), paper: γ = √3, l_e = 3"]
    np.testing.assert_allclose(delta, 3.0 * np.log(h_m / h))
    h, delta = curves["eq. (6), paper: c′ = 0.39, r = 0.35"]
    c = math.sqrt(3) / 2 * 0.39 * 0.02
    np.testing.assert_allclose(delta, np.log(h_m / h) / 0.35 - (h_m - h) / math.sqrt(3) * c * (h + h_m))
    html = render_report([run])
    assert html_escape("against the paper's constants and the fitted ones") in html
    assert "Blocked surface density ρ0(h) and kink density ρ(h)" in html


def test_dry_run_has_no_wet_fit_and_says_why(tmp_path):
    out = tmp_path / "run"
    simulate_to_dir(SimParams(L=48, particles=700), out, samples=2, seed=11, n_jobs=1, kink_bin=2.0)
    assert not (out / "fit_wet.json").exists()
    run = load_run_dir(out)
    assert any(s["stage"] == "fit_wet" for s in run.run["stages_skipped"])
    curves, _ = simulation_curves(run)
    assert set(curves) == {"eq. (3), paper: γ = √3, l_e = 3", "eq. (3), fitted"}


def test_preset_run_draws_delta_and_rho0_against_the_paper_with_between_sample_bars(tmp_path):
    from pileimg.report import preset_figures, preset_paper_curves
    from sim.presets import get_preset

    out = tmp_path / "fig4"
    preset = get_preset("fig4-eta0.005")
    simulate_to_dir(preset.params, out, samples=3, seed=4, n_jobs=1, preset="fig4-eta0.005")
    run = load_run_dir(out)
    assert run.run["parameters"]["preset"] == "fig4-eta0.005"
    assert {"ci95_samples", "n_samples"} <= set(run.deviation.columns) and run.deviation["n_samples"].max() == 3
    assert {"rho0_ci95", "n_surfaces"} <= set(run.kinks.columns)
    curves = preset_paper_curves(run)
    (label, (h, delta)), = curves["delta"].items()
    h_m, apex = curves["h_m"], curves["paper_h_m"]
    c = math.sqrt(3) / 2 * 0.39 * 0.005

    def paper(H, hh):  # eq. (6) with the paper's constants and apex H, minus the data's line (h_m - h)/sqrt 3
        return (H - hh) / math.sqrt(3) * (1 - c * (hh + H)) + np.log(H / hh) / 0.35 - (h_m - hh) / math.sqrt(3)

    np.testing.assert_allclose(delta, paper(apex, h))
    dev = run.deviation.loc[run.deviation["n_samples"] >= 3]
    top, vertical = dev["h"].max(), 300.9  # the data's top bin; eq. (5) turns vertical at h = 301 for eta = 0.005
    assert top <= apex <= vertical

    def sse(H):
        return float(np.sum((paper(H, dev["h"].to_numpy()) - dev["mean"].to_numpy()) ** 2))

    assert all(sse(apex) <= sse(H) for H in (apex - 2, apex + 2) if top <= H <= vertical)  # least squares within the bounds
    lin = next(v for k, v in curves["density"].items() if "c′ η h" in k)
    assert lin[0].max() <= 100 and np.allclose(lin[1], 0.39 * 0.005 * lin[0])
    figs = preset_figures(run)
    assert len(figs) == 2 and all(f.startswith("<figure>") for f in figs)
    html = render_report([run])
    assert html_escape("Preset fig4-eta0.005: δ(h) = x − (h_m − h)/√3, mean over samples") in html
    assert html_escape("Preset fig4-eta0.005: blocked surface density ρ0(h)") in html


def test_run_without_preset_has_no_preset_figures_and_a_changed_preset_is_refused(tmp_path):
    import dataclasses

    import pytest

    from pileimg.errors import InputError
    from pileimg.report import preset_figures
    from sim.presets import get_preset

    out = tmp_path / "plain"
    simulate_to_dir(SimParams(L=48, particles=700, eta=0.02), out, samples=2, seed=11, n_jobs=1)
    assert preset_figures(load_run_dir(out)) == []
    changed = dataclasses.replace(get_preset("fig3").params, particles=100)
    with pytest.raises(InputError, match="differs from the preset in particles"):
        simulate_to_dir(changed, tmp_path / "bad", samples=1, seed=1, n_jobs=1, preset="fig3")
