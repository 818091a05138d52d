"""Cost of each interval method against its coverage: ``pileimg bench --only intervals``.

The three interval methods a user can ask of a fit, on the same extracted profiles:

* ``covariance``: the fit's own covariance (``pileimg fit``; points taken as independent);
* ``bootstrap``: 200 resamples of whole profiles (``pileimg fit --bootstrap 200``);
* ``budget``: the total error budget of ``pileimg analyze`` (statistical part with correlated
  residuals, plus the systematic terms; both models fitted and the verdict made).

They are run on scenes drawn by the calibration study (``benchmarks/calibration.py``: rendered
heaps of known truth, dry and wet, stills and videos), whose first scenes of a draw are the
same whatever the number drawn: ``quick`` runs the first 10 scenes of the study's seed-13 draw,
the full run all 120 (the study of ``docs/calibration.md``). Columns of ``intervals``: ``method``,
``parameter``, ``n`` (intervals), ``coverage`` (fraction holding the truth) with its Wilson 95 %
interval ``coverage_lo``/``coverage_hi`` (10 scenes say little: compare with the 120-scene study),
``miss_rate`` (1 - coverage), ``median_half_width_rel`` (plotted against ``time_s`` by ``pileimg
bench``), ``time_s`` (median fit time per scene: the interval's cost, extraction excluded),
``cost_vs_covariance``.

Run:  .venv/bin/python benchmarks/interval_cost.py [--n 120]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from pathlib import Path
from types import ModuleType

import pandas as pd

#: The calibration study's draw (``docs/calibration.md``).
SEED = 13


def _calibration() -> ModuleType:
    path = Path(__file__).with_name("calibration.py")
    spec = importlib.util.spec_from_file_location("pileimg_bench_calibration", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _wilson(k: float, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return math.nan, math.nan
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def run(quick: bool = False, *, n: int | None = None, seed: int = SEED) -> dict[str, pd.DataFrame]:
    """Tables ``intervals`` (see the module docstring) and ``verdict`` (dry/wet calls)."""
    res = _calibration().run(quick, n=n if n is not None else (10 if quick else 120), seed=seed)
    cov = res["coverage"].rename(columns={"median_time_s": "time_s"}).copy()
    lo_hi = [_wilson(c * k, int(k)) for c, k in zip(cov["coverage"], cov["n"])]
    cov["coverage_lo"] = [a for a, _ in lo_hi]
    cov["coverage_hi"] = [b for _, b in lo_hi]
    cov["miss_rate"] = 1.0 - cov["coverage"]
    base = cov[cov["method"] == "covariance"].set_index("parameter")["time_s"]
    cov["cost_vs_covariance"] = [t / base.get(p, math.nan) for t, p in zip(cov["time_s"], cov["parameter"])]
    order = {"covariance": 0, "bootstrap": 1, "budget": 2}
    cov = cov.sort_values(["method", "parameter"], key=lambda s: s.map(order) if s.name == "method" else s)
    cols = ["method", "parameter", "n", "coverage", "coverage_lo", "coverage_hi", "miss_rate",
            "median_half_width_rel", "median_error_rel", "time_s", "cost_vs_covariance"]
    table = cov[cols].reset_index(drop=True)
    # pileimg bench plots width against cost (log axes: a miss rate of 0 would not show); read it
    # with the coverage: a narrow interval that misses the truth is no gain
    table.attrs["error_column"] = "median_half_width_rel"
    return {"intervals": table, "verdict": res["verdict"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the first 10 scenes (default 120)")
    ap.add_argument("--n", type=int, default=None, help="scenes of the draw")
    args = ap.parse_args()
    res = run(args.quick, n=args.n)
    pd.set_option("display.width", 160)
    print(res["intervals"].to_string(index=False, float_format=lambda v: f"{v:.3g}"))
    print()
    print(res["verdict"].to_string(index=False))


if __name__ == "__main__":
    main()
