"""Fit eq. (6) to the profiles of ``pileimg simulate`` runs with scipy alone (a check independent of ``pileimg.fit``).

``python benchmarks/preset_check.py RUN_DIR [RUN_DIR ...]``

Reads ``profiles.csv`` (the final profile of every sample and side: the last ``time`` of each
sample) and ``run.json`` (eta) with pandas / json only, and fits

    x(h) = (h_m - h)/sqrt(3) * (1 - c (h + h_m)) + ln(h_m / h) / r,   c = (sqrt 3 / 2) c' eta

with gamma = sqrt 3 by ``scipy.optimize.curve_fit``: each profile alone (free h_m, c', r), and
all profiles jointly (shared c', r, one h_m each; ``scipy.optimize.least_squares``). Prints
c' and r of the joint fit, and the mean, median and 95 % Student interval of the per-profile
and per-sample (two sides averaged) values, then the acceptance of issue 17's hidden check:
each run's c' within 0.39 ± 25 %, the two wet runs' c' within 15 % of each other, r within
0.35 ± 0.1 (computed for the joint fit and for the per-profile mean).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import optimize, stats

SQRT3 = math.sqrt(3.0)


def eq6(h: np.ndarray, h_m: float, c_prime: float, r: float, eta: float) -> np.ndarray:
    c = SQRT3 / 2 * c_prime * eta
    return (h_m - h) / SQRT3 * (1 - c * (h + h_m)) + np.log(h_m / h) / r


def final_profiles(run: Path) -> tuple[list[tuple[str, str, np.ndarray, np.ndarray]], float]:
    df = pd.read_csv(run / "profiles.csv", comment="#")
    eta = float(json.loads((run / "run.json").read_text())["parameters"]["eta"])
    last = df.groupby("sample")["time"].transform("max")
    df = df.loc[df["time"] == last]
    out = []
    for (sample, side), g in df.groupby(["sample", "side"], sort=True):
        g = g.sort_values("h")
        out.append((str(sample), str(side), g["h"].to_numpy(float), g["x"].to_numpy(float)))
    return out, eta


def fit_one(h: np.ndarray, x: np.ndarray, eta: float) -> tuple[float, float, float]:
    p0 = (h.max() + 1.0, 0.3, 0.4)
    bounds = ([h.max() + 1e-6, -10.0, 1e-3], [10 * h.max() + 10, 10.0, 100.0])
    popt, _ = optimize.curve_fit(lambda hh, hm, cp, r: eq6(hh, hm, cp, r, eta), h, x, p0=p0, bounds=bounds, maxfev=20000)
    return tuple(float(v) for v in popt)


def fit_joint(profiles, eta: float, start: list[tuple[float, float, float]]) -> tuple[float, float]:
    n = len(profiles)

    def resid(p: np.ndarray) -> np.ndarray:
        cp, r = p[0], p[1]
        return np.concatenate([eq6(h, p[2 + i], cp, r, eta) - x for i, (_, _, h, x) in enumerate(profiles)])

    p0 = np.r_[np.median([s[1] for s in start]), np.median([s[2] for s in start]), [s[0] for s in start]]
    lo = np.r_[-10.0, 1e-3, [h.max() + 1e-6 for _, _, h, _ in profiles]]
    hi = np.r_[10.0, 100.0, [10 * h.max() + 10 for _, _, h, _ in profiles]]
    sol = optimize.least_squares(resid, np.clip(p0, lo + 1e-9, hi - 1e-9), bounds=(lo, hi), x_scale="jac")
    assert sol.x.size == 2 + n
    return float(sol.x[0]), float(sol.x[1])


def half(v: np.ndarray) -> float:
    v = np.asarray(v, float)
    return float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan


def main(argv: list[str]) -> int:
    results = {}
    for arg in argv:
        run = Path(arg)
        profiles, eta = final_profiles(run)
        one = [fit_one(h, x, eta) for _, _, h, x in profiles]
        cp_j, r_j = fit_joint(profiles, eta, one)
        per = pd.DataFrame([{"sample": s, "side": side, "h_m": f[0], "c_prime": f[1], "r": f[2]}
                            for (s, side, _, _), f in zip(profiles, one)])
        by_sample = per.groupby("sample")[["c_prime", "r"]].mean()
        results[run] = {"eta": eta, "c_joint": cp_j, "r_joint": r_j, "c_mean": per["c_prime"].mean(), "r_mean": per["r"].mean()}
        print(f"{run}: eta = {eta:g}, {len(profiles)} profiles ({len(by_sample)} samples)")
        print(f"  joint fit:      c' = {cp_j:.4f}   r = {r_j:.4f}")
        for name, tab in (("per profile", per), ("per sample", by_sample)):
            print(f"  {name:12s}:   c' mean {tab['c_prime'].mean():.4f} ± {half(tab['c_prime']):.4f} (median {tab['c_prime'].median():.4f})"
                  f"   r mean {tab['r'].mean():.4f} ± {half(tab['r']):.4f} (median {tab['r'].median():.4f})")
    wet = [v for v in results.values() if v["eta"] > 0]
    for how in ("joint", "mean"):
        cs = [v[f"c_{how}"] for v in wet]
        rs = [v[f"r_{how}"] for v in wet]
        ok_c = all(abs(c - 0.39) <= 0.25 * 0.39 for c in cs)
        ok_pair = len(cs) == 2 and abs(cs[0] - cs[1]) <= 0.15 * max(abs(cs[0]), abs(cs[1]))
        ok_r = all(abs(r - 0.35) <= 0.1 for r in rs)
        print(f"hidden check ({how}): c' within 0.39 ± 25 %: {ok_c} {[f'{c:.3f}' for c in cs]}; "
              f"within 15 % of each other: {ok_pair}; r within 0.35 ± 0.1: {ok_r} {[f'{r:.3f}' for r in rs]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
