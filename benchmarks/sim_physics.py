"""What the reconstructed lattice-gas model gives, against the paper (Alonso & Herrmann 1996).

``python benchmarks/sim_physics.py [--quick] [--jobs J] [--out DIR]`` runs ensembles of
heaps and prints (and, with ``--out``, writes as CSV) the tables behind ``docs/simulator.md``:

``summary``
    Per parameter set: the dry fit of eq. (3) with gamma fixed at sqrt 3 (l_e with the fitter's
    95 % interval and a sample-to-sample one), the free dry fit (repose angle), the kink
    density fitted as rho = A / h (A = 1/r; paper: A = 3), the horizontal-shift residual of
    the time series, the wet fit of eq. (6) (c', r; paper 0.39, 0.35) and counters.
``kinks``
    rho(h) and rho_0(h) of every set, with the paper's 1/(r h) = 3/h beside them.
``shift``
    The horizontal shifts and residuals of the profiles at N/4, N/2, 3N/4 against the final one.

Sizes: full = the paper's L = 512, 80 000 particles, one every 8 steps; 16 samples for the dry
run and the two wet runs, 4 samples for each variation of s, p, g and of the other
reconstructed rules. ``--quick``: L = 256,
20 000 particles, 4 and 2 samples.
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

from pileimg.profiles import ProfileTable
from pileimg.runs.simulation import profile_table
from sim.ensembles import EnsembleResult, run_ensemble
from sim.measure import shift_collapse
from sim.params import SimParams

SQRT3 = math.sqrt(3.0)


def _configs(quick: bool) -> list[tuple[str, dict, int]]:
    big, small = (4, 2) if quick else (16, 4)
    return [
        ("dry (defaults)", {}, big),
        ("wet eta=0.002", {"eta": 0.002}, big),
        ("wet eta=0.005", {"eta": 0.005}, big),
        ("s=0, g_up=0 (confirmed rules only)", {"s": 0.0, "g_up": 0.0}, small),
        ("s=0.25", {"s": 0.25}, small),
        ("s=1", {"s": 1.0}, small),
        ("p=0.2", {"p": 0.2}, small),
        ("p=0.8", {"p": 0.8}, small),
        ("g=0.25", {"g": 0.25}, small),
        ("g=1", {"g": 1.0}, small),
        # the other reconstructed rules (docs/model.md rules 5, 6, 8, 11)
        ("redistribution=free-not-up", {"redistribution": "free-not-up"}, small),
        ("collision_table=none", {"collision_table": "none"}, small),
        ("no supported-rest join", {"supported_rest_joins_heap": False}, small),
        ("open side walls", {"side_walls": "open"}, small),
        # redistribution variants closer to the paper's wording (benchmarks/sim_variants.py has more)
        ("redistribution=blind-walk", {"redistribution": "blind-walk"}, small),
        ("redistribution=free-not-down", {"redistribution": "free-not-down"}, small),
    ]


def _student_ci(values: np.ndarray) -> float:
    from scipy import stats

    values = values[np.isfinite(values)]
    if values.size < 2:
        return float("nan")
    return float(2 * stats.t.ppf(0.975, values.size - 1) * values.std(ddof=1) / math.sqrt(values.size))


def _quiet_fit(table: ProfileTable, **kw):
    from pileimg.fit import fit_profiles

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fit = fit_profiles(table, units="lattice", **kw)
    return fit, sorted({str(w.message).split(":")[0] for w in caught})


def _apex_column_offset(ens: EnsembleResult) -> float:
    """Mean |column of the highest heap site - source column| (0 for one central heap)."""
    offs = []
    for s in ens.samples:
        heap = ((s.cells & 64) != 0) & ((s.flags & 1) != 0)
        tops = np.where(heap.any(axis=0), heap.shape[0] - 1 - np.argmax(heap[::-1], axis=0), -1)
        offs.append(abs(int(np.argmax(tops)) - heap.shape[1] // 2))
    return float(np.mean(offs))


def analyse(name: str, ens: EnsembleResult) -> tuple[dict, pd.DataFrame, pd.DataFrame]:
    """Summary row, kink table and shift table of one ensemble."""
    params = ens.params
    final = profile_table(ens.final_profiles())
    full = profile_table(ens.profiles())
    cpu = float(sum(s.wall_s for s in ens.samples))
    h_m = float(final.data.groupby(["sample", "side"])["h"].max().min())
    row: dict = {"method": name, "time_s": cpu, "L": params.L, "N": params.particles, "M": len(ens.samples),
                 "eta": params.eta, "s": params.s, "p": params.p, "g": params.g, "h_top": h_m,
                 "apex_offset_cols": _apex_column_offset(ens)}
    c = ens.counters()
    for key in ("injection_waits", "removed", "hops", "plate_stops", "free_stops", "blocked", "steps"):
        row[f"mean_{key}"] = float(c[key].mean())
    row["all_completed"] = bool(c["completed"].all())
    # dry fit, gamma fixed
    fit, notes = _quiet_fit(final, model="dry", gamma=SQRT3)
    le = fit.params["l_e"]
    row.update(l_e=le.value, l_e_ci95_fit=le.ci95[1] - le.ci95[0], r=fit.params["r"].value, dry_redchi=fit.redchi)
    per = _quiet_fit(final, model="dry", gamma=SQRT3, by="sample")[0]
    vals = np.array([f.params["l_e"].value for f in per.values()])
    row.update(l_e_sample_std=float(vals.std(ddof=1)) if vals.size > 1 else float("nan"), l_e_ci95_samples=_student_ci(vals))
    free, _ = _quiet_fit(final, model="dry")
    row.update(theta_free_deg=free.params["theta_deg"].value, theta_free_stderr=free.params["theta_deg"].stderr,
               l_e_free_gamma=free.params["l_e"].value, fit_warnings="; ".join(notes))
    # kinks: rho = A / h over the tail (4 <= h <= 0.8 h_top), least squares in rho
    kinks = ens.kinks(bin_width=8.0)
    kinks.insert(0, "method", name)
    kinks.insert(1, "time_s", cpu)
    kinks["rho_paper"] = 3.0 / kinks["h"]
    kinks["rho_from_l_e"] = le.value / kinks["h"]
    sel = kinks["rho"].notna() & (kinks["h"] >= 4.0) & (kinks["h"] <= 0.8 * h_m)
    inv_h = 1.0 / kinks.loc[sel, "h"].to_numpy()
    A = float(np.sum(kinks.loc[sel, "rho"].to_numpy() * inv_h) / np.sum(inv_h**2)) if sel.any() else float("nan")
    row.update(kink_A=A, kink_r=1.0 / A if A > 0 else float("nan"))
    # blocked surface density: slope for h < 100 (through 0) and level for h > 150
    lo = kinks["h"] < 100
    row["rho0_slope_h_lt_100"] = float(np.sum(kinks.loc[lo, "rho0"] * kinks.loc[lo, "h"]) / np.sum(kinks.loc[lo, "h"] ** 2))
    hi = (kinks["h"] > 150) & (kinks["h"] < 0.9 * h_m)
    row["rho0_mean_h_gt_150"] = float(kinks.loc[hi, "rho0"].mean()) if hi.any() else float("nan")
    # wet fit of eq. (6)
    if params.eta > 0:
        wet, wnotes = _quiet_fit(final, model="wet", gamma=SQRT3, eta=params.eta)
        cp, rr = wet.params["c_prime"], wet.params["r"]
        row.update(wet_c_prime=cp.value, wet_c_prime_lo=cp.ci95[0], wet_c_prime_hi=cp.ci95[1],
                   wet_r=rr.value, wet_r_lo=rr.ci95[0], wet_r_hi=rr.ci95[1], wet_warnings="; ".join(wnotes))
        per_wet = _quiet_fit(final, model="wet", gamma=SQRT3, eta=params.eta, by="sample")[0]
        cps = np.array([f.params["c_prime"].value for f in per_wet.values()])
        rs = np.array([f.params["r"].value for f in per_wet.values()])
        row.update(wet_c_prime_ci95_samples=_student_ci(cps), wet_r_ci95_samples=_student_ci(rs))
    # horizontal shift: tail heights shared by all times (below half the earliest apex height)
    shift = pd.DataFrame()
    if full.data["time"].nunique() > 1:
        first = full.data.loc[full.data["time"] == full.data["time"].min()]
        h_first = float(first.groupby(["sample", "side"])["h"].max().min())
        # time = step differs per sample: align on the snapshot index instead
        data = full.data.copy()
        rank = data.groupby("sample")["time"].rank(method="dense").astype(int)
        data["time"] = rank.astype(float)
        tab = ProfileTable(data, full.meta)
        shift = shift_collapse(tab, h_max=0.5 * h_first)
        shift.insert(0, "method", name)
        shift.insert(1, "time_s", cpu)
        shift = shift.rename(columns={"time": "snapshot"})  # 1, 2, 3 = N/4, N/2, 3N/4 against 4 = final
        shift["rms_unshifted"] = np.sqrt(shift["rms_residual"] ** 2 + shift["shift"] ** 2)  # RMS of x_t - x_ref
        row["shift_rms_residual_max"] = float(shift["rms_residual"].max())
        row["shift_h_max"] = 0.5 * h_first
    return row, kinks, shift


def write_csv_tables(tables: dict[str, pd.DataFrame], out: Path, prefix: str, command: str) -> None:
    """Write each non-empty table as ``out/<prefix>_<name>.csv`` (object columns as text)."""
    from pileimg.io.tables import write_table

    for name, df in tables.items():
        if len(df):
            write_table(df.astype({c: str for c in df.columns if df[c].dtype == object}), out / f"{prefix}_{name}.csv",
                        meta={"command": command})


def paper_table(summary: pd.DataFrame) -> pd.DataFrame:
    """The paper's numbers beside this reconstruction's (rows of ``summary`` named as in ``_configs``)."""
    by = summary.set_index("method")

    def pm(name: str, col: str, ci: str) -> str:
        if name not in by.index or col not in by or not np.isfinite(by.at[name, col]):
            return "–"
        half = by.at[name, ci] / 2 if ci in by and np.isfinite(by.at[name, ci]) else float("nan")
        return f"{by.at[name, col]:.3g} ± {half:.2g}"

    def val(name: str, col: str, fmt: str = "{:.3g}") -> str:
        return fmt.format(by.at[name, col]) if name in by.index and col in by and np.isfinite(by.at[name, col]) else "–"

    dry, w2, w5 = "dry (defaults)", "wet eta=0.002", "wet eta=0.005"
    rows = [
        ("repose angle, free dry fit", "60°", val(dry, "theta_free_deg", "{:.2f}°")),
        ("l_e, eq. (3) with γ = √3", "3 (r = 1/3)", pm(dry, "l_e", "l_e_ci95_samples")),
        ("kink density ρ = A/h", "A = 1/r = 3", val(dry, "kink_A")),
        ("profiles at N/4, N/2, 3N/4 vs final", "superpose by a shift", "RMS residual ≤ " + val(dry, "shift_rms_residual_max", "{:.2f}")),
        ("c′, eq. (6), η = 0.002", "0.39", pm(w2, "wet_c_prime", "wet_c_prime_ci95_samples")),
        ("r, eq. (6), η = 0.002", "0.35", pm(w2, "wet_r", "wet_r_ci95_samples")),
        ("c′, eq. (6), η = 0.005", "0.39", pm(w5, "wet_c_prime", "wet_c_prime_ci95_samples")),
        ("r, eq. (6), η = 0.005", "0.35", pm(w5, "wet_r", "wet_r_ci95_samples")),
        ("ρ0 slope for h < 100, η = 0.005", "∝ h (0.28 at h ≈ 100)", val(w5, "rho0_slope_h_lt_100", "{:.2g}")),
        ("ρ0 level for h > 150, η = 0.005", "≈ 0.28", val(w5, "rho0_mean_h_gt_150")),
    ]
    return pd.DataFrame(rows, columns=["quantity", "paper", "here (± = half the between-sample 95 % interval)"])


def run(quick: bool = False, n_jobs: int = 2, main_only: bool = False) -> dict[str, pd.DataFrame]:
    """All physics tables (see the module docstring); ``main_only``: the dry and the two wet sets only."""
    L, N = (256, 20_000) if quick else (512, 80_000)
    snaps = (N // 4, N // 2, 3 * N // 4)
    rows, kinks, shifts = [], [], []
    for k, (name, kw, m) in enumerate(_configs(quick)[: 3 if main_only else None]):
        params = SimParams(L=L, particles=N, inject_every=8, **kw)
        ens = run_ensemble(params, n_samples=m, seed=1000 + k, backend="loky" if n_jobs != 1 else "sequential",
                           n_jobs=n_jobs, snapshot_at=snaps)
        row, kk, sh = analyse(name, ens)
        rows.append(row)
        kinks.append(kk)
        shifts.append(sh)
    return {"summary": pd.DataFrame(rows), "paper": paper_table(pd.DataFrame(rows)), "kinks": pd.concat(kinks, ignore_index=True),
            "shift": pd.concat([s for s in shifts if len(s)], ignore_index=True)}


def main(argv: list[str] | None = None) -> int:
    """Run, print and optionally write the tables."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="L = 256, 20 000 particles, fewer samples")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", type=Path, default=None, help="write the tables as CSV here")
    ap.add_argument("--main-only", action="store_true", help="only the dry and the two wet sets (the paper table)")
    args = ap.parse_args(argv)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 60)
    pd.set_option("display.max_colwidth", 60)
    t0 = time.perf_counter()
    tables = run(quick=args.quick, n_jobs=args.jobs, main_only=args.main_only)
    print("== the paper against this reconstruction ==")
    print(tables["paper"].to_string(index=False))
    print()
    s = tables["summary"]
    cols = ["method", "M", "time_s", "h_top", "apex_offset_cols", "l_e", "l_e_ci95_fit", "l_e_ci95_samples", "r",
            "theta_free_deg", "kink_A", "kink_r", "shift_rms_residual_max", "mean_injection_waits", "mean_plate_stops", "all_completed"]
    print("== summary ==")
    print(s[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    wet_cols = [c for c in ("method", "wet_c_prime", "wet_c_prime_lo", "wet_c_prime_hi", "wet_c_prime_ci95_samples", "wet_r", "wet_r_lo", "wet_r_hi",
                           "wet_r_ci95_samples", "rho0_slope_h_lt_100", "rho0_mean_h_gt_150", "mean_blocked") if c in s]
    print("\n== wet ==")
    print(s.loc[s["eta"] > 0, wet_cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    k = tables["kinks"]
    print("\n== kinks (dry, every 5th bin) ==")
    print(k.loc[k["method"] == "dry (defaults)"].iloc[::5].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    for eta_name in ("wet eta=0.002", "wet eta=0.005"):
        print(f"\n== rho0 ({eta_name}, every 3rd bin) ==")
        print(k.loc[k["method"] == eta_name, ["h", "rho", "rho0", "rho_net", "n_rows"]].iloc[::3].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print("\n== shift ==")
    print(tables["shift"].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if args.out is not None:
        from pileimg.io.tables import write_table
        from pileimg.provenance import RunRecord

        record = RunRecord("benchmarks/sim_physics.py", {"quick": args.quick, "jobs": args.jobs, "main_only": args.main_only,
                           "configs": [{"name": n, **kw, "samples": m} for n, kw, m in _configs(args.quick)]}, seed=None)
        record.timer.timings["total"] = time.perf_counter() - t0
        for name, df in tables.items():
            write_table(df.astype({c: str for c in df.columns if df[c].dtype == object}), args.out / f"sim_physics_{name}.csv",
                        meta={"command": "benchmarks/sim_physics.py", "quick": args.quick})
            record.ran(name, f"table sim_physics_{name}.csv")
        record.extra["seeds"] = "config k uses root seed 1000 + k"
        record.write(args.out)
    print(f"\n(total wall time {time.perf_counter() - t0:.1f} s; python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
