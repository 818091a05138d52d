"""δ(h) = x(h) − (h_m − h)/γ binned: against a plain-loop reference and invariants."""

from __future__ import annotations

import doctest
import logging

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.average import bin_edges, deviation, deviation_from_fit, deviation_profile
from pileimg.errors import InputError
from pileimg.fit import fit_profiles
from pileimg.models import DryTail
from pileimg.profiles import ProfileTable, make_profile_table


def _reference(h, x, gamma, h_m, edges):
    """Plain loop over bins (the reference twin)."""
    d = x - (h_m - h) / gamma
    rows = []
    for i in range(len(edges) - 1):
        last = i == len(edges) - 2
        m = (h >= edges[i]) & ((h <= edges[i + 1]) if last else (h < edges[i + 1]))
        if m.sum():
            rows.append((0.5 * (edges[i] + edges[i + 1]), d[m].mean(),
                         d[m].std(ddof=1) if m.sum() > 1 else np.nan, int(m.sum())))
    return np.array(rows, dtype=float)


def test_matches_plain_loop_on_the_dry_tail():
    rng = np.random.default_rng(0)
    tail = DryTail(0.98, 0.15, 8.0)
    h = rng.uniform(0.01, 8.0, 5000)
    x = tail.x_of_h(h) + rng.normal(0, 0.01, h.size)
    out = deviation_profile(h, x, gamma=0.98, h_m=8.0, bin_width=0.25)
    ref = _reference(h, x, 0.98, 8.0, bin_edges(h, 0.25))
    np.testing.assert_allclose(out[["h", "mean", "std", "count"]].to_numpy(), ref, rtol=1e-12, atol=1e-12)
    # the mean follows l_e ln(h_m / h) (the paper's Fig. 1c)
    mid = out["h"].to_numpy()
    expect = np.array([np.mean(0.15 * np.log(8.0 / h[(h >= c - 0.125) & (h < c + 0.125)])) for c in mid])
    np.testing.assert_allclose(out["mean"], expect, atol=2e-3)
    assert list(out.columns) == ["h", "mean", "std", "count"]
    assert out["count"].dtype == np.int64


def test_straight_profile_has_zero_deviation_and_per_point_h_m():
    h = np.tile(np.linspace(0.5, 5.0, 10), 2)
    hm = np.repeat([6.0, 7.0], 10)
    x = (hm - h) / 1.2
    out = deviation_profile(h, x, gamma=1.2, h_m=hm, edges=[0.0, 2.5, 5.0])
    np.testing.assert_allclose(out["mean"], 0.0, atol=1e-12)
    np.testing.assert_allclose(out["std"], 0.0, atol=1e-12)
    assert out["count"].tolist() == [8, 12]  # 0.5, 1.0, 1.5, 2.0 per profile below 2.5


def test_empty_bins_and_single_points():
    out = deviation_profile([0.1, 2.9], [1.0, 1.0], gamma=1.0, h_m=3.0, bin_width=1.0, keep_empty=True)
    assert out["count"].tolist() == [1, 0, 1]
    assert np.isnan(out["std"]).all() and np.isnan(out["mean"].iloc[1])
    assert len(deviation_profile([0.1, 2.9], [1.0, 1.0], gamma=1.0, h_m=3.0, bin_width=1.0)) == 2


@pytest.mark.parametrize(
    "kw, msg",
    [
        ({"gamma": 0.0, "h_m": 1.0, "bin_width": 0.1}, "gamma"),
        ({"gamma": 1.0, "h_m": 1.0}, "exactly one"),
        ({"gamma": 1.0, "h_m": 1.0, "bin_width": 0.1, "edges": [0, 1]}, "exactly one"),
        ({"gamma": 1.0, "h_m": 1.0, "edges": [1, 0]}, "increasing"),
        ({"gamma": 1.0, "h_m": [1.0, 2.0, 3.0], "bin_width": 0.1}, "h_m"),
        ({"gamma": 1.0, "h_m": 1.0, "bin_width": -1}, "bin_width"),
    ],
)
def test_bad_input(kw, msg):
    with pytest.raises(InputError, match=msg):
        deviation_profile([0.1, 0.2], [1.0, 2.0], **kw)


@settings(max_examples=25, deadline=None)
@given(
    n=st.integers(2, 200),
    shift=st.floats(-10, 10),
    gamma=st.floats(0.2, 3.0),
    seed=st.integers(0, 2**16),
)
def test_invariants(n, shift, gamma, seed):
    rng = np.random.default_rng(seed)
    h = rng.uniform(0.0, 5.0, n)
    x = rng.uniform(0.0, 10.0, n)
    edges = np.linspace(0.0, 5.0, 11)
    a = deviation_profile(h, x, gamma=gamma, h_m=5.0, edges=edges)
    b = deviation_profile(h, x + shift, gamma=gamma, h_m=5.0, edges=edges)
    assert a["count"].sum() == n  # every point lands in one bin
    np.testing.assert_allclose(b["mean"], a["mean"] + shift, atol=1e-9)  # shift equivariance
    np.testing.assert_allclose(b["std"], a["std"], atol=1e-9, equal_nan=True)
    # permutation invariance
    p = rng.permutation(n)
    c = deviation_profile(h[p], x[p], gamma=gamma, h_m=5.0, edges=edges)
    np.testing.assert_allclose(c["mean"], a["mean"], atol=1e-9)
    np.testing.assert_allclose(deviation(h, x, gamma=gamma, h_m=5.0), x - (5.0 - h) / gamma)


# --- deviation_from_fit: γ and each profile's h_m from a joint fit ----------------------------

def _two_tails(times=(0.0, 123456.5), h_ms=(8.0, 9.0), n=60, side="right"):
    h = np.geomspace(0.05, 7.0, n)
    x = np.concatenate([DryTail(0.98, 0.15, hm).x_of_h(h) for hm in h_ms])
    return make_profile_table(np.tile(h, len(h_ms)), x, time=np.repeat(np.asarray(times, float), n), side=side,
                              units="cm")


def test_deviation_from_fit_keeps_a_profile_whose_time_g_format_rounds():
    # f"{123456.5:g}" == "123456": a label built that way finds no h_m, and the profile's points vanished
    table = _two_tails()
    fit = fit_profiles(table, model="dry")
    assert f"{123456.5:g}" == "123456" and "0/123456.5/right" in fit.h_m
    out = deviation_from_fit(table, fit, bin_width=0.5)
    assert out["count"].sum() == len(table.data) == 120
    # the reference: each profile's own h_m from the fit, by hand
    hm = np.repeat([fit.h_m["0/0/right"], fit.h_m["0/123456.5/right"]], 60)
    ref = deviation_profile(table.data["h"], table.data["x"], gamma=fit.params["gamma"].value, h_m=hm, bin_width=0.5)
    pd.testing.assert_frame_equal(out, ref)
    # exact dry tails: δ = l_e ln(h_m / h) point by point, the h_m recovered
    np.testing.assert_allclose(sorted(fit.h_m.values()), [8.0, 9.0], rtol=1e-9)


def test_deviation_from_fit_by_side_and_in_grain_units():
    table = ProfileTable(pd.concat([_two_tails(side="left").data, _two_tails(h_ms=(7.5, 8.5)).data],
                                   ignore_index=True), {"units": {"h": "cm", "x": "cm", "time": "frame"}})
    fit = fit_profiles(table, model="dry")
    by_side = deviation_from_fit(table, fit, bin_width=0.5, by="side")
    assert list(by_side.columns) == ["side", "h", "mean", "std", "count"]
    assert by_side.groupby("side")["count"].sum().to_dict() == {"left": 120, "right": 120}
    right = deviation_from_fit(ProfileTable(table.data[table.data["side"] == "right"], table.meta), fit, bin_width=0.5)
    pd.testing.assert_frame_equal(by_side[by_side["side"] == "right"].drop(columns="side").reset_index(drop=True), right)
    grains = deviation_from_fit(table, fit, bin_width=2.5, scale=0.2)
    cm = deviation_from_fit(table, fit, bin_width=0.5)
    np.testing.assert_allclose(grains["h"], cm["h"] / 0.2, rtol=1e-12)
    np.testing.assert_allclose(grains["mean"], cm["mean"] / 0.2, rtol=1e-9, atol=1e-12)
    assert grains["count"].tolist() == cm["count"].tolist()


def test_deviation_from_fit_says_which_profiles_it_leaves_out(caplog):
    table = _two_tails()
    fit = fit_profiles(table.select(time=0.0), model="dry")  # knows one of the two profiles
    with caplog.at_level(logging.WARNING, logger="pileimg.average"):
        out = deviation_from_fit(table, fit, bin_width=0.5)
    assert out["count"].sum() == 60
    assert "1 of 2 profile(s) (60 point(s)) left out" in caplog.text
    other = fit_profiles(table.select(time=123456.5), model="dry")
    with pytest.raises(InputError, match="none of the 1 profile"):
        deviation_from_fit(table.select(time=0.0), other, bin_width=0.5)
    with pytest.raises(InputError, match="scale"):
        deviation_from_fit(table, fit, bin_width=0.5, scale=0.0)
    with pytest.raises(InputError, match="by must be"):
        deviation_from_fit(table, fit, bin_width=0.5, by="h")


def test_average_examples_run():
    import pileimg.average

    res = doctest.testmod(pileimg.average, optionflags=doctest.ELLIPSIS)
    assert res.attempted > 0 and res.failed == 0


def test_analyze_deviation_csv_keeps_the_profile_at_time_123456_5(tmp_path, monkeypatch):
    """End to end: the second field of frame 123456 (time 123456.5) is averaged into deviation.csv."""
    from pileimg.io.frames import write_frames
    from pileimg.io.tables import read_profiles, read_table
    from pileimg.runs.analyze import run_analyze
    from pileimg.scene import scene_from_mapping
    from pileimg.synthetic import HeapScene, render_sequence

    hs = HeapScene(width=480, height=300, h_m_cm=5.0, base_y_px=270.0, noise_sigma=2.0, blur_sigma_px=1.0)
    write_frames([img for img, _ in render_sequence(hs, [0.0, 1.0, 2.0], seed=0)], tmp_path / "seq", "f_{index:03d}.png")
    scene = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter", "base_y_px": 270.0}},
                               base_dir=tmp_path)
    # frame 2 becomes the second field of frame 123456 of a long interlaced video
    monkeypatch.setattr("pileimg.extraction.field_time", lambda index, field, order="tff": 123456.5 if index == 2 else float(index))
    run_analyze(tmp_path / "seq", scene, tmp_path / "out", model="dry")
    prof = read_profiles(tmp_path / "out" / "profiles.csv").data
    assert 123456.5 in set(prof["time"]) and (prof["time"] == 123456.5).sum() > 50
    dev, _ = read_table(tmp_path / "out" / "deviation.csv")
    assert dev["count"].sum() == len(prof)
