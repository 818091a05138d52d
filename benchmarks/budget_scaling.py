"""Cost of the error budget against the number of profiles, with its reference twins side by side.

A heap filmed for a long time gives thousands of profiles of nearly the same shape. The budget's
statistical part and its h-window terms used dense algebra on each height block (cubic in the
profiles in it) and one pass over the points per shift; pileimg.fit._sandwich replaced both by
linear-cost forms. This script builds profile tables of G frames of one heap (correlated noise
shared by the frames, as in a real video) and times, in one run:

* ``cr2 fast`` / ``cr2 dense``: the bias-reduced residuals of the h-block sandwich
  (:func:`pileimg.fit._sandwich.cr2_residuals` against its dense SVD twin), and their largest
  relative difference;
* ``shift fast`` / ``shift dense``: the h-window change's chance covariance (FFT against one pass
  per shift), and their largest relative difference;
* ``budget``: the whole :func:`pileimg.fit.budget.fit_with_budget` of the wet model (all terms)
  measured on every frame (``budget_frames=None``), and ``budget k-th`` as ``analyze`` runs it (a
  heap of more than :data:`~pileimg.fit.budget.BUDGET_MAX_FRAMES` frames measured on every k-th
  frame), with ``k`` and the largest relative difference of the two budgets' total uncertainties
  of gamma, l_e and c (``k-th rel diff``: what thinning costs in accuracy),

then the growth exponent d log t / d log G between consecutive sizes (1 = linear). The dense twins
run only up to ``--dense-max`` profiles (their cost is cubic and quadratic).

Run:  .venv/bin/python benchmarks/budget_scaling.py [--sizes 50 100 200 400 1000 3000] [--dense-max 400]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pandas as pd

from pileimg.fit import fit_profiles
from pileimg.fit._threads import single_blas_thread
from pileimg.fit._sandwich import (cr2_residuals, cr2_residuals_dense, shifted_change_cov, shifted_change_cov_dense,
                                   within_design)
from pileimg.fit.budget import fit_with_budget
from pileimg.fit.terms import FitArrays, _noise_scale
from pileimg.models import DryTail
from pileimg.profiles import make_profile_table


def heap_table(G: int, seed: int = 0):
    """G frames of one growing heap (cm): one shared AR(1) noise along h plus a little per frame."""
    rng = np.random.default_rng(seed)
    h = np.arange(0.15, 9.0, 0.025)
    shared = np.zeros(h.size)
    e = 0.0
    for i in range(h.size):
        e = 0.9 * e + math.sqrt(1 - 0.81) * rng.normal(0, 0.003)
        shared[i] = e
    hh, xx, tt = [], [], []
    for t in range(G):
        m = DryTail(0.98, 0.15, 9.0 + 0.005 * t)
        keep = h < m.h_m * 0.999
        hh.append(h[keep])
        xx.append(m.x_of_h(h[keep]) + shared[keep] + rng.normal(0, 0.001, int(keep.sum())))
        tt.append(np.full(int(keep.sum()), float(t)))
    return make_profile_table(np.concatenate(hh), np.concatenate(xx), time=np.concatenate(tt), units="cm")


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def measure(G: int, dense_max: int) -> dict:
    table = heap_table(G)
    fit = fit_profiles(table, model="wet", hmin=0.15, grain_size=0.05)
    a = FitArrays(fit)
    design = within_design(a.s, a.g, a.G, a.names)
    block = float(np.ptp(a.s)) / 24
    cluster = np.floor((a.s - a.s.min()) / block).astype(np.intp)
    row: dict = {"profiles": G, "points": int(a.s.size)}
    fast, row["cr2 fast s"] = _timed(cr2_residuals, design, a.e, a.g, cluster)
    keep = a.s >= a.s.min() + 0.1
    W = -design.weights
    W[keep] += within_design(a.s[keep], a.g[keep], a.G, a.names).weights
    f = _noise_scale(fit, a.s, a.e, keep)
    cov, row["shift fast s"] = _timed(shifted_change_cov, W, a.e / f, f, a.s, a.g, a.G, ~keep)
    if G <= dense_max:
        ref, row["cr2 dense s"] = _timed(cr2_residuals_dense, design, a.e, a.g, cluster)
        row["cr2 rel diff"] = float(np.max(np.abs(fast - ref)) / np.max(np.abs(ref - a.e)))
        cref, row["shift dense s"] = _timed(shifted_change_cov_dense, W, a.e / f, f, a.s, a.g, a.G, ~keep)
        row["shift rel diff"] = float(np.max(np.abs(cov - cref)) / np.max(np.abs(cref)))
    every, row["budget s"] = _timed(fit_with_budget, table, model="wet", hmin=0.15, grain_size=0.05, budget_frames=None)
    kth, row["budget k-th s"] = _timed(fit_with_budget, table, model="wet", hmin=0.15, grain_size=0.05)
    thinning = kth.info["budget"]["thinning"]
    row["k"] = max((v["every"] for v in thinning["samples"].values()), default=1) if thinning else 1
    row["k-th rel diff"] = max(abs(kth.params[k].stderr / every.params[k].stderr - 1.0) for k in ("gamma", "l_e", "c"))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200, 400, 1000, 3000])
    ap.add_argument("--dense-max", type=int, default=400)
    args = ap.parse_args()
    with single_blas_thread():  # as the budget runs: BLAS threads only slow the tall-skinny products
        rows = [measure(G, args.dense_max) for G in args.sizes]
    df = pd.DataFrame(rows)
    for col in [c for c in df.columns if c.endswith(" s")]:  # the growth exponent of each timing
        t = df[col].to_numpy(float)
        g = df["profiles"].to_numpy(float)
        with np.errstate(invalid="ignore", divide="ignore"):
            df[col.replace(" s", " exp")] = np.r_[np.nan, np.diff(np.log(t)) / np.diff(np.log(g))]
    with pd.option_context("display.width", 200, "display.max_columns", 30, "display.float_format", "{:.3g}".format):
        print(df.to_string(index=False))
    print("exp: growth exponent d log t / d log profiles against the previous size (1 = linear)")


if __name__ == "__main__":
    main()
