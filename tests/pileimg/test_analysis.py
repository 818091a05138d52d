"""analyze: one sample's profiles to the fit, the deviation profile and the alignment diagnostic, in memory."""

from __future__ import annotations

import dataclasses
import doctest

import numpy as np
import pandas as pd
import pytest

import pileimg.analysis
import pileimg.calibration
import pileimg.extraction
from pileimg.analysis import Analysis, analysis_systematics, analyze, edge_method_spread
from pileimg.calibration import calibrate
from pileimg.errors import InputError
from pileimg.extraction import extract_profiles
from pileimg.models import DryTail
from pileimg.profiles import ProfileTable, make_profile_table

from ._heaps import frames, heap, scene

SHIFTS_PX = np.array([0.0, 1.3, 2.7, 4.1, 6.6])


def _table(results, sample="s") -> tuple[ProfileTable, pd.DataFrame]:
    results = list(results)
    rows = [pd.DataFrame({"sample": sample, "time": r.time, "side": side, "h": h, "x": x})
            for r in results if r.ok for side, (h, x) in r.profiles.items()]
    apex = pd.DataFrame([{"time": r.time, "apex_u_cm": r.apex_u_cm} for r in results if r.ok])
    return ProfileTable(pd.concat(rows, ignore_index=True), {"units": {"h": "cm", "x": "cm", "time": "frame"}}), apex


@pytest.fixture(scope="module")
def grown() -> tuple[ProfileTable, pd.DataFrame]:
    imgs, _ = frames(heap(noise_sigma=3.0), SHIFTS_PX)
    sc = scene(scene={"base_y_px": 360.0, "sides": ["left", "right"]})
    return _table(extract_profiles(imgs, sc, calibrate(imgs, sc)))


def test_shifts_recovered_within_a_tenth_of_a_pixel(grown):
    table, apex = grown
    res = analyze(table, apex=apex, grain_size=0.05)
    al = res.alignment
    assert list(al.columns) == ["frame", "sample", "time", "side", "shift_cm", "residual_rms_cm", "n_points"]
    for side in ("left", "right"):
        a = al[al["side"] == side].sort_values("time")
        err_px = a["shift_cm"].to_numpy() * 40.0 - SHIFTS_PX
        assert np.abs(err_px).max() <= 0.1, (side, err_px)
    assert list(res.deviation.columns) == ["side", "h", "mean", "std", "count"]
    assert len(res.aligned.data) == len(table.data)
    ran = {s.name for s in res.stages if s.ran}
    assert {"common-axis", "align:left", "align:right", "fit", "average"} <= ran


def test_the_fit_is_the_alignment(grown):
    # one h_m per profile superposes the profiles by shifts: the fit's shifts agree with the diagnostic's
    table, apex = grown
    res = analyze(table, model="dry", grain_size=0.05)
    fs = res.fit_shifts()
    for side in ("left", "right"):
        got = fs[fs["side"] == side]["shift"].to_numpy() * 40.0
        np.testing.assert_allclose(got, SHIFTS_PX, atol=0.15)
        diag = res.alignment[res.alignment["side"] == side].sort_values("time")["shift_cm"].to_numpy() * 40.0
        np.testing.assert_allclose(got, diag, atol=0.1)
    # shifting the profiles first changes nothing of the fitted shape: the fit's offsets absorb any shift
    shifted = table.data.copy()
    m = res.alignment.set_index(["time", "side"])["shift_cm"]
    shifted["x"] -= [m[(t, s)] for t, s in zip(shifted["time"], shifted["side"])]
    res2 = analyze(ProfileTable(shifted, table.meta), model="dry", grain_size=0.05)
    assert res2.fit.params["gamma"].value == pytest.approx(res.fit.params["gamma"].value, rel=1e-6)
    assert res2.fit.params["l_e"].value == pytest.approx(res.fit.params["l_e"].value, rel=1e-4)
    np.testing.assert_allclose(res2.fit_shifts()["shift"] * 40.0, (fs["shift"] - fs["shift"]) * 40.0, atol=0.1)


def test_analysis_is_frozen_with_the_verdict_and_budget(grown):
    table, _ = grown
    sc = scene(scene={"base_y_px": 360.0})
    res = analyze(table, grain_size=0.05, systematics=analysis_systematics(sc, {"source": "scene"}))
    assert isinstance(res, Analysis) and set(res.fits) == {"dry", "wet"}
    assert res.selection is res.fit.selection and res.selection["chosen"] in ("dry", "wet")
    assert res.budget["statistical"]["method"]
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.fit = res.fits["wet"]  # type: ignore[misc]
    wet = analyze(table, model="wet", grain_size=0.05)
    assert set(wet.fits) == {"wet"} and wet.fit.model == "wet"


def test_a_single_frame_is_not_aligned():
    h = np.linspace(0.05, 2.9, 120)
    table = make_profile_table(h, DryTail(0.98, 0.15, 3.0).x_of_h(h))
    res = analyze(table, model="dry")
    assert {s.name: s.ran for s in res.stages}["align:right"] is False
    assert res.alignment["shift_cm"].tolist() == [0.0]


def test_bad_input():
    empty = make_profile_table(np.array([]), np.array([]))
    with pytest.raises(InputError, match="no profile points"):
        analyze(empty)
    h = np.linspace(0.05, 2.9, 50)
    with pytest.raises(InputError, match="model"):
        analyze(make_profile_table(h, DryTail(0.98, 0.15, 3.0).x_of_h(h)), model="best")


def test_edge_method_spread_is_the_median_distance_from_the_reference():
    h = np.linspace(0.05, 2.9, 150)
    rng = np.random.default_rng(3)

    def table(l_e: float) -> ProfileTable:
        x = DryTail(0.98, l_e, 3.0).x_of_h(h) + rng.normal(0, 1e-4, h.size)
        return make_profile_table(h, x)

    same, _ = edge_method_spread({"linear": table(0.15), "erf": table(0.15)}, reference="linear", hmin=0.05)
    assert same["dry"]["l_e"] < 2e-4
    apart, named = edge_method_spread({"linear": table(0.15), "erf": table(0.16), "mass": table(0.18)},
                                      reference="linear", hmin=0.05)
    assert apart["dry"]["l_e"] == pytest.approx(0.02, abs=2e-3)  # median of 0.01 and 0.03
    assert named == "linear is replaced by erf, mass"


@pytest.mark.parametrize("module", [pileimg.calibration, pileimg.extraction, pileimg.analysis])
def test_docstring_examples_run(module):
    failed, tried = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
    assert tried > 0 and failed == 0
