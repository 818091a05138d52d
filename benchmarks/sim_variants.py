"""Reconstructions of the redistribution rule (docs/model.md rule 6) against the paper's numbers.

``python benchmarks/sim_variants.py [--quick] [--jobs J] [--out DIR]`` prints two tables
(written as CSV with ``--out``) behind the section "Variants closer to the paper" of
``docs/simulator.md``:

``kink``
    Capture probability at one isolated kink, per redistribution rule: a perfect 60° facet
    (right side of a heap) whose lowest rows carry one extra layer, topped by the kink site K;
    one particle slides down the facet along k = 5 and hits K. ``direct``: the extra particle
    lands, in the collision step, on the site on top of the layer (the paper's "only one of
    these sites particles will aggregate on top of a layer"). ``captured``: when everything
    is at rest, the layer has grown by one row (direct landings plus later ones). With
    p = 1 nothing is reflected by the plate; with the default p = 0.5 particles reflected at
    the foot can climb back up the facet. ± = 95 % binomial interval. ``l_e_discrete``
    = -1 / ln(1 - r) is the tail length that independent kinks with this capture probability
    give (a particle survives n kinks with probability (1 - r)^n); the paper's eq. (3) uses
    its first order, l_e = 1 / r.
``heaps``
    Paper-size heaps (L = 512, 80 000 particles, one every 8 steps) per redistribution rule,
    dry and wet, and for the wet blocking rule ``wet_blocking="contact"`` (at the paper's
    eta = 0.002 and at eta = 0.0005, where the heap still fits in the box):
    l_e of eq. (3) with gamma = sqrt 3 (± = 95 % Student interval between per-sample fits),
    the free-fit repose angle, the kink density fit rho = A / h, and for the wet runs c' and r
    of eq. (6) with gamma = sqrt 3 (between-sample intervals) and rho0(h) (slope for
    h < 100, mean level for 150 < h < 0.9 h_m). Analysis as in ``benchmarks/sim_physics.py``.

``kinks``
    rho(h), rho0(h) (8-unit bins) of every heap set.

``--quick``: 100 kink trials, L = 256, 20 000 particles, 2 samples per heap set.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sim_physics import analyse

from sim import lattice as lat
from sim.engine import advance, prepare
from sim.ensembles import run_ensemble
from sim.params import SimParams
from sim.rules import REDISTRIBUTION_RULES

KINK_L, KINK_X0, KINK_M = 64, 40, 16


def kink_state(L: int = KINK_L, x0: int = KINK_X0, m: int | tuple[int, ...] = KINK_M) -> tuple[lat.SimState, int]:
    """A 60° right facet (row j filled up to column x0 - ceil(j/2)) with rows j < m one site longer.

    *m* may be a tuple: rows j < m_i get one more site for each m_i (stacked layers, one kink
    at the top of each). Returns the state and the kink site K of the highest layer (the
    outermost site of row max(m) - 1).
    """
    tops = (m,) if isinstance(m, int) else tuple(m)
    s = lat.SimState.new(L)
    for j in range(L):
        imax = x0 - (j + 1) // 2 + sum(1 for t in tops if j < t)
        if imax < 0:
            break
        s.cells[j, : imax + 1] = lat.REST
        s.flags[j, : imax + 1] = lat.HEAP | (lat.BOTTOM if j == 0 else 0)
    s.next_injection = 10**9
    top = max(tops)
    k_site = (top - 1) * L + int(np.flatnonzero(s.cells[top - 1] & lat.REST).max())
    return s, k_site


def kink_trials(redistribution: str, p: float, n: int, seed0: int = 0) -> dict:
    """Capture statistics of *n* particles sliding onto an isolated kink (module docstring)."""
    params = SimParams(L=KINK_L, particles=1, p=p, redistribution=redistribution)
    nbr = prepare(params).nbr
    s0, k_site = kink_state()
    free = [k for k in range(6) if nbr[k, k_site] >= 0 and not s0.cells.flat[nbr[k, k_site]] & lat.REST]
    on_top = int(nbr[2, k_site])  # up-left of K: both lower neighbours are heap (old surface and K)
    row_above = KINK_M
    width = int(np.flatnonzero(s0.cells[row_above] & lat.REST).max())
    s0.counters[lat.C_INJECTED] = s0.n_particles() + 1
    direct = captured = 0
    for t in range(n):
        s = s0.copy()
        s.cells.flat[on_top] = 1 << 5  # moving down-right: enters K in step 0, collides in step 1
        advance(s, params, 2, seed=seed0 + t)
        direct += bool(s.cells.flat[on_top] & lat.REST)
        advance(s, params, 20_000, seed=seed0 + t, stop_when_done=True)
        captured += int(np.flatnonzero(s.cells[row_above] & lat.REST).max()) > width
    r = captured / n
    return {
        "redistribution": redistribution, "p": p, "trials": n, "free_neighbours_of_K": ",".join(map(str, free)),
        "direct": direct / n, "direct_ci95": 1.96 * math.sqrt(direct / n * (1 - direct / n) / n),
        "captured": r, "captured_ci95": 1.96 * math.sqrt(r * (1 - r) / n),
        "l_e_first_order": 1 / r if r > 0 else math.inf,
        "l_e_discrete": -1 / math.log(1 - r) if 0 < r < 1 else math.inf,
    }


def heap_configs(quick: bool) -> list[tuple[str, dict, int]]:
    """(name, SimParams overrides, samples) of the heap ensembles."""
    big, small = (2, 2) if quick else (16, 8)
    return [
        ("uniform-free (default)", {}, big),
        ("blind-walk", {"redistribution": "blind-walk"}, big),
        ("free-not-down", {"redistribution": "free-not-down"}, small),
        ("uniform-free, p=1", {"p": 1.0}, small),
        ("uniform-free, eta=0.005", {"eta": 0.005}, small),
        ("blind-walk, eta=0.002", {"redistribution": "blind-walk", "eta": 0.002}, small),
        ("blind-walk, eta=0.005", {"redistribution": "blind-walk", "eta": 0.005}, small),
        ("free-not-down, eta=0.005", {"redistribution": "free-not-down", "eta": 0.005}, small),
        # the wet blocking variant of docs/model.md rule 10 (sim.rules.WET_BLOCKING_RULES)
        ("contact, eta=0.002", {"wet_blocking": "contact", "eta": 0.002}, small),
        ("contact, eta=0.0005", {"wet_blocking": "contact", "eta": 0.0005}, small),
    ]


def run(quick: bool = False, n_jobs: int = 2) -> dict[str, pd.DataFrame]:
    """Both tables (see the module docstring)."""
    n_kink = 100 if quick else 1000
    kink = [kink_trials(rule, p, n_kink) for p in (1.0, 0.5) for rule in REDISTRIBUTION_RULES]
    L, N = (256, 20_000) if quick else (512, 80_000)
    rows, kinks = [], []
    for k, (name, kw, m) in enumerate(heap_configs(quick)):
        params = SimParams(L=L, particles=N, inject_every=8, **kw)
        ens = run_ensemble(params, n_samples=m, seed=2000 + k, backend="loky" if n_jobs != 1 else "sequential",
                           n_jobs=n_jobs, snapshot_at=(N // 4, N // 2, 3 * N // 4))
        row, kk, _ = analyse(name, ens)
        kinks.append(kk)
        row["redistribution"] = params.redistribution
        row["wet_blocking"] = params.wet_blocking
        rows.append(row)
    return {"kink": pd.DataFrame(kink), "heaps": pd.DataFrame(rows), "kinks": pd.concat(kinks, ignore_index=True)}


def main(argv: list[str] | None = None) -> int:
    """Run, print and optionally write the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer kink trials, L = 256, 20 000 particles, 2 samples")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", type=Path, default=None, help="write the tables as CSV here")
    args = ap.parse_args(argv)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 60)
    t0 = time.perf_counter()
    tables = run(quick=args.quick, n_jobs=args.jobs)

    def fmt(v: float) -> str:
        return f"{v:.4g}"

    print("== kink ==")
    print(tables["kink"].to_string(index=False, float_format=fmt))
    h = tables["heaps"]
    cols = ["method", "M", "time_s", "h_top", "l_e", "l_e_ci95_samples", "r", "theta_free_deg", "kink_A",
            "shift_rms_residual_max",
            "mean_hops", "mean_injection_waits", "mean_blocked", "rho0_slope_h_lt_100", "rho0_mean_h_gt_150",
            "all_completed"]
    print("\n== heaps ==")
    print(h[cols].to_string(index=False, float_format=fmt))
    wet = [c for c in ("method", "wet_c_prime", "wet_c_prime_ci95_samples", "wet_r", "wet_r_ci95_samples") if c in h]
    print("\n== wet, eq. (6) with gamma = sqrt 3 ==")
    print(h.loc[h["eta"] > 0, wet].to_string(index=False, float_format=fmt))
    k = tables["kinks"]
    for name in k.loc[k["method"].str.contains("eta"), "method"].unique():
        print(f"\n== rho0(h), {name} (every 4th 8-unit bin) ==")
        print(k.loc[k["method"] == name, ["h", "rho", "rho0", "rho_net"]].iloc[::4].T.to_string(header=False, float_format=fmt))
    if args.out is not None:
        from pileimg.io.tables import write_table

        for name, df in tables.items():
            write_table(df.astype({c: str for c in df.columns if df[c].dtype == object}), args.out / f"sim_variants_{name}.csv",
                        meta={"command": "benchmarks/sim_variants.py", "quick": args.quick})
    print(f"\n(total wall time {time.perf_counter() - t0:.1f} s; python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
