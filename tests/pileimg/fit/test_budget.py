"""Error budget, dry/wet verdict and rounding (pileimg.fit.budget / select / rounding).

The profiles are built from the model with noise that is correlated along h and shared by the
frames of one heap (AR(1) in h, as grain texture and blur make it), plus a foot bias: the case
where the covariance interval is far too narrow.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from pileimg.fit import FitResult, fit_profiles
from pileimg.analysis import analyze
from pileimg.errors import InputError
from pileimg.fit.budget import BUDGET_MAX_FRAMES, fit_with_budget, thin_frames
from pileimg.fit.outliers import drop_outliers
from pileimg.fit.terms import excess_change
from pileimg.fit.uncertainty import Systematics
from pileimg.fit.rounding import format_measurement, round_to_uncertainty
from pileimg.fit.select import Z_CRIT, select_model
from pileimg.models import WetTail
from pileimg.profiles import ProfileTable, make_profile_table

GAMMA, L_E, H_M = 0.98, 0.15, 8.0


def _ar1(rng, n, corr, sigma):
    out = np.empty(n)
    e = rng.normal(0, sigma)
    for i in range(n):
        e = corr * e + math.sqrt(1 - corr**2) * rng.normal(0, sigma)
        out[i] = e
    return out


def _heap_table(rng, *, c=0.0, frames=4, heaps=1, corr=0.9, sigma=0.004, foot_bias=0.0, own_sides=False,
                side_slope=0.0, apex_bias=0.0) -> ProfileTable:
    """Profiles (cm) of `heaps` heaps, `frames` frames each, both sides; noise AR(1) along h, shared by frames
    (and by the two sides unless `own_sides`); `side_slope` tilts the right side's x by slope * h;
    `apex_bias` moves x inwards near each profile's top (a tip rounded by blur)."""
    h = np.arange(0.15, H_M, 0.025)
    parts = []
    for k in range(heaps):
        noise = {"left": _ar1(rng, h.size, corr, sigma)}
        noise["right"] = _ar1(rng, h.size, corr, sigma) if own_sides else noise["left"]
        for t in range(frames):
            s = 0.03 * t
            m = WetTail(GAMMA, L_E, H_M + s * GAMMA, c)
            for side in ("left", "right"):
                hh = h[h < m.h_m * 0.999]
                x = m.x_of_h(hh) + noise[side][: hh.size] + rng.normal(0, sigma / 4, hh.size)
                x += foot_bias * np.exp(-hh / 0.1)
                x -= apex_bias * np.exp(-(hh.max() - hh) / 0.2)
                if side == "right":
                    x += side_slope * hh
                parts.append(pd.DataFrame({"sample": f"heap{k}", "time": float(t), "side": side, "h": hh, "x": x}))
    df = pd.concat(parts, ignore_index=True)
    return make_profile_table(df["h"].to_numpy(), df["x"].to_numpy(), sample=df["sample"].to_numpy(),
                              time=df["time"].to_numpy(), side=df["side"].to_numpy(), units="cm")


def _covered(p, truth):
    return p.ci95[0] <= truth <= p.ci95[1]


def test_budget_covers_where_the_covariance_does_not():
    rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(11).spawn(30)]
    hits_b = {"gamma": 0, "l_e": 0}
    hits_c = {"gamma": 0, "l_e": 0}
    for rng in rngs:
        t = _heap_table(rng, foot_bias=0.002)
        b = fit_with_budget(t, model="dry", grain_size=0.05, systematics=Systematics(hmin_alternatives=(0.3, 0.45)))
        c = fit_profiles(t, model="dry", grain_size=0.05)
        for k, tv in (("gamma", GAMMA), ("l_e", L_E)):
            hits_b[k] += _covered(b.params[k], tv)
            hits_c[k] += _covered(c.params[k], tv)
    assert all(v >= 26 for v in hits_b.values()), hits_b  # >= 87 % of 30
    assert all(v <= 20 for v in hits_c.values()), hits_c  # the covariance interval is too narrow here
    # and the interval stays useful
    assert b.params["gamma"].stderr / GAMMA < 0.0075 and b.params["l_e"].stderr / L_E < 0.075


@pytest.mark.parametrize(("d", "var_d", "expect"), [
    (5.0, 4.0, 21.0**0.5),  # 2.5 chance sigmas: counts, less the chance variance
    (5.0, 9.0, 0.0),  # 1.7 sigmas: the check is passed
    (4.0, 4.0, 0.0),  # exactly 2 sigmas: passed
    (1.0, 4.0, 0.0), (2.0, -1.0, 2.0), (-3.0, 0.0, 3.0)])
def test_excess_change(d, var_d, expect):
    assert excess_change(d, var_d) == pytest.approx(expect)


def _component(p, name):
    c = p.budget.component(name)
    return c.stderr, p.budget.statistical.stderr, c.note


def _raw(note, name):
    return float(note.split(f"{name} ")[1].split(",")[0].rstrip(")"))


def _term_ratios(seed, name, param, top_cuts=None, **table_kw):
    """(term / statistical, raw change / statistical) of one budget term over 8 synthetic heaps."""
    rows = []
    for rng in [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(8)]:
        b = fit_with_budget(_heap_table(rng, **table_kw), model="dry", grain_size=0.05,
                            systematics=Systematics(hmin_alternatives=(0.3, 0.45), top_cuts=top_cuts))
        term, st, note = _component(b.params[param], name)
        rows.append((term / st, _raw(note, param) / st))
    return np.array(rows)


def _assert_noise_dropped_signal_kept(noise, signal):
    # without a systematic the raw change is noise (at least half the statistical part) and is not counted again
    assert np.median(noise[:, 1]) > 0.5 and np.median(noise[:, 0]) < 0.3, noise
    # a real systematic is kept whole
    assert np.all(signal[:, 0] >= 0.9 * signal[:, 1]) and np.all(signal[:, 0] > 1.0), signal


def test_h_window_term_counts_a_foot_bias_not_the_noise_of_the_dropped_points():
    _assert_noise_dropped_signal_kept(_term_ratios(5, "h-window (hmin)", "l_e", foot_bias=0.0),
                                      _term_ratios(5, "h-window (hmin)", "l_e", foot_bias=0.2))


def _base_offset_budgets(monkeypatch, *, foot_bias=0.0):
    """Budgets of 8 heaps whose heights are measured from a base 0.02 cm off (one base sigma):
    the checks as they are, and with the base line's part of their change not set aside."""
    import pileimg.fit.terms as terms

    out = []
    for rng in [np.random.default_rng(s) for s in np.random.SeedSequence(17).spawn(8)]:
        t = _heap_table(rng, sigma=0.0005, foot_bias=foot_bias)
        df = t.data.copy()
        df["h"] -= 0.02
        t = ProfileTable(df, t.meta)
        kw = dict(model="dry", grain_size=0.05, hmin=0.3,
                  systematics=Systematics(base_sigma=0.02, hmin_alternatives=(0.45,)))
        now = fit_with_budget(t, **kw)
        with monkeypatch.context() as m:
            m.setattr(terms, "_base_part_of_change", lambda *a: {})
            twice = fit_with_budget(t, **kw)
        out.append((now, twice))
    return out


def test_a_check_does_not_count_again_the_base_offset_that_the_base_line_term_counts(monkeypatch):
    for now, twice in _base_offset_budgets(monkeypatch):
        p = now.params["l_e"]
        base, st, _ = _component(p, "base line")
        # the offset is the error, and the base-line term measures it
        assert 0.8 < abs(p.value - L_E) / base < 1.25, (p.value - L_E, base)
        # the foot feels the offset most; that part of the foot check's change is the base line's
        assert _component(p, "h-window (hmin)")[0] == 0.0
        assert _component(twice.params["l_e"], "h-window (hmin)")[0] > 0.2 * st


def test_a_foot_bias_is_still_counted_beside_a_base_offset(monkeypatch):
    for now, twice in _base_offset_budgets(monkeypatch, foot_bias=2.0):
        term, _, note = _component(now.params["l_e"], "h-window (hmin)")
        assert term >= 0.9 * _raw(note, "l_e") and term > 0.5 * _component(twice.params["l_e"], "h-window (hmin)")[0]


def test_top_window_term_keeps_an_apex_bias_whole():
    signal = _term_ratios(7, "h-window (top)", "gamma", apex_bias=0.05, corr=0.5, own_sides=True, top_cuts=(1.0, 2.0))
    assert np.all(signal[:, 0] >= 0.9 * signal[:, 1]) and np.all(signal[:, 0] > 1.0), signal


def _change_scatter_ratio(seed, n, rows_of, coef="B", **table_kw):
    """sqrt(mean estimated var) / real sd of the change of one coefficient (B = -1/gamma) when the rows
    ``rows_of(df)`` are kept, over ``n`` heaps of pure noise."""
    from pileimg.fit.terms import change_cov

    d, est = [], []
    for rng in [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(n)]:
        t = _heap_table(rng, **table_kw)
        rows = rows_of(t.data)
        full = fit_profiles(t, model="dry", grain_size=0.05)
        sub = fit_profiles(ProfileTable(t.data[rows].reset_index(drop=True), t.meta), model="dry", grain_size=0.05)
        names = [n for n in full.coef["shared_names"] if n != "h0"]
        j = names.index(coef)
        d.append(sub.coef[coef] - full.coef[coef])
        est.append(change_cov(full, [rows], [1.0])[j, j])
    return math.sqrt(np.mean(est)) / float(np.std(d))


def test_chance_scatter_of_the_top_window_change_matches_its_real_scatter():
    def below_top(df):
        top = df.groupby(["sample", "time", "side"], sort=False)["h"].transform("max").to_numpy()
        return df["h"].to_numpy() < top - 1.0

    ratio = _change_scatter_ratio(7, 24, below_top, corr=0.5, own_sides=True)
    assert 0.7 < ratio < 1.4, ratio


def test_left_right_term_counts_a_tilt_not_the_noise_of_the_halves():
    # independent noise on the two sides (as on a real heap), weakly correlated along h
    kw = {"corr": 0.5, "own_sides": True}
    _assert_noise_dropped_signal_kept(_term_ratios(6, "left/right", "gamma", side_slope=0.0, **kw),
                                      _term_ratios(6, "left/right", "gamma", side_slope=0.004, **kw))


def test_budget_components_json_round_trip_and_report():
    t = _heap_table(np.random.default_rng(3))
    res = fit_with_budget(t, model="dry", grain_size=0.05,
                          systematics=Systematics(base_sigma=0.0125, base_note="0.5 px", scale_rel=0.01))
    p = res.params["l_e"]
    names = list(p.budget.names)
    assert names == ["statistical", "base line", "px/cm calibration", "h-window (hmin)", "h-window (top)", "left/right",
                     "edge method"]
    comp = {c.name: c.stderr for c in p.budget.components}
    assert comp["px/cm calibration"] == pytest.approx(0.01 * p.value)
    assert res.params["gamma"].budget.component("px/cm calibration").stderr == 0.0  # a scale error leaves gamma alone
    assert p.stderr == pytest.approx(math.sqrt(sum(v**2 for v in comp.values())))
    q = p.budget.quantile
    assert p.ci95 == pytest.approx((p.value - q * p.stderr, p.value + q * p.stderr))
    back = FitResult.from_json(res.to_json())
    assert back.params["l_e"] == p and back.params["l_e"].budget == p.budget
    text = res.report()
    assert "[[Error budget]]" in text and "effective n" in text
    v, e = round_to_uncertainty(p.value, p.stderr)
    assert f"l_e = {v} +/- {e}" in " ".join(text.split())


def test_statistical_part_resamples_heaps_when_there_are_enough():
    t = _heap_table(np.random.default_rng(4), heaps=6, frames=1)
    res = fit_with_budget(t, model="dry", grain_size=0.05)
    assert res.info["budget"]["statistical"]["method"] == "jackknife over heaps"
    one = fit_with_budget(_heap_table(np.random.default_rng(4), heaps=1), model="dry", grain_size=0.05)
    assert one.info["budget"]["statistical"]["method"].startswith("effective n")


@pytest.mark.parametrize("c_true", [0.0, 0.0125])
def test_verdict_right_on_correlated_dry_and_wet_heaps(c_true):
    for seed in range(4):
        t = _heap_table(np.random.default_rng(100 + seed), c=c_true, foot_bias=0.002)
        chosen, fits = select_model(t, grain_size=0.05)
        assert chosen.selection["chosen"] == ("wet" if c_true else "dry"), chosen.selection
        assert set(chosen.selection) == {"chosen", "criterion", "evidence", "reasons"}
        c = fits["wet"].params["c"]
        assert c.value >= 0.0 and c.ci95[0] >= 0.0  # the physical bound
        if c_true:
            assert _covered(c, c_true) and c.stderr / c_true < 0.2
            assert chosen.selection["evidence"]["z"] > Z_CRIT


def test_naive_aic_would_call_these_dry_heaps_wet_but_the_verdict_does_not():
    fooled = 0
    for seed in range(6):
        t = _heap_table(np.random.default_rng(200 + seed), foot_bias=0.003)
        chosen, _ = select_model(t, grain_size=0.05)
        ev = chosen.selection["evidence"]
        fooled += ev["delta_aic_naive"] > 2
        assert chosen.selection["chosen"] == "dry"
    assert fooled >= 3  # the correlation makes AIC prefer the wet model on most of them


def test_c_at_the_bound_is_flagged():
    t = _heap_table(np.random.default_rng(7), c=-0.004)  # a curve the wet fit can only meet with c < 0
    _, fits = select_model(t, grain_size=0.05)
    wet = fits["wet"]
    assert wet.params["c"].value == 0.0 and wet.params["c"].budget.at_bound
    assert any("bound" in f for f in wet.info["flags"])
    assert "at the bound" in wet.report()


def test_r_above_one_is_flagged():
    t = _heap_table(np.random.default_rng(8))
    chosen, _ = select_model(t, grain_size=0.2)  # r = 0.2 / 0.15 > 1
    assert any("r = l / l_e" in f and "> 1" in f for f in chosen.info["flags"])


def test_outliers_dropped():
    t = _heap_table(np.random.default_rng(9))
    df = t.data.copy()
    df.loc[[10, 500], "x"] += 3.0
    clean, n = drop_outliers(ProfileTable(df, t.meta), grain_size=0.05)
    assert n == 2 and len(clean) == len(df) - 2


@pytest.mark.parametrize(("value", "err", "expect"), [
    (0.150911, 0.00123, ("0.1509", "0.0012")),
    (0.150911, 0.000163011, ("0.15091", "0.00016")),
    (0.98, 0.0996, ("0.98", "0.10")),
    (12345.6, 23.4, ("12346", "23")),
    (0.0125, 0.00031, ("0.01250", "0.00031")),
])
def test_rounding_to_two_digits_of_the_error(value, err, expect):
    assert round_to_uncertainty(value, err) == expect
    assert format_measurement(value, err, "cm") == f"{expect[0]} +/- {expect[1]} cm"


def test_analyze_table_flags_a_fit_that_scatters_more_than_the_limit():
    from pileimg.analysis import analyze

    t = _heap_table(np.random.default_rng(12), frames=2)
    quiet = analyze(t, grain_size=0.05, systematics=Systematics(rms_limit=1.0))
    assert not any("not reliable" in f for f in quiet.fit.info["flags"])
    loud = analyze(t, grain_size=0.05, systematics=Systematics(rms_limit=1e-4))
    assert any("not reliable" in f for f in loud.fit.info["flags"])
    assert loud.fit.selection["chosen"] == "dry" and set(loud.fits) == {"dry", "wet"}


def test_closing_line_names_the_verdict_and_rounds():
    from pileimg.fit.rounding import closing_line

    chosen, fits = select_model(_heap_table(np.random.default_rng(13)), grain_size=0.05)
    line = closing_line(chosen)
    v, e = round_to_uncertainty(chosen.params["l_e"].value, chosen.params["l_e"].stderr)
    assert line.startswith("dry; ") and f"l_e = {v} +/- {e} cm" in line
    assert closing_line(fits["wet"]).startswith("wet fit (verdict: dry); ")


def test_edge_spread_compares_every_sub_pixel_method_but_threshold():
    from pileimg.analysis import EDGE_METHODS
    from pileimg.surface import SUBPIXEL_METHODS

    assert set(EDGE_METHODS) == set(SUBPIXEL_METHODS) - {"threshold"}


def test_base_line_term_moves_the_window_with_the_base():
    # stray points just below the window (a plate edge) must not enter the refit with moved heights
    t = _heap_table(np.random.default_rng(3))
    df = t.data.copy()
    low = (df["h"] >= 0.29) & (df["h"] < 0.3)
    df.loc[low, "x"] += 1.0
    t = ProfileTable(df, t.meta)
    b = fit_with_budget(t, model="dry", grain_size=0.05, hmin=0.3,
                        systematics=Systematics(base_sigma=0.01, hmin_alternatives=(0.4, 0.5)))
    base, st, _ = _component(b.params["gamma"], "base line")
    assert base < 3 * st and base / GAMMA < 0.002, (base, st)


def test_chance_scatter_of_the_h_window_change_matches_its_real_scatter():
    # pure correlated noise: the change from dropping the lowest points is chance only; change_cov
    # must say how large it is
    ratio = _change_scatter_ratio(5, 24, lambda df: df["h"].to_numpy() >= 0.3, coef="D")  # D: l_e's ln h term
    assert 0.75 < ratio < 1.5, ratio


def test_budget_types_round_trip_and_read_older_files():
    from pileimg.fit.uncertainty import Budget

    res = fit_with_budget(_heap_table(np.random.default_rng(21)), model="dry", grain_size=0.05,
                          systematics=Systematics(base_sigma=0.01, base_note="1 px", scale_rel=0.005))
    b = res.params["gamma"].budget
    assert Budget.from_dict(b.to_dict()) == b
    assert b.statistical.is_statistical and b.statistical.dof is not None
    assert [c.name for c in b.systematics] == ["base line", "px/cm calibration", "h-window (hmin)", "h-window (top)",
                                               "left/right", "edge method"]
    assert b.component("base line").included and not b.component("edge method").included
    assert b.component("edge method").note.startswith("not included")
    assert b.systematic_stderr == pytest.approx(math.sqrt(sum(c.stderr**2 for c in b.systematics)))
    # a file written before components carried "method"/"included" still reads
    old = b.to_dict()
    for comp in old["components"][1:]:
        comp.pop("method"), comp.pop("included")
    back = Budget.from_dict(old)
    assert [c.included for c in back.components] == [c.included for c in b.components]


def test_a_failed_base_line_refit_is_a_flagged_term_not_a_missing_one(monkeypatch):
    import pileimg.fit.terms as terms

    def failing(self, table, options):  # every refit with the base line moved fails
        return None

    monkeypatch.setattr(terms.BudgetContext, "base_moved", failing)
    res = fit_with_budget(_heap_table(np.random.default_rng(22)), model="dry", grain_size=0.05, hmin=0.3,
                          systematics=Systematics(base_sigma=0.01, hmin_alternatives=(0.4, 0.5)))
    c = res.params["gamma"].budget.component("base line")
    assert not c.included and "failed" in c.note
    assert any("base line term could not be measured" in f for f in res.info["flags"])


def test_jackknife_degrees_of_freedom_count_the_replicates_it_has(monkeypatch):
    import pileimg.fit.terms as terms

    real = terms.refit

    def fail_without_heap0(table, model, options):
        if "heap0" not in set(table.data["sample"].astype(str)):
            return None
        return real(table, model, options)

    monkeypatch.setattr(terms, "refit", fail_without_heap0)
    res = fit_with_budget(_heap_table(np.random.default_rng(23), heaps=6, frames=1), model="dry", grain_size=0.05)
    stat = res.info["budget"]["statistical"]
    assert stat["method"] == "jackknife over heaps" and stat["failed_heaps"] == ["heap0"]
    assert stat["dof"] == 4.0  # 5 leave-one-out fits, not 6


def test_systematics_hmin_and_rms_limit_are_used_by_the_budget_itself():
    t = _heap_table(np.random.default_rng(24), frames=2)
    res = fit_with_budget(t, model="dry", grain_size=0.05, systematics=Systematics(hmin=0.5, rms_limit=1e-4))
    assert res.info["hmin"] == 0.5 and float(np.min(res.fitted_h)) >= 0.5
    assert any("not reliable" in f for f in res.info["flags"])


def test_the_budget_reports_its_progress_term_by_term():
    from pileimg.fit.terms import SYSTEMATIC_TERMS

    seen: list[tuple[str, int, int | None]] = []
    fit_with_budget(_heap_table(np.random.default_rng(25), frames=2), model="wet", grain_size=0.05,
                    progress=lambda s, d, t: seen.append((s, d, t)))
    total = 1 + len(SYSTEMATIC_TERMS)
    assert seen == [("budget:wet", i, total) for i in range(total + 1)]


def test_fit_wet_holds_c_at_the_bound_and_says_so():
    from pileimg.fit.select import fit_wet

    t = _heap_table(np.random.default_rng(7), c=-0.004)
    raw = fit_profiles(t, model="wet", grain_size=0.05)
    assert raw.params["c"].ci95[1] < 0  # the unconstrained fit excludes 0 from below
    wet = fit_wet(t, grain_size=0.05)
    c = wet.params["c"]
    assert wet.model == "wet" and c.value == 0.0 and c.ci95[0] == 0.0 and c.ci95[1] > 0
    assert any("c is reported at the bound" in f for f in wet.info["flags"])


def test_eta_gives_c_prime_at_the_bound_too_and_auto_accepts_it():
    from pileimg.fit.select import fit_wet

    t = _heap_table(np.random.default_rng(7), c=-0.004)
    wet = fit_wet(t, grain_size=0.05, eta=0.005)
    cp = wet.params["c_prime"]
    assert cp.value == 0.0 and cp.ci95[0] == 0.0 and cp.ci95[1] > 0
    chosen, fits = select_model(t, grain_size=0.05, eta=0.005)  # the dry budget is fitted without eta
    assert chosen.selection["chosen"] == "dry" and fits["wet"].params["c_prime"].value == 0.0


def test_thin_frames_keeps_every_kth_frame_of_each_long_sample_with_both_sides():
    t = _heap_table(np.random.default_rng(1), frames=7, heaps=2)
    thin, info = thin_frames(t, max_frames=3)
    assert info == {"max_frames": 3, "samples": {"heap0": {"frames": 7, "every": 3, "used": 3},
                                                 "heap1": {"frames": 7, "every": 3, "used": 3}}}
    kept = thin.data.groupby("sample", observed=True)["time"].unique()
    assert all(sorted(v) == [0.0, 3.0, 6.0] for v in kept)
    assert set(thin.data.groupby("time")["side"].nunique()) == {2}  # both sides of a kept frame
    same, none = thin_frames(t, max_frames=7)
    assert none is None and same is t
    with pytest.raises(InputError, match="max_frames"):
        thin_frames(t, max_frames=0)


def test_a_long_heap_budget_is_measured_on_every_kth_frame_with_the_same_result():
    # frames that repeat one measurement (the noise is the heap's, shared by its frames): the budget
    # of every 3rd frame is the budget of every frame, and the values are the fit of every frame
    t = _heap_table(np.random.default_rng(5), frames=500)
    kw = dict(model="dry", grain_size=0.05, systematics=Systematics(hmin_alternatives=(0.3,)))
    every = fit_with_budget(t, budget_frames=None, **kw)
    thin = fit_with_budget(t, **kw)
    assert every.info["budget"]["thinning"] is None
    assert thin.info["budget"]["thinning"] == {"max_frames": BUDGET_MAX_FRAMES,
                                               "samples": {"heap0": {"frames": 500, "every": 3, "used": 167}}}
    assert thin.n_points == every.n_points and len(thin.groups) == 1000  # every profile in the fit
    assert "every 3 of 500 frames" in thin.report() and "every k-th" not in every.report()
    assert FitResult.from_json(thin.to_json()).info["budget"]["thinning"] == thin.info["budget"]["thinning"]
    for k in ("gamma", "l_e"):
        assert thin.params[k].value == every.params[k].value
        assert thin.params[k].stderr == pytest.approx(every.params[k].stderr, rel=0.1), k
    stages = {s.name: s for s in analyze(t, model="dry", grain_size=0.05).stages}
    assert stages["budget-frames"].ran and "every 3 of 500 frames" in stages["budget-frames"].why
    short = {s.name: s for s in analyze(_heap_table(np.random.default_rng(5)), model="dry", grain_size=0.05).stages}
    assert not short["budget-frames"].ran


def test_thin_frames_steps_oddly_so_that_both_fields_of_an_interlaced_video_stay():
    h = np.linspace(0.2, 2.0, 10)
    times = np.arange(40) / 2.0  # fields: a frame's two fields half a frame apart
    t = make_profile_table(np.tile(h, times.size), np.tile(h, times.size), time=np.repeat(times, h.size), units="cm")
    thin, info = thin_frames(t, max_frames=20)  # 40 fields: a step of 2 would keep one field of each frame
    (entry,) = info["samples"].values()
    assert entry == {"frames": 40, "every": 3, "used": 14}
    kept = np.unique(thin.data["time"].to_numpy())
    assert set(np.round(kept % 1.0, 2)) == {0.0, 0.5}
    assert kept.size == 14
