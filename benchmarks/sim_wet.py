"""Wet blocking rules against the paper: one constant fitted on c' = 0.39 at eta = 0.002, the rest predicted.

``python benchmarks/sim_wet.py [--quick] [--jobs J] [--out DIR] [--rules a,b] [--kappa rule=value,...]``

For every event rule of ``sim.rules.WET_BLOCKING_RULES`` (``"collision"``, ``"contact"``,
``"contact-mark"``, ``"hop"``; ``"landing"`` has no constant and is measured as it is):

1. **Calibration.** The rule's one constant kappa (event probability kappa * eta) is fixed on
   one paper number, c' = 0.39 of eq. (6) at eta = 0.002, by bracketing and bisection in
   log kappa on small ensembles (``--cal-samples``, default 4, paper size). ``--kappa`` skips
   the search for the rules it names.
2. **Prediction.** With that kappa, 16 samples of paper size (L = 512, 80 000 particles, one
   every 8 steps) at eta = 0.002 and 0.005, with snapshots at N/4, N/2, 3N/4. Measured with
   ``benchmarks/sim_physics.analyse`` (the same fits: eq. (6) with gamma = sqrt 3 through
   ``pileimg.fit``, joint and per sample), plus the blocked surface density rho0 per sample.
   Against the paper: c' = 0.39 at eta = 0.005, r = 0.35 at both, rho0 ∝ h below h = 100 and
   about 0.28 above, theta > 60 deg, profiles that superpose by a horizontal shift.
   Intervals are 95 % Student intervals between samples.

Tables: ``calibration`` (every kappa tried), ``summary`` (one row per rule and eta, with the
verdict columns), ``kinks`` (rho(h), rho0(h) per rule and eta). ``--out DIR`` writes them as CSV
and draws ``wet_delta_<rule>.png`` (delta(h) against eq. (6) at the paper's and the fitted
constants) and ``wet_rho0_<rule>.png`` (rho0(h)) like the paper's Figs. 3 and 4.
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

from pileimg.errors import InputError  # noqa: E402
from pileimg.runs.simulation import profile_table  # noqa: E402
from sim.ensembles import EnsembleResult, run_ensemble  # noqa: E402
from sim.measure import ROW_HEIGHT  # noqa: E402
from sim.params import SimParams  # noqa: E402

# rho0_slope: "rho0 ∝ h below h ≈ 100, then ≈ 0.28" read as rho0 = 0.28 h / 100 below h = 100
PAPER = {"c_prime": 0.39, "r": 0.35, "rho0_level": 0.28, "rho0_slope": 0.0028}
START_KAPPA = {"collision": 10.0, "contact": 0.3, "contact-mark": 1.0, "hop": 16.0}
# root seeds by rule, so that a rule's numbers do not depend on which other rules run
RULE_INDEX = {"landing": 0, "collision": 1, "contact": 2, "contact-mark": 3, "hop": 4}


def _ensemble(params: SimParams, m: int, seed: int, n_jobs: int, snaps: tuple[int, ...] = ()) -> EnsembleResult:
    return run_ensemble(params, n_samples=m, seed=seed, backend="loky" if n_jobs != 1 else "sequential",
                        n_jobs=n_jobs, snapshot_at=snaps)


def wet_c_prime(ens: EnsembleResult) -> float:
    """c' of the joint eq.-(6) fit (gamma = sqrt 3) of the final profiles; nan if the fit fails."""
    try:
        fit, _ = _quiet_fit(profile_table(ens.final_profiles()), model="wet", gamma=SQRT3, eta=ens.params.eta)
    except Exception:  # an overhanging heap has no eq.-(6) profile
        return math.nan
    return float(fit.params["c_prime"].value)


def rho0_per_sample(ens: EnsembleResult) -> pd.DataFrame:
    """Blocked fraction of the outermost particles per unit height, per sample: slope below h = 100, level above 150."""
    rows = []
    for k, surf in enumerate(ens.surfaces()):
        h = np.concatenate([surf.h, surf.h])
        b = np.concatenate([surf.blocked_right, surf.blocked_left]).astype(float) / ROW_HEIGHT
        h_m = float(surf.h.max())
        lo = h < 100
        hi = (h > 150) & (h < 0.9 * h_m)
        rows.append({"sample": k, "rho0_slope_h_lt_100": float(np.sum(b[lo] * h[lo]) / np.sum(h[lo] ** 2)),
                     "rho0_level_h_gt_150": float(b[hi].mean()) if hi.any() else math.nan})
    return pd.DataFrame(rows)


def calibrate(rule: str, *, L: int, N: int, m: int, n_jobs: int, seed: int, start: float,
              steps: int = 3) -> tuple[float, list[dict]]:
    """kappa with c'(eta = 0.002) = 0.39: bracket by factors of 4, then ``steps`` geometric bisections."""
    eta = 0.002
    tried: list[dict] = []

    def c_of(kappa: float) -> float:
        t0 = time.perf_counter()
        params = SimParams(L=L, particles=N, inject_every=8, eta=eta, wet_blocking=rule, wet_kappa=kappa)
        ens = _ensemble(params, m, seed, n_jobs)
        cp = wet_c_prime(ens)
        theta = math.nan
        try:
            theta = float(_quiet_fit(profile_table(ens.final_profiles()), model="dry")[0].params["theta_deg"].value)
        except Exception:
            pass
        done = bool(ens.counters()["completed"].all())
        tried.append({"rule": rule, "kappa": kappa, "eta_event": kappa * eta, "M": m, "c_prime": cp,
                      "theta_free_deg": theta, "all_completed": done, "wall_s": time.perf_counter() - t0})
        print(f"  {rule}: kappa = {kappa:.4g} -> c' = {cp:.4g} (theta {theta:.2f}, completed {done})", flush=True)
        # an overhanging heap (no fit) or an unfinished run counts as too strong
        return cp if math.isfinite(cp) and done else math.inf

    kmax = 1.0 / eta
    lo = hi = None
    k = min(start, kmax)
    for _ in range(6):
        c = c_of(k)
        if c < PAPER["c_prime"]:
            lo = (k, c)
        else:
            hi = (k, c)
        if lo is not None and hi is not None:
            break
        nxt = min(4 * k, kmax) if hi is None else k / 4
        if nxt == k:
            break
        k = nxt
    if lo is None or hi is None:
        return (lo or hi)[0], tried  # no bracket: the rule cannot reach the target in range
    for _ in range(steps):
        k = math.sqrt(lo[0] * hi[0])
        c = c_of(k)
        if c < PAPER["c_prime"]:
            lo = (k, c)
        else:
            hi = (k, c)
    if math.isfinite(hi[1]) and hi[1] > lo[1]:  # log-linear interpolation between the bracket
        w = (PAPER["c_prime"] - lo[1]) / (hi[1] - lo[1])
        return float(math.exp(math.log(lo[0]) + w * (math.log(hi[0]) - math.log(lo[0])))), tried
    return float(math.sqrt(lo[0] * hi[0])), tried


def predict(rule: str, kappa: float, *, L: int, N: int, m: int, n_jobs: int, seed: int) -> tuple[list[dict], list[pd.DataFrame], dict]:
    """Paper-size ensembles at eta = 0.002 and 0.005 with the calibrated kappa."""
    rows, kinks, ens_of = [], [], {}
    for j, eta in enumerate((0.002, 0.005)):
        params = SimParams(L=L, particles=N, inject_every=8, eta=eta, wet_blocking=rule, wet_kappa=kappa)
        name = f"{rule} kappa={kappa:.4g} eta={eta}"
        ens = _ensemble(params, m, seed + j, n_jobs, snaps=(N // 4, N // 2, 3 * N // 4))
        try:
            row, kk, _shift = analyse(name, ens)
        except Exception as exc:  # e.g. an overhanging heap that eq. (3)/(6) cannot fit
            row, kk = {"method": name, "M": m, "eta": eta, "analysis_error": str(exc)[:120]}, ens.kinks(bin_width=8.0)
            kk.insert(0, "method", name)
        per = rho0_per_sample(ens)
        row.update(rule=rule, kappa=kappa, eta=eta,
                   rho0_level=float(per["rho0_level_h_gt_150"].mean()),
                   rho0_level_ci95=_student_ci(per["rho0_level_h_gt_150"].to_numpy()),
                   rho0_slope=float(per["rho0_slope_h_lt_100"].mean()),
                   rho0_slope_ci95=_student_ci(per["rho0_slope_h_lt_100"].to_numpy()))
        rows.append(row)
        kk["rule"], kk["eta"] = rule, eta
        kinks.append(kk)
        ens_of[eta] = ens
    return rows, kinks, ens_of


def verdict(row: dict) -> str:
    """Which predictions agree with the paper within the between-sample 95 % interval."""
    def within(value: float, half: float, target: float) -> bool:
        return bool(np.isfinite(value) and np.isfinite(half) and abs(value - target) <= half / 2)

    checks = {
        "c'": within(row.get("wet_c_prime", math.nan), row.get("wet_c_prime_ci95_samples", math.nan), PAPER["c_prime"]),
        "r": within(row.get("wet_r", math.nan), row.get("wet_r_ci95_samples", math.nan), PAPER["r"]),
        "rho0 slope": within(row["rho0_slope"], row["rho0_slope_ci95"], PAPER["rho0_slope"]),
        "rho0 level": within(row["rho0_level"], row["rho0_level_ci95"], PAPER["rho0_level"]),
        "theta>60": bool(row.get("theta_free_deg", math.nan) > 60.0),
        "shift": bool(row.get("shift_rms_residual_max", math.inf) < 0.5),
    }
    return ", ".join(f"{k} {'yes' if v else 'no'}" for k, v in checks.items())


def _delta_curves(ens: EnsembleResult, fit_c: float, fit_r: float) -> tuple[pd.DataFrame, dict[str, tuple[np.ndarray, np.ndarray]], float]:
    from pileimg.average import deviation_profile
    from pileimg.profiles import profile_labels

    final = profile_table(ens.final_profiles())
    dry, _ = _quiet_fit(final, model="dry", gamma=SQRT3)  # h_m per profile as in `pileimg simulate` (pileimg/runs/simulation.py)
    df = final.data
    h_m = np.array([dry.h_m.get(label, math.nan) for label in profile_labels(df)])
    ok = np.isfinite(h_m)
    dev = deviation_profile(df["h"].to_numpy(float)[ok], df["x"].to_numpy(float)[ok], gamma=SQRT3, h_m=h_m[ok], bin_width=8.0)
    hm = float(np.median(h_m[ok]))
    hh = np.linspace(1.0, dev["h"].max(), 200)
    eta = ens.params.eta

    def eq6(cp: float, r: float) -> np.ndarray:
        c = SQRT3 / 2 * cp * eta
        return -(hm - hh) / SQRT3 * c * (hh + hm) + np.log(hm / hh) / r

    curves = {f"η = {eta}: eq. (6), paper c' = {PAPER['c_prime']}, r = {PAPER['r']}": (hh, eq6(PAPER["c_prime"], PAPER["r"])),
              f"η = {eta}: eq. (6), fitted c' = {fit_c:.3g}, r = {fit_r:.3g}": (hh, eq6(fit_c, fit_r))}
    return dev, curves, hm


def draw(out: Path, rule: str, ens_of: dict, rows: list[dict]) -> list[Path]:
    """delta(h) against eq. (6) and rho0(h), one PNG each per rule (both eta on one figure)."""
    from pileimg import plots

    written = []
    fig_axes = {}
    for kind in ("delta", "rho0"):
        ax = plots.new_axes(figsize=(6.0, 4.5))
        fig_axes[kind] = ax
    for row in rows:
        ens = ens_of[row["eta"]]
        if np.isfinite(row.get("wet_c_prime", math.nan)):
            try:
                dev, curves, _hm = _delta_curves(ens, row["wet_c_prime"], row["wet_r"])
            except InputError as exc:
                print(f"  no delta(h) figure for eta = {row['eta']}: {exc}", flush=True)
            else:
                plots.plot_deviation_models(dev, curves, label=f"simulated, η = {row['eta']}", ax=fig_axes["delta"])
        kk = ens.kinks(bin_width=8.0)
        plots.plot_blocked_density(kk["h"].to_numpy(), kk["rho0"].to_numpy(), label=f"η = {row['eta']}",
                                   level=PAPER["rho0_level"], ax=fig_axes["rho0"])
    for kind, ax in fig_axes.items():
        ax.set_title(f"wet_blocking = {rule!r}, κ = {rows[0]['kappa']:.3g}", fontsize="medium")
        path = out / f"wet_{kind}_{rule}.png"
        from pileimg.io.atomic import write_bytes_atomic

        write_bytes_atomic(path, plots.figure_png(ax))
        written.append(path)
    return written


def run(quick: bool = False, n_jobs: int = 2, rules: tuple[str, ...] = ("collision", "contact", "contact-mark", "hop"),
        kappas: dict[str, float] | None = None, cal_samples: int = 4, samples: int = 16, out: Path | None = None) -> dict[str, pd.DataFrame]:
    """Calibrate and predict every rule (see the module docstring)."""
    L, N = (256, 20_000) if quick else (512, 80_000)
    m = 2 if quick else samples
    kappas = dict(kappas or {})
    cal_rows, rows, kinks = [], [], []
    for rule in rules:
        i = RULE_INDEX[rule]
        if rule == "landing":
            kappa = 1.0
        elif rule in kappas:
            kappa = kappas[rule]
        else:
            kappa, tried = calibrate(rule, L=L, N=N, m=2 if quick else cal_samples, n_jobs=n_jobs,
                                     seed=5000 + 10 * i, start=START_KAPPA.get(rule, 1.0), steps=1 if quick else 3)
            cal_rows += tried
            print(f"{rule}: calibrated kappa = {kappa:.4g}", flush=True)
        r_rows, r_kinks, ens_of = predict(rule, kappa, L=L, N=N, m=m, n_jobs=n_jobs, seed=7000 + 10 * i)
        for row in r_rows:
            row["verdict"] = verdict(row)
            print(f"  {row['method']}: c' = {row.get('wet_c_prime', math.nan):.4g} ± {row.get('wet_c_prime_ci95_samples', math.nan) / 2:.3g}, "
                  f"r = {row.get('wet_r', math.nan):.4g} ± {row.get('wet_r_ci95_samples', math.nan) / 2:.3g}, "
                  f"rho0 level {row['rho0_level']:.3g} ± {row['rho0_level_ci95'] / 2:.3g}, theta {row.get('theta_free_deg', math.nan):.2f}"
                  f" -> {row['verdict']}", flush=True)
        rows += r_rows
        kinks += r_kinks
        if out is not None:
            draw(out, rule, ens_of, r_rows)
    return {"calibration": pd.DataFrame(cal_rows), "summary": pd.DataFrame(rows),
            "kinks": pd.concat(kinks, ignore_index=True) if kinks else pd.DataFrame()}


def main(argv: list[str] | None = None) -> int:
    """Run, print and optionally write the tables and figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="L = 256, 20 000 particles, 2 samples")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--out", type=Path, default=None, help="write the tables (CSV) and figures (PNG) here")
    ap.add_argument("--rules", default="landing,collision,contact,contact-mark,hop", help="comma-separated rule names")
    ap.add_argument("--kappa", default="", help="skip the calibration: rule=kappa,... ")
    ap.add_argument("--cal-samples", type=int, default=4, help="samples per calibration point (default 4)")
    ap.add_argument("--samples", type=int, default=16, help="samples per prediction (default 16)")
    args = ap.parse_args(argv)
    kappas = {k: float(v) for k, v in (item.split("=") for item in args.kappa.split(",") if item)}
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 40)
    t0 = time.perf_counter()
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
    tables = run(quick=args.quick, n_jobs=args.jobs, rules=tuple(r for r in args.rules.split(",") if r),
                 kappas=kappas, cal_samples=args.cal_samples, samples=args.samples, out=args.out)
    print("\n== calibration ==")
    print(tables["calibration"].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    cols = [c for c in ("method", "M", "wet_c_prime", "wet_c_prime_ci95_samples", "wet_r", "wet_r_ci95_samples",
                        "rho0_slope", "rho0_slope_ci95", "rho0_level", "rho0_level_ci95", "theta_free_deg",
                        "shift_rms_residual_max", "l_e", "mean_blocked", "mean_injection_waits", "all_completed", "verdict")
            if c in tables["summary"]]
    print("\n== summary (ci95 = full width of the between-sample 95 % interval) ==")
    print(tables["summary"][cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if args.out is not None:
        write_csv_tables(tables, args.out, "sim_wet", "benchmarks/sim_wet.py " + " ".join(argv or sys.argv[1:]))
    print(f"\n(total wall time {time.perf_counter() - t0:.1f} s; python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
