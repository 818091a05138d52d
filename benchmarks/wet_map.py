"""Map of the wet blocking rules against heap size, and the pre-registered test of issue 17.

``nice -n 10 python benchmarks/wet_map.py --out DIR [--sizes 5000,...] [--rules a,b] [--samples 16]``

For every heap size N (default 5 000, 10 000, 20 000, 40 000, 80 000 particles; L = 512, one
particle every 8 steps) and every wet rule of ``sim.rules.WET_BLOCKING_RULES``:

1. **Calibration** (event rules only). The rule's constant kappa is fixed on one number,
   c' = 0.39 of eq. (6) (gamma = sqrt 3, whole heap, joint fit of all final profiles) at
   eta = 0.002, at that N: start at the paper-size kappa of ``docs/simulator.md``, bracket by
   factors of 2, three geometric bisections, 8 samples per point, log-linear interpolation
   between the final bracket. A heap without an eq.-(6) fit, or one that hits the step cap,
   counts as "too strong". ``"landing"`` has no constant.
2. **Cell.** With that kappa, 16 samples at eta = 0.002 and at eta = 0.005, measured per
   sample (the sample's two sides fitted jointly, one offset each) and jointly:
   c' and r of eq. (6) over the whole heap, over h <= 100 and over h <= 150; the free dry fit's
   angle theta; the blocked surface density rho0 (blocked fraction of each row's outermost
   particle, per unit height): its slope through 0 below h = 100 and its mean over
   100 < h < 0.9 h_m (and over 150 < h < 0.9 h_m); and, not part of the test, the density that
   eq. (4) uses, ``rho0_eff`` (the mean amount by which a row step falls short of 1/2, i.e. by
   which a row overhangs the 60° line, per unit height), with the same slope and level.
   Intervals: 95 % Student intervals of the per-sample values (``*_w`` = half-width).
3. **Verdict** of the pre-registered test (``docs/simulator.md``, "Pre-registered test") at
   N = 20 000: a prediction passes when |value - paper| <= w + 0.25 * paper; a rule passes
   when all its predictions pass. The same verdict is computed at every N (the map).

**Checkpoints.** Every sample's final surface (rows, x, blocked flags) and counters are stored
under ``DIR/samples/<key>/<k>.npz`` (key = hash of the parameters and root seed), written
atomically as soon as the sample finishes. A rerun with the same ``--out`` loads what exists
and runs only what is missing; the calibration is a deterministic function of those samples,
so an interrupted scan resumes where it stopped and gives the same numbers. ``--no-run``
prints the tables from what is stored, without simulating. ``--refine`` adds a post-hoc round
at the pre-registered N (see :func:`refine`; not part of the test).

Outputs in ``DIR``: ``map.csv`` (one row per rule, N, eta), ``calibration.csv`` (every kappa
tried), ``verdict.csv`` (every prediction of every rule at every N), ``per_sample.csv``,
``kinks.csv`` (binned rho0(h) per cell, for the figures) and the figures
``wet_map_<quantity>.png``. Root seeds: calibration ``27000 + 100 i + 10 n``, cells
``17000 + 100 i + 10 n + e`` (rule i, size n, eta e, indices in ``RULES``, ``SIZES``, ``ETAS``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd

from pileimg.fit import fit_profiles
from pileimg.io.atomic import write_bytes_atomic
from pileimg.io.files import load_npz, save_npz
from pileimg.io.tables import write_table
from pileimg.runs.simulation import profile_table
from sim.ensembles import run_sample, sample_seeds
from sim.lattice import COUNTERS
from sim.measure import ROW_HEIGHT, LatticeSurface, kink_density, surface_table
from sim.params import SimParams

SQRT3 = math.sqrt(3.0)
RULES = ("landing", "collision", "contact", "contact-mark", "hop")
SIZES = (5_000, 10_000, 20_000, 40_000, 80_000)
ETAS = (0.002, 0.005)
CHOSEN_N = 20_000  # pre-registered (docs/simulator.md)
L, INJECT_EVERY = 512, 8
# the paper-size calibration of docs/simulator.md ("Wet blocking rules acting on events")
KAPPA_START = {"collision": 86.15, "contact": 0.338, "contact-mark": 64.7, "hop": 4.885}
C_PRIME, R_PAPER, LEVEL = 0.39, 0.35, 0.28
TOLERANCE = 0.25  # of the paper's value, added to the between-sample half-width
WINDOWS = {"whole": None, "h100": 100.0, "h150": 150.0}


def _key(params: SimParams, root: int, m: int) -> str:
    doc = json.dumps({"params": params.to_dict(), "root": int(root), "M": int(m)}, sort_keys=True)
    return hashlib.sha1(doc.encode()).hexdigest()[:16]


class Store:
    """Per-sample checkpoints: the final surface and counters of each sample, one ``.npz`` each."""

    def __init__(self, out: Path) -> None:
        self.root = out / "samples"
        self.ran = 0
        self.cpu_s = 0.0

    def ensemble(self, params: SimParams, root: int, m: int, *, run: bool = True) -> list[dict] | None:
        """The M samples (surface + counters), running the missing ones; None if some are missing and ``run`` is False."""
        folder = self.root / _key(params, root, m)
        folder.mkdir(parents=True, exist_ok=True)
        meta = folder / "params.json"
        if not meta.exists():
            write_bytes_atomic(meta, json.dumps({"params": params.to_dict(), "root": root, "M": m}, indent=1).encode())
        out = []
        for k, seed in enumerate(sample_seeds(root, m)):
            path = folder / f"{k}.npz"
            if not path.exists():
                if not run:
                    return None
                t0 = time.process_time()
                s = run_sample(params, index=k, seed=seed)
                cpu = time.process_time() - t0
                surf = s.surface()
                save_npz(path, {"j": surf.j, "h": surf.h, "x_right": surf.x_right, "x_left": surf.x_left,
                                "blocked_right": surf.blocked_right, "blocked_left": surf.blocked_left,
                                "counters": np.array([s.counters[c] for c in COUNTERS], dtype=np.int64),
                                "completed": np.array(s.completed), "cpu_s": np.array(cpu)})
                self.ran += 1
                self.cpu_s += cpu
            a = load_npz(path)
            surf = LatticeSurface(a["j"], a["h"], a["x_right"], a["x_left"], a["blocked_right"], a["blocked_left"])
            counters = dict(zip(COUNTERS, (int(v) for v in a["counters"])))
            out.append({"surface": surf, "counters": counters, "completed": bool(a["completed"]), "cpu_s": float(a["cpu_s"])})
        return out


def _table(samples: list[dict], h_max: float | None = None):
    df = surface_table({str(k): s["surface"] for k, s in enumerate(samples)})
    if h_max is not None:
        attrs = dict(df.attrs)
        df = df.loc[df["h"] <= h_max].reset_index(drop=True)
        df.attrs.update(attrs)
    return profile_table(df)


def _fit(table, **kw):
    """A FitResult, or None where eq. (3)/(6) cannot be fitted (too few rows, singular, ...)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return fit_profiles(table, units="lattice", **kw)
    except Exception:  # noqa: BLE001 - any refusal of the fitter is "no fit" here
        return None


def _wet(table, eta: float) -> tuple[float, float]:
    return _wet_fit(table, eta)[:2]


def _wet_fit(table, eta: float) -> tuple[float, float, float]:
    """c', r of eq. (6) and the fraction of profiles whose fitted curve has no real apex height h_m.

    The linear fit's offset A = (h_m - c h_m^2)/sqrt 3 + l_e ln h_m has no real solution h_m
    when the heap is wider at the top than any eq.-(6) profile with these c, l_e: the fit then
    describes the data by a curve that is not a heap profile with an apex.
    """
    fit = _fit(table, model="wet", gamma=SQRT3, eta=eta)
    if fit is None:
        return math.nan, math.nan, math.nan
    h_m = np.array([math.nan if v is None else float(v) for v in fit.h_m.values()])
    return float(fit.params["c_prime"].value), float(fit.params["r"].value), float(np.mean(~np.isfinite(h_m)))


def c_prime_joint(samples: list[dict], eta: float) -> float:
    """c' of the joint eq.-(6) fit (whole heap) of all final profiles."""
    return _wet(_table(samples), eta)[0]


def rho0_stats(surf: LatticeSurface) -> dict[str, float]:
    """Slope through 0 of rho0 below h = 100, its mean over 100 (150) < h < 0.9 h_m."""
    h = np.concatenate([surf.h, surf.h])
    b = np.concatenate([surf.blocked_right, surf.blocked_left]).astype(float) / ROW_HEIGHT
    h_m = float(surf.h.max())
    lo = h < 100
    out = {"rho0_slope": float(np.sum(b[lo] * h[lo]) / np.sum(h[lo] ** 2)) if lo.any() else math.nan}
    for name, start in (("rho0_level", 100.0), ("rho0_level150", 150.0)):
        sel = (h > start) & (h < 0.9 * h_m)
        out[name] = float(b[sel].mean()) if sel.any() else math.nan
    # the density eq. (4) uses: steps narrower than 1/2 (a row overhanging the one below), per unit height
    hs, neg = [], []
    for x in (surf.x_right, surf.x_left):
        adjacent = np.diff(surf.j) == 1
        excess = x[:-1] - x[1:] - 0.5
        hs.append((0.5 * (surf.h[1:] + surf.h[:-1]))[adjacent])
        neg.append(np.clip(-excess[adjacent], 0.0, None) / ROW_HEIGHT)
    hn, bn = np.concatenate(hs), np.concatenate(neg)
    lo = hn < 100
    out["rho0_eff_slope"] = float(np.sum(bn[lo] * hn[lo]) / np.sum(hn[lo] ** 2)) if lo.any() else math.nan
    sel = (hn > 100) & (hn < 0.9 * h_m)
    out["rho0_eff_level"] = float(bn[sel].mean()) if sel.any() else math.nan
    out["h_m"] = h_m
    return out


def per_sample(samples: list[dict], eta: float) -> pd.DataFrame:
    rows = []
    for k, s in enumerate(samples):
        one = [s]
        row: dict = {"sample": k}
        for name, h_max in WINDOWS.items():
            row[f"c_{name}"], row[f"r_{name}"] = _wet(_table(one, h_max), eta)
        free = _fit(_table(one), model="dry")
        row["theta"] = float(free.params["theta_deg"].value) if free is not None else math.nan
        row.update(rho0_stats(s["surface"]))
        row.update(completed=s["completed"], cpu_s=s["cpu_s"], blocked=s["counters"].get("blocked", 0),
                   injection_waits=s["counters"].get("injection_waits", 0))
        rows.append(row)
    return pd.DataFrame(rows)


def half_width(values: np.ndarray) -> float:
    """Half the 95 % Student interval of the finite values (nan for fewer than 2)."""
    from scipy import stats

    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size < 2:
        return math.nan
    return float(stats.t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))


def summarise(samples: list[dict], per: pd.DataFrame, eta: float) -> dict:
    row: dict = {"M": len(samples)}
    for name, h_max in WINDOWS.items():
        cj, rj, undefined = _wet_fit(_table(samples, h_max), eta)
        row[f"no_apex_{name}"] = undefined
        row.update({f"c_{name}": cj, f"c_{name}_w": half_width(per[f"c_{name}"]),
                    f"r_{name}": rj, f"r_{name}_w": half_width(per[f"r_{name}"]),
                    f"n_fit_{name}": int(np.isfinite(per[f"c_{name}"]).sum())})
    free = _fit(_table(samples), model="dry")
    row["theta"] = float(free.params["theta_deg"].value) if free is not None else math.nan
    row["theta_w"] = half_width(per["theta"])
    for q in ("rho0_slope", "rho0_level", "rho0_level150", "rho0_eff_slope", "rho0_eff_level", "h_m"):
        row[q] = float(per[q].mean())
        row[f"{q}_w"] = half_width(per[q])
    row.update(completed=float(per["completed"].mean()), blocked=float(per["blocked"].mean()),
               injection_waits=float(per["injection_waits"].mean()), cpu_s=float(per["cpu_s"].sum()))
    return row


def calibrate(rule: str, n_index: int, N: int, store: Store, *, m: int, run: bool, steps: int = 3,
              start: float | None = None, factor: float = 2.0, root_base: int = 27_000) -> tuple[float, list[dict], str]:
    """kappa with c'(eta = 0.002, whole heap, joint) = 0.39 at this N (see the module docstring).

    Bracket from ``start`` (default: the paper-size kappa) by factors of ``factor``, then
    ``steps`` geometric bisections, then log-linear interpolation; ``m`` samples per point.
    """
    eta = 0.002
    root = root_base + 100 * RULES.index(rule) + 10 * n_index
    tried: list[dict] = []

    def c_of(kappa: float) -> float | None:
        params = SimParams(L=L, particles=N, inject_every=INJECT_EVERY, eta=eta, wet_blocking=rule, wet_kappa=kappa)
        samples = store.ensemble(params, root, m, run=run)
        if samples is None:
            return None
        cp = c_prime_joint(samples, eta)
        done = all(s["completed"] for s in samples)
        tried.append({"rule": rule, "N": N, "kappa": kappa, "M": m, "root": root, "c_prime": cp, "all_completed": done})
        print(f"    cal {rule} N={N}: kappa = {kappa:.5g} -> c' = {cp:.4g} (completed {done})", flush=True)
        return cp if math.isfinite(cp) and done else math.inf

    kmax = 1.0 / eta
    bracket: dict[str, tuple[float, float]] = {}

    def place(kappa: float) -> bool:
        """Evaluate kappa and make it the lower or upper end of the bracket; False if not run."""
        c = c_of(kappa)
        if c is None:
            return False
        bracket["lo" if c < C_PRIME else "hi"] = (kappa, c)
        return True

    k = min(KAPPA_START[rule] if start is None else start, kmax)
    for _ in range(10):
        if not place(k):
            return math.nan, tried, "not run"
        lo, hi = bracket.get("lo"), bracket.get("hi")
        if lo is not None and hi is not None:
            break
        nxt = min(factor * k, kmax) if hi is None else k / factor
        if nxt == k:
            break
        k = nxt
    if lo is None or hi is None:
        return math.nan, tried, "no bracket: c' = 0.39 not reached for kappa up to 1/eta" if hi is None else "no bracket"
    for _ in range(steps):
        if not place(math.sqrt(bracket["lo"][0] * bracket["hi"][0])):
            return math.nan, tried, "not run"
    lo, hi = bracket["lo"], bracket["hi"]
    if math.isfinite(hi[1]) and hi[1] > lo[1]:
        w = (C_PRIME - lo[1]) / (hi[1] - lo[1])
        return float(math.exp(math.log(lo[0]) + w * (math.log(hi[0]) - math.log(lo[0])))), tried, "interpolated"
    return float(math.sqrt(lo[0] * hi[0])), tried, "geometric mean of the bracket (upper end too strong)"


def predictions(cells: dict[float, dict], rule: str) -> list[dict]:
    """The pre-registered predictions of one rule at one N, each with its pass/fail."""
    c2, c5 = cells.get(0.002, {}), cells.get(0.005, {})
    items = [
        ("c' at eta = 0.005", c5, "c_whole", C_PRIME),
        ("r at eta = 0.002", c2, "r_whole", R_PAPER),
        ("r at eta = 0.005", c5, "r_whole", R_PAPER),
        ("rho0 slope h < 100, eta = 0.002", c2, "rho0_slope", C_PRIME * 0.002),
        ("rho0 slope h < 100, eta = 0.005", c5, "rho0_slope", C_PRIME * 0.005),
        ("rho0 level 100 < h < 0.9 h_m, eta = 0.005", c5, "rho0_level", LEVEL),
    ]
    if rule == "landing":  # no constant: c' at eta = 0.002 is a prediction too
        items.insert(0, ("c' at eta = 0.002", c2, "c_whole", C_PRIME))
    out = []
    for name, cell, col, paper in items:
        value, w = cell.get(col, math.nan), cell.get(f"{col}_w", math.nan)
        allowed = (w if math.isfinite(w) else 0.0) + TOLERANCE * paper
        ok = bool(math.isfinite(value) and abs(value - paper) <= allowed)
        out.append({"prediction": name, "paper": paper, "value": value, "half_width": w, "allowed": allowed,
                    "off_rel": abs(value - paper) / paper if math.isfinite(value) else math.inf, "pass": ok})
    return out


def _write(out: Path, name: str, rows: list[dict]) -> None:
    if rows:
        df = pd.DataFrame(rows)
        write_table(df.astype({c: str for c in df.columns if df[c].dtype == object}), out / f"{name}.csv",
                    meta={"command": "benchmarks/wet_map.py"})


def draw(out: Path, table: pd.DataFrame) -> list[Path]:
    """One PNG per quantity: the quantity against N, one series per rule and eta, the paper as a line."""
    from pileimg import plots

    paths = []
    r_lim = (-0.5, 1.5)  # an overhanging heap's r runs off to +-10
    specs = [("c_whole", "c′ of eq. (6), whole heap", {0.002: C_PRIME, 0.005: C_PRIME}, None),
             ("r_whole", "r of eq. (6), whole heap", {0.002: R_PAPER, 0.005: R_PAPER}, r_lim),
             ("c_h150", "c′ of eq. (6), h ≤ 150", {0.002: C_PRIME, 0.005: C_PRIME}, None),
             ("r_h150", "r of eq. (6), h ≤ 150", {0.002: R_PAPER, 0.005: R_PAPER}, r_lim),
             ("rho0_slope", "ρ0 slope below h = 100", {0.002: C_PRIME * 0.002, 0.005: C_PRIME * 0.005}, None),
             ("rho0_level", "ρ0 level, 100 < h < 0.9 h_m", {0.005: LEVEL}, None),
             ("rho0_eff_slope", "ρ0 of eq. (4) (overhang steps): slope below h = 100",
              {0.002: C_PRIME * 0.002, 0.005: C_PRIME * 0.005}, None),
             ("rho0_eff_level", "ρ0 of eq. (4) (overhang steps), 100 < h < 0.9 h_m", {0.005: LEVEL}, None),
             ("theta", "θ of the free dry fit (°)", {}, None)]
    for col, label, paper, ylim in specs:
        ax = plots.new_axes(figsize=(6.5, 4.5))
        for (rule, eta), g in table.groupby(["rule", "eta"], sort=False):
            g = g.sort_values("N")
            plots.plot_scan_series(g["N"].to_numpy(float), g[col].to_numpy(float), g[f"{col}_w"].to_numpy(float),
                                   label=f"{rule}, η = {eta:g}", marker="o" if eta == 0.002 else "s",
                                   filled=eta == 0.005, color=f"C{RULES.index(rule)}", ax=ax)
        for eta, v in paper.items():
            ax.axhline(v, ls="--" if eta == 0.002 else ":", color="k", lw=0.8, label=f"paper, η = {eta:g}: {v:g}")
        ax.axvline(CHOSEN_N, color="0.6", lw=0.6)
        ax.set_xscale("log")
        if ylim is not None:
            ax.set_ylim(*ylim)
        ax.set_xlabel("particles N (L = 512, one every 8 steps)")
        ax.set_ylabel(label)
        ax.legend(fontsize="xx-small", ncol=2)
        path = out / f"wet_map_{col}.png"
        write_bytes_atomic(path, plots.figure_png(ax))
        paths.append(path)
    return paths


def _cells(store: Store, rule: str, N: int, kappa: float, how: str, *, m: int, root: int, run: bool,
           rows: tuple[list, list, list], t0: float) -> dict[float, dict]:
    """The two cells (eta = 0.002, 0.005) of one rule, N and kappa; rows appended to (map, per-sample, kinks)."""
    map_rows, per_rows, kink_rows = rows
    cells: dict[float, dict] = {}
    for e, eta in enumerate(ETAS):
        base = {"rule": rule, "N": N, "eta": eta, "kappa": kappa, "calibration": how, "root": root + e}
        if not math.isfinite(kappa):
            map_rows.append({**base, "status": "no kappa"})
            continue
        if rule != "landing" and kappa * eta > 1.0:
            map_rows.append({**base, "status": "kappa*eta > 1"})
            continue
        params = SimParams(L=L, particles=N, inject_every=INJECT_EVERY, eta=eta, wet_blocking=rule, wet_kappa=kappa)
        samples = store.ensemble(params, root + e, m, run=run)
        if samples is None:
            map_rows.append({**base, "status": "not run"})
            continue
        per = per_sample(samples, eta)
        per_rows += [{"rule": rule, "N": N, "eta": eta, "kappa": kappa, **r} for r in per.to_dict("records")]
        cell = {**base, "status": "ok", **summarise(samples, per, eta)}
        cells[eta] = cell
        map_rows.append(cell)
        kk = kink_density([s["surface"] for s in samples], bin_width=8.0)
        kink_rows += [{"rule": rule, "N": N, "eta": eta, "kappa": kappa, **r}
                      for r in kk[["h", "rho", "rho0", "rho0_ci95", "n_rows"]].to_dict("records")]
        print(f"  {rule:12s} N={N:6d} eta={eta}: kappa {kappa:.4g}  c' {cell['c_whole']:.3f} ± {cell['c_whole_w']:.3f}  "
              f"r {cell['r_whole']:.3f} ± {cell['r_whole_w']:.3f}  c'(h<=150) {cell['c_h150']:.3f}  r(h<=150) {cell['r_h150']:.3f}  "
              f"rho0 slope {cell['rho0_slope']:.2e} level {cell['rho0_level']:.3f}  theta {cell['theta']:.1f}  "
              f"h_m {cell['h_m']:.0f}  completed {cell['completed']:.2f}   [{time.perf_counter() - t0:.0f} s, "
              f"{store.ran} samples run, {store.cpu_s:.0f} cpu s]", flush=True)
    return cells


def refine(out: Path, *, rules: tuple[str, ...], m: int, run_missing: bool) -> None:
    """Post-hoc round at the pre-registered N (not part of the test): kappa recalibrated with m-sample points.

    The first round's 8-sample calibration can miss its own target: its 16-sample cell at
    eta = 0.002 may give c' outside 0.39 ± its interval. Here kappa is searched again from the
    first round's value (bracket by factors of 1.2, three bisections, ``m`` samples per point,
    root seeds 47000 + 100 i + 10 n) and both cells are run on fresh seeds
    (57000 + 100 i + 10 n + e). Tables ``*_refined.csv``.
    """
    store = Store(out)
    n_index = SIZES.index(CHOSEN_N)
    map_rows, cal_rows, verdict_rows, per_rows, kink_rows = [], [], [], [], []
    t0 = time.perf_counter()
    for rule in rules:
        if rule == "landing":
            continue
        first, _, _ = calibrate(rule, n_index, CHOSEN_N, store, m=8, run=False)
        kappa, tried, how = calibrate(rule, n_index, CHOSEN_N, store, m=m, run=run_missing, start=first, factor=1.2,
                                      root_base=47_000)
        cal_rows += tried
        cells = _cells(store, rule, CHOSEN_N, kappa, f"refined ({how})", m=16, root=57_000 + 100 * RULES.index(rule) + 10 * n_index,
                       run=run_missing, rows=(map_rows, per_rows, kink_rows), t0=t0)
        preds = predictions(cells, rule)
        verdict_rows += [{"rule": rule, "N": CHOSEN_N, "kappa": kappa, **p} for p in preds]
        print(f"  => refined {rule}: kappa {kappa:.4g} (first round {first:.4g}): "
              f"{sum(p['pass'] for p in preds)}/{len(preds)} predictions", flush=True)
        for name, rows in (("map", map_rows), ("calibration", cal_rows), ("verdict", verdict_rows),
                           ("per_sample", per_rows), ("kinks", kink_rows)):
            _write(out, f"{name}_refined", rows)


def run(out: Path, *, sizes: tuple[int, ...], rules: tuple[str, ...], m: int, m_cal: int, run_missing: bool) -> dict[str, pd.DataFrame]:
    store = Store(out)
    map_rows, cal_rows, verdict_rows, per_rows, kink_rows = [], [], [], [], []
    order = sorted(sizes, key=lambda n: (n != CHOSEN_N, n))  # the pre-registered size first
    t0 = time.perf_counter()
    for N in order:
        n_index = SIZES.index(N)
        for rule in rules:
            i = RULES.index(rule)
            if rule == "landing":
                kappa, how = 1.0, "no constant"
            else:
                kappa, tried, how = calibrate(rule, n_index, N, store, m=m_cal, run=run_missing)
                cal_rows += tried
            cells = _cells(store, rule, N, kappa, how, m=m, root=17_000 + 100 * i + 10 * n_index, run=run_missing,
                           rows=(map_rows, per_rows, kink_rows), t0=t0)
            preds = predictions(cells, rule)
            verdict_rows += [{"rule": rule, "N": N, "kappa": kappa, **p} for p in preds]
            if cells:
                passed = all(p["pass"] for p in preds)
                print(f"  => {rule} at N = {N}: {'PASSES' if passed else 'fails'} "
                      f"({sum(p['pass'] for p in preds)}/{len(preds)} predictions)", flush=True)
            for name, rows in (("map", map_rows), ("calibration", cal_rows), ("verdict", verdict_rows),
                               ("per_sample", per_rows), ("kinks", kink_rows)):
                _write(out, name, rows)
    return {"map": pd.DataFrame(map_rows), "calibration": pd.DataFrame(cal_rows), "verdict": pd.DataFrame(verdict_rows)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="checkpoints, tables and figures go here (reuse it to resume)")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated N (subset of the default)")
    ap.add_argument("--rules", default=",".join(RULES), help="comma-separated rule names")
    ap.add_argument("--samples", type=int, default=16, help="samples per cell (default 16)")
    ap.add_argument("--cal-samples", type=int, default=8, help="samples per calibration point (default 8)")
    ap.add_argument("--no-run", action="store_true", help="only tabulate what is stored; simulate nothing")
    ap.add_argument("--refine", action="store_true",
                    help="after the map: the post-hoc round at the pre-registered N (kappa recalibrated with 16-sample "
                         "points, fresh seeds; not part of the test)")
    args = ap.parse_args(argv)
    sizes = tuple(int(v) for v in args.sizes.split(",") if v)
    rules = tuple(r for r in args.rules.split(",") if r)
    bad = [n for n in sizes if n not in SIZES] + [r for r in rules if r not in RULES]
    if bad:
        ap.error(f"unknown size or rule: {bad} (sizes {SIZES}, rules {RULES})")
    args.out.mkdir(parents=True, exist_ok=True)
    pd.set_option("display.width", 250)
    pd.set_option("display.max_columns", 40)
    t0 = time.perf_counter()
    tables = run(args.out, sizes=sizes, rules=rules, m=args.samples, m_cal=args.cal_samples, run_missing=not args.no_run)
    mp = tables["map"]
    ok = mp.loc[mp["status"] == "ok"] if "status" in mp else mp
    if len(ok):
        cols = ["rule", "N", "eta", "kappa", "c_whole", "c_whole_w", "r_whole", "r_whole_w", "c_h100", "r_h100", "c_h150", "r_h150",
                "rho0_slope", "rho0_slope_w", "rho0_level", "rho0_level_w", "theta", "h_m", "completed"]
        print("\n== map ==")
        print(ok[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
        draw(args.out, ok)
    if args.refine:
        print("\n== post-hoc refinement at the pre-registered N (not part of the test) ==")
        refine(args.out, rules=rules, m=args.samples, run_missing=not args.no_run)
    v = tables["verdict"]
    if len(v):
        print("\n== pre-registered predictions (pass: |value - paper| <= half-width + 0.25 paper) ==")
        print(v.to_string(index=False, float_format=lambda x: f"{x:.4g}"))
    print(f"\n(wall {time.perf_counter() - t0:.0f} s; python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
