"""Simulator benchmark: paper-size timing (fast vs dense), memory, scaling, and l_e error against CPU time.

Run ``python benchmarks/sim_bench.py`` (full, several minutes on one core) or
``python benchmarks/sim_bench.py --quick``. Every figure comes from the same run, on one core
(samples run one after another in this process).

Tables returned by :func:`run` (``pileimg bench`` writes them as CSV):

``paper_sample``
    L = 512, 80 000 particles, one every 8 steps (quick: 20 000). The fast kernel runs the
    whole sample. The dense reference is **timed on a prefix** of ``dense_steps`` steps that
    starts from the fast run's state half-way through (a grown heap), and **scaled per step**
    to the whole run (its cost per step does not depend on the heap); the fast kernel is
    timed on the same prefix too, and both prefixes must end in identical lattices.
``jit``
    Compile time of the kernels: a fresh process with an empty numba cache
    (``NUMBA_CACHE_DIR`` set to a new folder) runs a tiny sample (cold: compiles and writes
    the cache), then a second fresh process runs it again (warm: loads the cache). Import
    time of ``sim.engine`` is reported apart.
``memory``
    Measured in a fresh process: peak traced allocations (tracemalloc) of one paper-size
    sample, the state's array bytes, the growth of the process's peak RSS during the sample
    above the RSS after imports and JIT load (the peak is reset through
    ``/proc/self/clear_refs`` on Linux) and that peak RSS itself. Memory allocated inside numba
    kernels (NRT) is not seen by tracemalloc; the RSS growth includes it.
``scaling``
    CPU time of one sample against N (fixed L) and against L (fixed N).
``l_e_ci``
    Width of the 95 % interval of l_e (dry fit, gamma fixed at sqrt 3) against the total CPU
    time, as samples and particles grow. Two intervals: the fitter's (joint fit of all
    profiles, iid residuals assumed) and the sample-to-sample one (Student t over per-sample
    fits), which is the honest one since points of one profile are correlated.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import pandas as pd

from pileimg.runs.simulation import profile_table
from sim.checkpoint import run_resumable
from sim.ensembles import run_ensemble, sample_seeds
from sim.lattice import SimState
from sim.params import SimParams

SQRT3 = float(np.sqrt(3.0))


def _cpu_run(params: SimParams, seed: int, kernel: str = "fast") -> tuple[float, float, SimState]:
    w0, c0 = time.perf_counter(), time.process_time()
    out = run_resumable(params, seed=seed, kernel=kernel)
    return time.process_time() - c0, time.perf_counter() - w0, out.state


def paper_sample(quick: bool, repeats: int = 3) -> pd.DataFrame:
    """Fast kernel on a whole paper-size sample (fastest of ``repeats``); dense on a prefix, scaled per step."""
    from sim.engine import advance

    n = 20_000 if quick else 80_000
    params = SimParams(L=512, particles=n, inject_every=8)
    seed = sample_seeds(2024, 1)[0]
    _cpu_run(SimParams(L=32, particles=50, inject_every=8), seed)  # JIT load outside the timing
    runs = [_cpu_run(params, seed) for _ in range(repeats)]  # shared machine: report the fastest
    cpu, wall, final = min(runs, key=lambda r: r[0])
    cpus = sorted(r[0] for r in runs)
    total_steps = final.step
    # a grown heap half-way through, then the same prefix with both kernels
    mid = SimState.new(params.L)
    advance(mid, params, total_steps // 2, seed=seed, kernel="fast")
    dense_steps = 20 if quick else 100
    st_d, st_f = mid.copy(), mid.copy()
    c0 = time.process_time()
    advance(st_d, params, dense_steps, seed=seed, kernel="dense")
    dense_cpu = time.process_time() - c0
    c0 = time.process_time()
    advance(st_f, params, dense_steps, seed=seed, kernel="fast")
    fast_prefix_cpu = time.process_time() - c0
    identical = bool(np.array_equal(st_d.cells, st_f.cells) and np.array_equal(st_d.flags, st_f.flags))
    dense_total = dense_cpu / dense_steps * total_steps
    rows = [
        {"method": f"fast (fastest of {repeats}; all: {', '.join(f'{c:.2f}' for c in cpus)} s)", "L": 512, "N": n,
         "steps": total_steps, "time_s": cpu, "wall_s": wall,
         "us_per_step": cpu / total_steps * 1e6, "timed_steps": total_steps, "extrapolated": False,
         "speedup_vs_fast": 1.0, "prefix_identical": identical},
        {"method": "dense", "L": 512, "N": n, "steps": total_steps, "time_s": dense_total, "wall_s": float("nan"),
         "us_per_step": dense_cpu / dense_steps * 1e6, "timed_steps": dense_steps, "extrapolated": True,
         "speedup_vs_fast": dense_total / cpu, "prefix_identical": identical},
        {"method": "fast (same prefix)", "L": 512, "N": n, "steps": dense_steps, "time_s": fast_prefix_cpu, "wall_s": float("nan"),
         "us_per_step": fast_prefix_cpu / dense_steps * 1e6, "timed_steps": dense_steps, "extrapolated": False,
         "speedup_vs_fast": float("nan"), "prefix_identical": identical},
    ]
    return pd.DataFrame(rows)


_MEMORY_CHILD = """
import json, resource, sys, time, tracemalloc
from sim.checkpoint import run_resumable
from sim.ensembles import sample_seeds
from sim.params import SimParams
n = int(sys.argv[1])
seed = sample_seeds(2024, 1)[0]
run_resumable(SimParams(L=32, particles=50, inject_every=8), seed=seed)  # imports and JIT load
def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return int(line.split()[1])  # KiB
    return -1
try:  # reset the peak RSS (VmHWM) so that it measures the sample alone (Linux)
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
    reset = True
except OSError:
    reset = False
rss0 = status("VmRSS") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
tracemalloc.start()
t0 = time.process_time()
out = run_resumable(SimParams(L=512, particles=n, inject_every=8), seed=seed)
cpu = time.process_time() - t0
peak = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
rss1 = status("VmHWM") if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
st = out.state
print(json.dumps({"cpu": cpu, "peak": peak, "rss0_kib": rss0, "rss1_kib": rss1, "reset": reset,
                  "state": st.cells.nbytes + st.flags.nbytes + st.counters.nbytes}))
"""


_JIT_CHILD = """
import json, time
t0 = time.perf_counter()
from sim.engine import simulate
from sim.params import SimParams
t1 = time.perf_counter()
simulate(SimParams(L=32, particles=50, inject_every=8), seed=1)
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_simulate_s": t2 - t1}))
"""


def jit(quick: bool) -> pd.DataFrame:
    """Cold (empty cache) and warm compile time of the kernels, each in a fresh process."""
    import json
    import os
    import subprocess
    import tempfile

    rows = []
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("cold (empty cache)", "warm (cache written by the cold run)"):
            out = subprocess.run([sys.executable, "-c", _JIT_CHILD], env=env, capture_output=True, text=True, check=True)
            rows.append({"run": label, **json.loads(out.stdout.strip().splitlines()[-1])})
    return pd.DataFrame(rows)


def memory(quick: bool) -> pd.DataFrame:
    """Peak memory of one paper-size sample, measured in a fresh process."""
    import json
    import subprocess

    n = 20_000 if quick else 80_000
    out = subprocess.run([sys.executable, "-c", _MEMORY_CHILD, str(n)], capture_output=True, text=True, check=True)
    m = json.loads(out.stdout.strip().splitlines()[-1])
    return pd.DataFrame(
        [
            {"method": "tracemalloc peak", "time_s": m["cpu"], "memory_mb": m["peak"] / 2**20, "N": n},
            {"method": "state arrays (nbytes)", "time_s": m["cpu"], "memory_mb": m["state"] / 2**20, "N": n},
            {"method": "peak RSS growth" + ("" if m["reset"] else " (peak not resettable: lower bound)"), "time_s": m["cpu"],
             "memory_mb": (m["rss1_kib"] - m["rss0_kib"]) / 1024.0, "N": n},
            {"method": "process peak RSS (python, numpy, numba included)", "time_s": m["cpu"], "memory_mb": m["rss1_kib"] / 1024.0, "N": n},
        ]
    )


def _setup_s(params: SimParams) -> float:
    """CPU time of the per-(L, walls) tables, built once and cached by the engine."""
    from sim.engine import prepare

    t0 = time.process_time()
    prepare(params)
    return time.process_time() - t0


def scaling(quick: bool) -> pd.DataFrame:
    """CPU time of one sample against N (L = 512) and against L (N fixed); table setup apart."""
    seed = sample_seeds(7, 1)[0]
    _cpu_run(SimParams(L=32, particles=50, inject_every=8), seed)  # JIT load outside the timing
    rows = []
    ns = (2_500, 5_000, 10_000, 20_000) if quick else (5_000, 10_000, 20_000, 40_000, 80_000)
    for n in ns:
        params = SimParams(L=512, particles=n, inject_every=8)
        setup = _setup_s(params)
        cpu, wall, st = _cpu_run(params, seed)
        rows.append({"method": "fast, vary N", "L": 512, "N": n, "steps": st.step, "setup_s": setup, "time_s": cpu, "us_per_step": cpu / st.step * 1e6})
    n_fixed = 4_000
    for L in ((128, 256, 512) if quick else (128, 256, 512, 1024)):
        params = SimParams(L=L, particles=n_fixed, inject_every=8)
        setup = _setup_s(params)
        cpu, wall, st = _cpu_run(params, seed)
        rows.append({"method": "fast, vary L", "L": L, "N": n_fixed, "steps": st.step, "setup_s": setup, "time_s": cpu, "us_per_step": cpu / st.step * 1e6})
    df = pd.DataFrame(rows)
    # local exponents: d ln t / d ln N and d ln t / d ln L
    for m, col in (("fast, vary N", "N"), ("fast, vary L", "L")):
        sel = df["method"] == m
        t, v = df.loc[sel, "time_s"].to_numpy(), df.loc[sel, col].to_numpy(float)
        df.loc[sel, "exponent"] = np.r_[np.nan, np.diff(np.log(t)) / np.diff(np.log(v))]
    return df


def _ci_width(table, by_sample: bool) -> float:
    from scipy import stats

    from pileimg.fit import fit_profiles

    if not by_sample:
        f = fit_profiles(table, model="dry", units="lattice", gamma=SQRT3)
        lo, hi = f.params["l_e"].ci95
        return float(hi - lo)
    fits = fit_profiles(table, model="dry", units="lattice", gamma=SQRT3, by="sample")
    vals = np.array([f.params["l_e"].value for f in fits.values()])
    if vals.size < 2:
        return float("nan")
    return float(2 * stats.t.ppf(0.975, vals.size - 1) * vals.std(ddof=1) / np.sqrt(vals.size))


def l_e_ci(quick: bool) -> pd.DataFrame:
    """CI width of l_e against total CPU time, growing samples and particles."""
    from pileimg.fit import fit_profiles

    ns = (2_500, 5_000, 10_000) if quick else (10_000, 20_000, 40_000, 80_000)
    ms = (2, 4) if quick else (2, 4, 8, 16)
    rows = []
    for n in ns:
        params = SimParams(L=512, particles=n, inject_every=8)
        ens = run_ensemble(params, n_samples=max(ms), seed=11, backend="sequential")
        table = profile_table(ens.final_profiles())
        for m in ms:
            keep = [str(k) for k in range(m)]
            sub = type(table)(table.data[table.data["sample"].isin(keep)].reset_index(drop=True), table.meta)
            cpu = float(sum(s.wall_s for s in ens.samples[:m]))  # one core, one sample at a time
            f = fit_profiles(sub, model="dry", units="lattice", gamma=SQRT3)
            rows.append(
                {
                    "method": f"N={n} M={m}",
                    "N": n,
                    "M": m,
                    "time_s": cpu,
                    "l_e": f.params["l_e"].value,
                    "ci95_width_fit": _ci_width(sub, by_sample=False),
                    "ci95_width_samples": _ci_width(sub, by_sample=True),
                }
            )
    return pd.DataFrame(rows)


TABLES = {"paper_sample": paper_sample, "jit": jit, "memory": memory, "scaling": scaling, "l_e_ci": l_e_ci}


def run(quick: bool = False, only: tuple[str, ...] = ()) -> dict[str, pd.DataFrame]:
    """The simulator benchmark tables (see the module docstring); ``only`` picks some by name."""
    unknown = sorted(set(only) - set(TABLES))
    if unknown:
        raise SystemExit(f"unknown table(s): {', '.join(unknown)} (choose from {', '.join(TABLES)})")
    return {name: fn(quick) for name, fn in TABLES.items() if not only or name in only}


def main(argv: list[str] | None = None) -> int:
    """Print every table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smaller sizes (about a minute)")
    ap.add_argument("--only", default="", help="comma-separated table names (default: all)")
    args = ap.parse_args(argv)
    pd.set_option("display.width", 200)
    pd.set_option("display.max_columns", 20)
    t0 = time.perf_counter()
    tables = run(quick=args.quick, only=tuple(t for t in args.only.split(",") if t))
    for name, df in tables.items():
        print(f"\n== {name} ==")
        print(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print(f"\n(total wall time {time.perf_counter() - t0:.1f} s; python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
