"""The ci95 covers the truth in about 95 % of seeds (200 seeds; linear fits take microseconds).

With 200 independent seeds the coverage of a correct 95 % interval has a standard deviation of
1.5 %; the accepted band [0.91, 0.99] is about 2.7 sigma wide on each side. The seeds are fixed
(SeedSequence.spawn), so the test is deterministic.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pileimg.fit import fit_tail
from pileimg.models import DryTail, WetTail

N_SEEDS = 200
LO, HI = 0.91, 0.99


def _coverage(truth: dict[str, float], fits) -> dict[str, float]:
    hits = {k: 0 for k in truth}
    for res in fits:
        for k, v in truth.items():
            lo, hi = res[k].ci95
            hits[k] += lo <= v <= hi
    return {k: hits[k] / N_SEEDS for k in truth}


def _rngs(root: int):
    return [np.random.default_rng(s) for s in np.random.SeedSequence(root).spawn(N_SEEDS)]


@pytest.mark.parametrize("known_sigma", [False, True], ids=["scaled-t", "absolute-normal"])
def test_dry_linear_ci95_coverage(known_sigma):
    m = DryTail(math.sqrt(3.0), 3.0, 100.0)
    h = np.geomspace(1.0, 100.0, 25)  # few points: the Student t quantile matters
    x0 = m.x_of_h(h)
    sigma = 0.3
    fits = [fit_tail(h, x0 + rng.normal(0, sigma, h.size), sigma=sigma if known_sigma else None) for rng in _rngs(1)]
    cov = _coverage({"gamma": m.gamma, "l_e": m.l_e, "h_m": m.h_m, "r": 1 / m.l_e}, fits)
    assert all(LO <= c <= HI for c in cov.values()), cov


def test_wet_joint_profiles_ci95_coverage():
    gamma, l_e, c = math.sqrt(3.0), 3.0, 0.001
    h = np.geomspace(1.0, 100.0, 40)
    models = [WetTail(gamma, l_e, hm, c) for hm in (100.0, 110.0)]
    hh = np.concatenate([h, h * 1.1])
    x0 = np.concatenate([mm.x_of_h(h * (1.0 if i == 0 else 1.1)) for i, mm in enumerate(models)])
    g = np.repeat([0, 1], h.size)
    fits = [fit_tail(hh, x0 + rng.normal(0, 0.2, hh.size), model="wet", groups=g) for rng in _rngs(2)]
    cov = _coverage({"gamma": gamma, "l_e": l_e, "c": c, "h_m[1]": 110.0}, fits)
    assert all(LO <= v <= HI for v in cov.values()), cov


def test_odr_ci95_coverage_with_errors_in_both_coordinates():
    m = DryTail(1.0, 0.5, 10.0)
    h_true = np.linspace(1.0, 10.0, 60)
    x_true = m.x_of_h(h_true)
    fits = []
    for rng in _rngs(3):
        h = h_true + rng.normal(0, 0.05, h_true.size)
        x = x_true + rng.normal(0, 0.05, h_true.size)
        fits.append(fit_tail(h, x, method="odr", sigma=0.05, sigma_h=0.05))
    cov = _coverage({"gamma": 1.0, "l_e": 0.5, "h_m": 10.0}, fits)
    assert all(LO <= v <= HI for v in cov.values()), cov
