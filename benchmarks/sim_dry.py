"""The dry tail length l_e: candidate explanations of 2.26 against the paper's 3, measured.

``python benchmarks/sim_dry.py [--quick] [--jobs J] [--out DIR]`` prints (and writes as CSV)

``two_kinks``
    Neighbouring kinks. A 60° right facet carrying two stacked layers whose tops (kinks K1,
    K2) are ``d`` rows apart (``benchmarks/sim_variants.kink_state`` with two layers); one
    particle slides onto K1, ``--trials`` times, p = 1 (no reflection at the plate). Measured:
    capture at K1, capture at K2, passing both. Independent kinks predict passing both with
    (1 - r)^2, r the capture of one isolated kink (measured alongside, same trials).
``heaps``
    Paper-size heaps (L = 512, one every 8 steps unless stated) for each candidate:
    the heap size (80 000 particles, the caption, against 37 500, i.e. the text's "typically
    3×10^5 time steps" at one particle per 8 steps), slower injection (one per 16 and 32
    steps), the source lower in the box (``source_drop``), the plate rule at the foot
    (p = 1, p = 0.1), and, on the default heaps, the fit without the foot (``hmin``) or
    without the apex (rows within 40 of the top dropped). l_e is eq. (3) with gamma = sqrt 3
    (``pileimg.fit`` as in ``benchmarks/sim_physics.py``), ± = 95 % Student interval
    between per-sample fits. Beside each: the theory of independent kinks with the measured
    isolated-kink capture r at that p (``l_e = -1/ln(1 - r)``) and the paper's first order
    ``1/r``.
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

from sim_physics import SQRT3, _quiet_fit, _student_ci, analyse, write_csv_tables  # noqa: E402
from sim_variants import kink_state, kink_trials  # noqa: E402

from pileimg.profiles import ProfileTable  # noqa: E402
from pileimg.runs.simulation import profile_table  # noqa: E402
from sim import lattice as lat  # noqa: E402
from sim.engine import advance, prepare  # noqa: E402
from sim.ensembles import run_ensemble  # noqa: E402
from sim.params import SimParams  # noqa: E402

M2 = 12  # top row of the lower layer (K2 is its outermost site)


def two_kink_trials(d: int, n: int, *, p: float = 1.0, seed0: int = 0) -> dict:
    """Capture at two stacked kinks d rows apart (module docstring)."""
    params = SimParams(L=64, particles=1, p=p)
    nbr = prepare(params).nbr
    m1 = M2 + d
    s0, k1 = kink_state(m=(m1, M2))
    width = {row: int(np.flatnonzero(s0.cells[row] & lat.REST).max()) for row in (m1, M2)}
    start = int(nbr[2, k1])
    s0.counters[lat.C_INJECTED] = s0.n_particles() + 1
    at1 = at2 = 0
    for t in range(n):
        s = s0.copy()
        s.cells.flat[start] = 1 << 5  # moving down-right onto K1
        advance(s, params, 20_000, seed=seed0 + t, stop_when_done=True)
        grew1 = int(np.flatnonzero(s.cells[m1] & lat.REST).max()) > width[m1]
        grew2 = int(np.flatnonzero(s.cells[M2] & lat.REST).max()) > width[M2]
        at1 += grew1
        at2 += grew2 and not grew1
    both = (n - at1 - at2) / n
    return {"d_rows": d, "trials": n, "p": p, "captured_K1": at1 / n, "captured_K2": at2 / n,
            "passed_both": both, "passed_both_ci95": 1.96 * math.sqrt(both * (1 - both) / n)}


def heap_configs(quick: bool) -> list[tuple[str, dict, int, dict]]:
    """(name, SimParams overrides, samples, fit options) of the heap ensembles."""
    m8, m4 = (2, 2) if quick else (8, 4)
    n = 20_000 if quick else 80_000
    return [
        ("default (80 000 particles)", {"particles": n}, m8, {}),
        ("37 500 particles (3e5 steps)", {"particles": n * 15 // 32}, m8, {}),
        ("one per 16 steps", {"particles": n, "inject_every": 16}, m4, {}),
        ("one per 32 steps", {"particles": n, "inject_every": 32}, m4, {}),
        ("source 100 rows lower", {"particles": n, "source_drop": 100 if not quick else 40}, m8, {}),
        ("plate p = 1", {"particles": n, "p": 1.0}, m8, {}),
        ("plate p = 0.1", {"particles": n, "p": 0.1}, m8, {}),
    ]


def _trim_apex(table: ProfileTable, rows: float) -> ProfileTable:
    d = table.data
    top = d.groupby(["sample", "time", "side"])["h"].transform("max")
    return ProfileTable(d.loc[d["h"] <= top - rows * math.sqrt(3) / 2].reset_index(drop=True), table.meta)


def _l_e(table: ProfileTable, **kw) -> tuple[float, float]:
    fit = _quiet_fit(table, model="dry", gamma=SQRT3, **kw)[0]
    per = _quiet_fit(table, model="dry", gamma=SQRT3, by="sample", **kw)[0]
    vals = np.array([f.params["l_e"].value for f in per.values()])
    return float(fit.params["l_e"].value), _student_ci(vals)


def run(quick: bool = False, n_jobs: int = 2, trials: int = 600) -> dict[str, pd.DataFrame]:
    """Both tables (see the module docstring)."""
    n = 100 if quick else trials
    single = {p: kink_trials("uniform-free", p, n) for p in (1.0, 0.5, 0.1)}
    kinks = []
    for d in (2, 4, 8, 16):
        row = two_kink_trials(d, n)
        r = single[1.0]["captured"]
        row.update(r_isolated=r, independent_prediction=(1 - r) ** 2)
        kinks.append(row)
        print(f"two kinks d = {d}: passed both {row['passed_both']:.3f} ± {row['passed_both_ci95']:.3f} "
              f"(independent: {(1 - r) ** 2:.3f})", flush=True)
    L = 256 if quick else 512
    rows = []
    for k, (name, kw, m, _fit_kw) in enumerate(heap_configs(quick)):
        params = SimParams(L=L, **kw)
        ens = run_ensemble(params, n_samples=m, seed=3000 + k, backend="loky" if n_jobs != 1 else "sequential",
                           n_jobs=n_jobs, snapshot_at=(params.particles // 4, params.particles // 2, 3 * params.particles // 4))
        row, _kk, _ = analyse(name, ens)
        r = single.get(params.p, {}).get("captured", math.nan)
        row.update(inject_every=params.inject_every, source_drop=params.source_drop, p=params.p, r_isolated_kink=r,
                   l_e_theory_independent_kinks=-1 / math.log(1 - r) if 0 < r < 1 else math.nan,
                   l_e_first_order=1 / r if r > 0 else math.nan)
        rows.append(row)
        print(f"{name}: l_e = {row['l_e']:.3f} ± {row['l_e_ci95_samples'] / 2:.3f}, theta {row['theta_free_deg']:.2f}, "
              f"shift {row.get('shift_rms_residual_max', math.nan):.3f}", flush=True)
        if k == 0:  # the fit conventions, on the default heaps: no foot, no apex
            final = profile_table(ens.final_profiles())
            for label, table, extra in (("default, fit h >= 10 (no foot)", final, {"hmin": 10.0}),
                                        ("default, fit without the top 40 rows (no apex)", _trim_apex(final, 40), {}),
                                        ("default, fit h >= 10 and without the top 40 rows", _trim_apex(final, 40), {"hmin": 10.0})):
                le, ci = _l_e(table, **extra)
                rows.append({**{c: row[c] for c in ("L", "N", "M", "p", "inject_every", "source_drop", "r_isolated_kink",
                                                     "l_e_theory_independent_kinks", "l_e_first_order")},
                             "method": label, "l_e": le, "l_e_ci95_samples": ci, "theta_free_deg": row["theta_free_deg"]})
                print(f"{label}: l_e = {le:.3f} ± {ci / 2:.3f}", flush=True)
    single_df = pd.DataFrame(list(single.values()))
    return {"isolated_kink": single_df, "two_kinks": pd.DataFrame(kinks), "heaps": pd.DataFrame(rows)}


def main(argv: list[str] | None = None) -> int:
    """Run, print and optionally write the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="L = 256, 20 000 particles, 2 samples, 100 trials")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--trials", type=int, default=600, help="kink trials per configuration (default 600)")
    ap.add_argument("--out", type=Path, default=None, help="write the tables as CSV here")
    args = ap.parse_args(argv)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 40)
    t0 = time.perf_counter()
    tables = run(quick=args.quick, n_jobs=args.jobs, trials=args.trials)
    cols = {"heaps": ["method", "M", "N", "inject_every", "source_drop", "p", "l_e", "l_e_ci95_samples", "theta_free_deg",
                      "shift_rms_residual_max", "r_isolated_kink", "l_e_theory_independent_kinks", "l_e_first_order", "time_s"]}
    for name, df in tables.items():
        print(f"\n== {name} ==")
        show = df[[c for c in cols.get(name, df.columns) if c in df]]
        print(show.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if args.out is not None:
        write_csv_tables(tables, args.out, "sim_dry", "benchmarks/sim_dry.py " + " ".join(argv or sys.argv[1:]))
    print(f"\n(total wall time {time.perf_counter() - t0:.1f} s; python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
