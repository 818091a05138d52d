"""Does the heap size or the fit window, as the paper plausibly used them, move the dry l_e towards 3?

``nice -n 10 python benchmarks/sim_dry_size.py --out DIR [--sizes 20000,40000,80000] [--samples 16]``

Dry heaps (L = 512, one particle every 8 steps, defaults otherwise) of N = 20 000, 40 000 and
80 000 particles, 16 samples each (root seed 31000 + N // 1000), stored per sample as in
``benchmarks/wet_map.py`` (rerun with the same ``--out`` to resume). l_e of eq. (3) with
gamma = sqrt 3 is measured by several estimators that differ only in the conventions the paper
does not state:

* ``joint``: the default of ``pileimg simulate`` — all rows, h = (j + 1) sqrt(3)/2 (the plate
  as row -1), one free offset (h_m) per profile, every profile fitted jointly;
* height origin: ``h = j sqrt(3)/2`` (row 0 on the plate, so row 0 is dropped), or the origin
  fitted (``fit_h0=True``);
* ``hmin``: the foot left out (h >= 5, 10, 20);
* upper range: h <= 0.8 h_m, the top 40 rows dropped, h <= 100, h <= 150;
* ``paper-style``: no fit of h_m — delta(h) = x(h) - (h_m - h)/sqrt 3 with h_m the height of
  the heap's top row (the paper's "h(0) = h_m"), and l_e the least-squares slope of delta
  against ln(h_m / h) through 0 (the paper draws l_e ln(h_m/h) over the averaged delta(h));
  with the top row at (j_top + 1) sqrt(3)/2 or j_top sqrt(3)/2.

"±" is half the 95 % Student interval between the per-sample values (the sample's two sides
fitted together); the joint value is the fit of all profiles at once.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))

from wet_map import Store, half_width  # noqa: E402

from pileimg.fit import fit_profiles  # noqa: E402
from pileimg.io.tables import write_table  # noqa: E402
from pileimg.runs.simulation import profile_table  # noqa: E402
from sim.measure import ROW_HEIGHT, surface_table  # noqa: E402
from sim.params import SimParams  # noqa: E402

SQRT3 = math.sqrt(3.0)
SIZES = (20_000, 40_000, 80_000)


def _frame(samples: list[dict]) -> pd.DataFrame:
    return surface_table({str(k): s["surface"] for k, s in enumerate(samples)})


def _select(df: pd.DataFrame, *, shift: float = 0.0, hmin: float | None = None, hmax: float | None = None,
            hmax_rel: float | None = None, drop_top: int = 0) -> pd.DataFrame:
    """Rows of *df* (h moved by *shift*) within the window; the window's limits are per profile where relative."""
    attrs = dict(df.attrs)
    d = df.assign(h=df["h"] + shift)
    top = d.groupby(["sample", "side"])["h"].transform("max")
    keep = d["h"] > 0
    if hmin is not None:
        keep &= d["h"] >= hmin
    if hmax is not None:
        keep &= d["h"] <= hmax
    if hmax_rel is not None:
        keep &= d["h"] <= hmax_rel * top
    if drop_top:
        keep &= d["h"] <= top - drop_top * ROW_HEIGHT + 1e-9
    out = d.loc[keep].reset_index(drop=True)
    out.attrs.update(attrs)
    return out


def _l_e_fit(df: pd.DataFrame, **kw) -> float:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fit = fit_profiles(profile_table(df), model="dry", gamma=SQRT3, units="lattice", **kw)
    except Exception:  # noqa: BLE001 - no fit in this window
        return math.nan
    return float(fit.params["l_e"].value)


def _l_e_paper_style(df: pd.DataFrame, *, top_shift: float) -> float:
    """Slope of delta = x - (h_m - h)/sqrt 3 against ln(h_m/h) through 0, h_m = the top row's height + top_shift."""
    d = df.copy()
    d["h_m"] = d.groupby(["sample", "side"])["h"].transform("max") + top_shift
    d = d.loc[(d["h"] > 0) & (d["h"] < d["h_m"])]
    delta = d["x"] - (d["h_m"] - d["h"]) / SQRT3
    z = np.log(d["h_m"] / d["h"])
    return float(np.sum(delta * z) / np.sum(z * z))


# (name, function of the profile frame -> l_e)
ESTIMATORS = {
    "joint (default: all rows, h = (j+1)√3/2)": lambda df: _l_e_fit(df),
    "h = j√3/2 (row 0 dropped)": lambda df: _l_e_fit(_select(df, shift=-ROW_HEIGHT)),
    "height origin fitted (fit_h0)": lambda df: _l_e_fit(df, fit_h0=True),
    "hmin = 5": lambda df: _l_e_fit(_select(df, hmin=5.0)),
    "hmin = 10": lambda df: _l_e_fit(_select(df, hmin=10.0)),
    "hmin = 20": lambda df: _l_e_fit(_select(df, hmin=20.0)),
    "h <= 0.8 h_m": lambda df: _l_e_fit(_select(df, hmax_rel=0.8)),
    "top 40 rows dropped": lambda df: _l_e_fit(_select(df, drop_top=40)),
    "h <= 100": lambda df: _l_e_fit(_select(df, hmax=100.0)),
    "h <= 150": lambda df: _l_e_fit(_select(df, hmax=150.0)),
    "hmin = 10 and top 40 rows dropped": lambda df: _l_e_fit(_select(df, hmin=10.0, drop_top=40)),
    "paper-style: h_m = top row, δ = l_e ln(h_m/h)": lambda df: _l_e_paper_style(df, top_shift=0.0),
    "paper-style, h = j√3/2": lambda df: _l_e_paper_style(_select(df, shift=-ROW_HEIGHT), top_shift=0.0),
    "paper-style, h_m one row above the top": lambda df: _l_e_paper_style(df, top_shift=ROW_HEIGHT),
}


def run(out: Path, *, sizes: tuple[int, ...], m: int) -> pd.DataFrame:
    store = Store(out)
    rows = []
    for N in sizes:
        params = SimParams(L=512, particles=N, inject_every=8)
        samples = store.ensemble(params, 31_000 + N // 1000, m)
        assert samples is not None
        df = _frame(samples)
        for name, est in ESTIMATORS.items():
            per = np.array([est(df.loc[df["sample"] == str(k)]) for k in range(m)])
            rows.append({"estimator": name, "N": N, "M": m, "l_e_joint": est(df), "l_e_mean": float(np.nanmean(per)),
                         "l_e_w": half_width(per), "h_m": float(df.groupby(["sample", "side"])["h"].max().mean())})
            print(f"  N={N:6d} {name:48s} l_e {rows[-1]['l_e_joint']:.3f}  per-sample {rows[-1]['l_e_mean']:.3f} ± {rows[-1]['l_e_w']:.3f}",
                  flush=True)
    return pd.DataFrame(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="per-sample checkpoints and the table go here")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated N")
    ap.add_argument("--samples", type=int, default=16, help="samples per size (default 16)")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    table = run(args.out, sizes=tuple(int(v) for v in args.sizes.split(",") if v), m=args.samples)
    write_table(table, args.out / "dry_size.csv", meta={"command": "benchmarks/sim_dry_size.py"})
    wide = table.pivot(index="estimator", columns="N", values="l_e_joint").reindex(list(ESTIMATORS))
    pd.set_option("display.width", 200)
    print("\n== l_e (joint fit) by estimator and N ==")
    print(wide.to_string(float_format=lambda v: f"{v:.3f}"))
    print(f"\n(wall {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
