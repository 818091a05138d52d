"""Experiment against simulation in grain units, on exact synthetic profiles (the computation, no files)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pileimg.align import align_profiles
from pileimg.compare import compare_tables, normalised_deviation
from pileimg.models import DryTail, WetTail
from pileimg.profiles import ProfileTable, make_profile_table
from sim.measure import shift_collapse


def _profiles(tail, h_top, *, units, n=80, shifts=(0.0, 0.7)):  # shift: x outward (cm or lattice)
    h_all, x_all, t_all, s_all = [], [], [], []
    for t, shift in enumerate(shifts):
        h = np.geomspace(h_top * 1e-3, h_top * 0.98, n)
        for side in ("left", "right"):
            h_all.append(h)
            x_all.append(tail.x_of_h(h) + shift)
            t_all.append(np.full(n, float(t)))
            s_all.append(np.full(n, side))
    return make_profile_table(np.concatenate(h_all), np.concatenate(x_all), time=np.concatenate(t_all),
                              side=np.concatenate(s_all), units=units)


EXP = DryTail(gamma=0.98, l_e=0.15, h_m=8.0)           # lead spheres, cm; l = 0.2 cm
SIM = WetTail(gamma=math.sqrt(3), l_e=3.0, h_m=150.0, c=2e-4)  # lattice units, l = 1


def test_grain_units_recover_truth_on_exact_data():
    cmp = compare_tables(_profiles(EXP, 8.0, units="cm"), _profiles(SIM, 150.0, units="lattice"),
                         exp_grain_size=0.2, sim_eta=0.002)
    t = cmp.table.set_index(["model", "quantity"])
    assert t.loc[("dry", "gamma"), "experiment"] == pytest.approx(0.98, rel=1e-6)
    assert t.loc[("dry", "l_e_over_l"), "experiment"] == pytest.approx(0.75, rel=1e-6)
    assert t.loc[("dry", "r"), "experiment"] == pytest.approx(0.2 / 0.15, rel=1e-6)
    assert t.loc[("wet", "gamma"), "simulation"] == pytest.approx(math.sqrt(3), rel=1e-6)
    assert t.loc[("wet", "l_e_over_l"), "simulation"] == pytest.approx(3.0, rel=1e-6)
    assert t.loc[("wet", "c_times_l"), "simulation"] == pytest.approx(2e-4, rel=1e-5)
    c_prime = 2 * 2e-4 / (math.sqrt(3) * 0.002)
    assert t.loc[("wet", "c_prime"), "simulation"] == pytest.approx(c_prime, rel=1e-5)
    # the wet model cannot beat the dry one by much on exactly dry data, and vice versa
    assert t.loc[("wet", "aic"), "simulation"] < t.loc[("dry", "aic"), "simulation"]
    dev = cmp.deviation
    assert set(dev["label"]) == {"experiment", "simulation"}


def test_normalised_deviation_is_in_grain_units():
    table = _profiles(EXP, 8.0, units="cm", n=400, shifts=(0.0,))
    fit = compare_tables(table, table, exp_grain_size=0.2, sim_grain_size=0.2, models=("dry",)).fits["experiment_dry"]
    cm = normalised_deviation(table, fit, grain_size=1.0, n_bins=40)
    grains = normalised_deviation(table, fit, grain_size=0.2, n_bins=40)
    np.testing.assert_allclose(grains["h"], cm["h"] / 0.2, rtol=1e-12)
    np.testing.assert_allclose(grains["mean"], cm["mean"] / 0.2, rtol=1e-12, atol=1e-12)
    # δ/l = (l_e/l) ln(h_m/h). A bin holds points unevenly (geometric h), so its mean differs from the
    # centre value by up to (l_e/l) Δln(h)/2 ≈ 0.75 * 0.026 / 2 ≈ 0.01 in the upper bins.
    upper = grains[grains["h"] > 10.0]
    np.testing.assert_allclose(upper["mean"], 0.75 * np.log((8.0 / 0.2) / upper["h"]), rtol=0.0, atol=0.01)


def test_bootstrap_intervals_account_for_correlated_profiles():
    # Each profile carries its own smooth error (correlated along h): the fitter's covariance,
    # which assumes independent residuals, is too narrow; resampling whole profiles is not.
    rng = np.random.default_rng(11)
    h = np.geomspace(0.05, 7.5, 200)
    hs, xs, ts = [], [], []
    for t in range(12):
        hs.append(h)
        xs.append(EXP.x_of_h(h) + rng.normal(0, 0.02) * np.log(8.0 / h) + rng.normal(0, 0.002, h.size))
        ts.append(np.full(h.size, float(t)))
    table = make_profile_table(np.concatenate(hs), np.concatenate(xs), time=np.concatenate(ts), units="cm")
    boot = compare_tables(table, table, exp_grain_size=0.2, models=("dry",), bootstrap=300, seed=5).table
    plain = compare_tables(table, table, exp_grain_size=0.2, models=("dry",), bootstrap=0).table
    row = lambda t: t[(t["quantity"] == "l_e_over_l")].iloc[0]  # noqa: E731
    width = lambda r: r["experiment_ci95_high"] - r["experiment_ci95_low"]  # noqa: E731
    assert row(boot)["ci95_from"].startswith("bootstrap over profiles")
    assert row(plain)["ci95_from"] == "fitter covariance"
    assert width(row(boot)) > 3 * width(row(plain))
    assert row(boot)["experiment_ci95_low"] < 0.75 < row(boot)["experiment_ci95_high"]


def test_auto_gives_verdicts_budgets_and_total_intervals():
    rng = np.random.default_rng(3)
    exp = _profiles(EXP, 8.0, units="cm", n=300)
    exp.data["x"] += rng.normal(0, 0.003, len(exp.data))
    sim = _profiles(SIM, 150.0, units="lattice", n=300)
    sim.data["x"] += rng.normal(0, 0.2, len(sim.data))
    cmp = compare_tables(exp, sim, exp_grain_size=0.2, models=("auto",))
    t = cmp.table.set_index(["model", "quantity"])
    assert t.loc[("auto", "verdict"), "experiment"] == "dry"
    assert t.loc[("auto", "verdict"), "simulation"] == "wet"
    assert (t["ci95_from"].dropna() != "fitter covariance").all()
    assert {"statistical", "base line", "h-window (hmin)"} <= set(cmp.budget["component"])
    lo, hi = t.loc[("dry", "l_e_over_l"), ["experiment_ci95_low", "experiment_ci95_high"]]
    assert lo <= 0.15 / 0.2 <= hi


def test_the_experiment_loses_its_stray_edges_as_in_analyze_the_simulation_keeps_its_points():
    exp = _profiles(EXP, 8.0, units="cm", n=200)
    rng = np.random.default_rng(2)
    exp.data["x"] += rng.normal(0, 0.003, len(exp.data))
    stray = exp.data.copy()
    stray.loc[[17, 333], "x"] += 1.5  # two stray edges, 500 sigma off
    sim = _profiles(SIM, 150.0, units="lattice", n=200)
    cmp = compare_tables(ProfileTable(stray, exp.meta), sim, exp_grain_size=0.2, models=("dry",), bootstrap=0)
    stages = {s: (ran, why) for s, ran, why in cmp.stages}
    assert stages["outliers:experiment"][0] and stages["outliers:experiment"][1].startswith("2 point(s)")
    assert not stages["outliers:simulation"][0]
    assert cmp.fits["experiment_dry"].n_points == len(stray) - 2
    assert cmp.fits["simulation_dry"].n_points == len(sim.data)
    clean = compare_tables(exp, sim, exp_grain_size=0.2, models=("dry",), bootstrap=0)
    assert cmp.fits["experiment_dry"].params["l_e"].value == pytest.approx(clean.fits["experiment_dry"].params["l_e"].value,
                                                                          rel=1e-3)
    assert int(cmp.deviation.query("label == 'experiment'")["count"].sum()) == len(stray) - 2


def test_the_two_shift_algorithms_agree_on_profiles_sharing_one_height_grid():
    # lattice rows: every profile on the same exact heights; x = X(h) + d_t, X a quadratic
    # (so that align's common curve is exact); shift_collapse's reference is the last time
    h = (np.arange(1, 121) + 0.0) * math.sqrt(3) / 2
    d = np.array([0.0, 1.25, 2.5, 4.0])
    X = (130.0 - h) / math.sqrt(3) + 2e-4 * (h - 60.0) ** 2
    table = make_profile_table(np.tile(h, d.size), np.concatenate([X + dk for dk in d]),
                               time=np.repeat(np.arange(d.size, dtype=float), h.size), units="lattice")
    collapse = shift_collapse(table)
    al = align_profiles([(h, X + dk) for dk in d], h_range=(float(h[0]), float(h[-1])), reference=d.size - 1)
    np.testing.assert_allclose(collapse["shift"], al.shift[:-1], atol=1e-9)
    np.testing.assert_allclose(collapse["shift"], d[:-1] - d[-1], atol=1e-9)
    np.testing.assert_allclose(collapse["rms_residual"], 0.0, atol=1e-9)
