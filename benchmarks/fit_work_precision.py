"""Work-precision of the tail fitters: parameter error against wall time.

Every method fits the same data: the dry tail (eq. 3) with lattice values gamma = sqrt(3),
l_e = 3, h_m = 100, sampled at N points (default 10**4) with Gaussian noise in x (sigma_x) and
a little in h (sigma_h), for several noise seeds. Beside pileimg's methods it runs the peers a
user would otherwise pick: scipy.optimize.curve_fit on the closed form, and lmfit if installed.

Columns: wall time per fit (median over seeds), the RMS relative error of gamma, l_e and h_m
over the seeds, and the calibration of the reported stderr of l_e (mean stderr / RMS error:
near 1 is honest, << 1 over-confident).

Run:  .venv/bin/python benchmarks/fit_work_precision.py [--n 10000] [--seeds 10]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from collections.abc import Callable

import numpy as np
import pandas as pd
from scipy.optimize import curve_fit

from pileimg.fit import fit_tail
from pileimg.models import DryTail

TRUE = {"gamma": math.sqrt(3.0), "l_e": 3.0, "h_m": 100.0}


def dry(h: np.ndarray, gamma: float, l_e: float, h_m: float) -> np.ndarray:
    return (h_m - h) / gamma + l_e * np.log(h_m / h)


def make_data(n: int, seed: int, sigma_x: float, sigma_h: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    m = DryTail(TRUE["gamma"], TRUE["l_e"], TRUE["h_m"])
    h_true = np.geomspace(1.0, 100.0, n)
    return h_true + rng.normal(0, sigma_h, n), m.x_of_h(h_true) + rng.normal(0, sigma_x, n)


def pileimg_method(**kw) -> Callable[[np.ndarray, np.ndarray, float, float, int], tuple[dict, dict]]:
    def run(h, x, sx, sh, seed):
        extra = dict(kw)
        if extra.pop("_sigma_h", False):
            extra["sigma_h"] = sh
        if "bootstrap" in extra:
            extra["rng"] = seed
        res = fit_tail(h, x, sigma=sx, **extra)
        return ({k: res[k].value for k in TRUE}, {k: res[k].stderr for k in TRUE})

    return run


P0 = (1.0, 1.0, 90.0)  # a user's rough starting guess


def run_curve_fit(h, x, sx, sh, seed):
    popt, pcov = curve_fit(dry, h, x, p0=P0, sigma=np.full(h.size, sx), absolute_sigma=True)
    return dict(zip(TRUE, popt)), dict(zip(TRUE, np.sqrt(np.diag(pcov))))


def make_lmfit():
    try:
        import lmfit
    except ImportError:
        return None
    model = lmfit.Model(dry, independent_vars=["h"])

    def run(h, x, sx, sh, seed):
        params = model.make_params(gamma=P0[0], l_e=P0[1], h_m=P0[2])
        out = model.fit(x, params, h=h, weights=np.full(h.size, 1.0 / sx), scale_covar=False)
        return ({k: out.params[k].value for k in TRUE}, {k: (out.params[k].stderr or math.nan) for k in TRUE})

    return run


def methods(repeat: int, *, quick: bool = False) -> list[tuple[str, Callable, int]]:
    """(name, fit function, timing repeats) of every method, pileimg's and its peers'."""
    out: list[tuple[str, Callable, int]] = [
        ("pileimg linear (default)", pileimg_method(), repeat),
        ("pileimg linear + h0 (varpro)", pileimg_method(fit_h0=True), 1),
        ("pileimg odr", pileimg_method(method="odr", _sigma_h=True), 1),
        ("pileimg nls in h(x)", pileimg_method(method="nls"), 1),
        ("pileimg bootstrap B=100", pileimg_method(bootstrap=100), 1),
    ]
    if not quick:
        out.append(("pileimg bootstrap B=1000", pileimg_method(bootstrap=1000), 1))
    out.append(("scipy curve_fit", run_curve_fit, repeat))
    lm = make_lmfit()
    if lm is not None:
        out.append(("lmfit Model.fit", lm, 1))
    return out


def work_precision(n: int, seeds: int, sigma_x: float, sigma_h: float, repeat: int, *, quick: bool = False) -> pd.DataFrame:
    """One row per method: median wall time per fit, RMS relative errors and stderr calibration."""
    data = [make_data(n, s, sigma_x, sigma_h) for s in range(seeds)]
    rows = []
    for name, fn, rep in methods(repeat, quick=quick):
        times, errs, ses = [], {k: [] for k in TRUE}, []
        for seed, (h, x) in enumerate(data):
            best = math.inf
            for _ in range(rep):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    t0 = time.perf_counter()
                    vals, se = fn(h, x, sigma_x, sigma_h, seed)
                    best = min(best, time.perf_counter() - t0)
            times.append(best)
            for k in TRUE:
                errs[k].append(vals[k] / TRUE[k] - 1.0)
            ses.append(se["l_e"] / TRUE["l_e"])
        rms = {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in errs.items()}
        rows.append(
            {"method": name, "time_s": float(np.median(times)), "rms_rel_err_gamma": rms["gamma"],
             "rms_rel_err_l_e": rms["l_e"], "rms_rel_err_h_m": rms["h_m"],
             "stderr_over_err_l_e": float(np.mean(ses)) / rms["l_e"], "n_points": n, "seeds": seeds}
        )
    return pd.DataFrame(rows)


def run(quick: bool = False) -> dict[str, pd.DataFrame]:
    """The benchmark's tables (``pileimg bench`` calls this with ``quick=True``)."""
    table = work_precision(10_000, 4 if quick else 10, 0.5, 0.05, 3 if quick else 5, quick=quick)
    return {"work_precision": table}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10_000, help="points per data set")
    ap.add_argument("--seeds", type=int, default=10, help="noise seeds")
    ap.add_argument("--sigma-x", type=float, default=0.5)
    ap.add_argument("--sigma-h", type=float, default=0.05)
    ap.add_argument("--repeat", type=int, default=5, help="timing repeats per seed (best of) for fast methods")
    args = ap.parse_args(argv)
    if make_lmfit() is None:
        print("lmfit not installed: skipped", file=sys.stderr)
    table = work_precision(args.n, args.seeds, args.sigma_x, args.sigma_h, args.repeat)

    print(f"# dry tail, gamma=sqrt(3), l_e=3, h_m=100; n={args.n} points, sigma_x={args.sigma_x}, "
          f"sigma_h={args.sigma_h}, {args.seeds} seeds")
    hdr = f"{'method':<30} {'time/fit [ms]':>13} {'rms err gamma':>13} {'rms err l_e':>12} {'rms err h_m':>12} {'stderr/err l_e':>14}"
    print(hdr)
    print("-" * len(hdr))
    for r in table.itertuples():
        print(f"{r.method:<30} {r.time_s * 1e3:>13.3f} {r.rms_rel_err_gamma:>13.3e} {r.rms_rel_err_l_e:>12.3e} "
              f"{r.rms_rel_err_h_m:>12.3e} {r.stderr_over_err_l_e:>14.2f}")
    t = table.set_index("method")["time_s"]
    print(f"\nspeed ratio curve_fit / pileimg linear = {t['scipy curve_fit'] / t['pileimg linear (default)']:.1f}x (goal >= 10x)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
