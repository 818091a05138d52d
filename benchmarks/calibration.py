"""Calibration of the intervals and of the dry/wet verdict on rendered heaps with known truth.

Every scene is rendered by :mod:`pileimg.synthetic`, written as a PNG still or a video
(MJPG ``.avi``, MPEG-4 ``.mp4``, MPEG-2 ``.mpg``), read back through the pipeline
(:func:`pileimg.runs.profiles.run_profiles`) and fitted three ways:

``covariance``
    :func:`pileimg.fit.fit_profiles` with the true model: the fitter's covariance (independent residuals).
``bootstrap``
    the same with 200 resamples of whole profiles (``bootstrap=200``).
``budget``
    what ``pileimg analyze --model auto`` does: :func:`pileimg.fit.select.select_model` with the
    run's systematics (:func:`pileimg.analysis.analysis_systematics`); gamma and l_e from the
    chosen model, c from the wet fit (held at c >= 0).

It prints, per method and parameter: coverage of the ci95, median relative half-width, and the
median fit time (s, extraction not included); and the verdict accuracy (dry-on-dry, and
wet-on-wet for ``max c (h + h_m) >= 0.1``).

The scenes are data: :func:`draw_specs` draws varied truths (gamma, l_e, c = 0 or a wet effect
``2 c h_m`` of 0.1-0.4, the paper's Fig. 4 strength; grains 0.5 and 2 mm; blur, noise, light
gradients, tilt, JPEG, codecs, a base typed in the scene slightly off, 1-10 heaps); ``--specs
FILE.json`` runs a list of your own (each ``{"scene": {HeapScene fields}, "frames": n,
"video": ".avi" | null, "base": "scene" | "detect", "base_offset_px": d, "heaps": k, "seed": s}``).

Usage::

    python benchmarks/calibration.py --quick          # 24 scenes, a few minutes on 2 cores
    python benchmarks/calibration.py --n 120 --out calibration.csv --checkpoint calibration.jsonl
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import logging
import math
import tempfile
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from pileimg.fit import fit_profiles
from pileimg.fit.outliers import drop_outliers
from pileimg.fit.select import select_model
from pileimg.analysis import analysis_systematics
from pileimg.extraction import ExtractOptions
from pileimg.runs.analyze import with_edge_spread
from pileimg.runs.profiles import run_profiles
from pileimg.profiles import ProfileTable
from pileimg.scene import scene_from_mapping
from pileimg.synthetic import HeapScene, write_scene

__all__ = ["draw_specs", "run_spec", "summarise", "run", "METHODS"]

METHODS = ("covariance", "bootstrap", "budget")
PX_PER_CM = 40.0


def draw_specs(n: int, *, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` scene specifications with varied truth (half dry, half wet), reproducible from ``seed``."""
    rng = np.random.default_rng(seed)
    specs = []
    for i in range(n):
        gamma = float(rng.uniform(0.75, 1.2))
        h_m = float(rng.uniform(5.0, 8.0))
        wet = i % 2 == 1
        effect = float(rng.uniform(0.1, 0.4)) if wet else 0.0
        grain = float(rng.choice([0.05, 0.2]))
        l_e = float(rng.uniform(0.08, 0.35))
        half_w = h_m / gamma * PX_PER_CM + 40 * l_e * PX_PER_CM + 120
        width = int(2 * half_w)
        height = int(h_m * PX_PER_CM + 90)
        detect = bool(rng.random() < 0.5)
        kind = rng.choice(["still", "avi", "mp4", "mpg"], p=[0.4, 0.3, 0.15, 0.15])
        scene = {
            "model": "wet" if wet else "dry", "gamma": gamma, "l_e_cm": l_e, "h_m_cm": h_m,
            "c_per_cm": effect / (2 * h_m) if wet else 0.0,
            "px_per_cm_x": PX_PER_CM, "px_per_cm_y": PX_PER_CM, "width": width, "height": height,
            "base_y_px": height - 40.5, "grain_size_cm": grain,
            "texture_contrast": float(rng.uniform(0.2, 0.4)),
            "noise_sigma": float(rng.uniform(1.0, 5.0)), "blur_sigma_px": float(rng.uniform(0.3, 1.5)),
            "illumination_gradient": (float(rng.uniform(-0.3, 0.3)), float(rng.uniform(0.0, 0.15))),
            "tilt_deg": float(rng.uniform(-1.0, 1.0)) if detect else 0.0,
            "jpeg_quality": int(rng.integers(60, 95)) if (kind == "still" and rng.random() < 0.5) else None,
            "cell_x_px": (20.0, width - 20.0),
        }
        heaps = int(rng.choice([1, 1, 1, 2, 5, 10]))
        specs.append({
            "scene": scene, "frames": 1 if kind == "still" else int(rng.integers(6, 13)),
            "video": None if kind == "still" else f".{kind}", "base": "detect" if detect else "scene",
            "base_offset_px": 0.0 if detect else float(rng.normal(0.0, 0.3)), "heaps": heaps if kind == "still" else 1,
            "seed": int(rng.integers(2**31)),
        })
    return specs


def _extract(spec: dict[str, Any], work: Path) -> tuple[ProfileTable, Any, HeapScene, float]:
    """Render the spec's heap(s), run the pipeline; the joined table, systematics, scene and time."""
    sc = HeapScene(**{**spec["scene"], "illumination_gradient": tuple(spec["scene"]["illumination_gradient"]),
                      "cell_x_px": tuple(spec["scene"]["cell_x_px"])})
    tables, systematics = [], None
    t0 = time.perf_counter()
    ss = np.random.SeedSequence(spec["seed"])
    for k, child in enumerate(ss.spawn(int(spec.get("heaps", 1)))):
        d = work / f"heap{k}"
        rng = np.random.default_rng(child)
        n = int(spec["frames"])
        shifts = 0.85 * np.arange(n) + 0.25 * np.sin(1.3 * np.arange(n)) + float(rng.uniform(0, 3))
        video = spec.get("video")
        write_scene(sc, shifts, d, seed=int(rng.integers(2**31)), video_name=f"heap{video}" if video else None,
                    frames_pattern=None if video else "f_{index:03d}.png")
        m: dict[str, Any] = {"scene": {"px_per_cm": PX_PER_CM, "heap_brightness": sc.heap_brightness,
                                       "sides": ["left", "right"],
                                       "roi": [int(sc.cell_x_px[0]) + 4, 0, int(sc.cell_x_px[1]) - 4, sc.height]},
                             "material": {"grain_size_cm": sc.grain_size_cm}}
        if spec.get("base") == "scene":
            m["scene"]["base_y_px"] = sc.base_y + float(spec.get("base_offset_px", 0.0))
        scene = scene_from_mapping(m)
        src = d / f"heap{video}" if video else d / "f_000.png"
        pr = run_profiles(src, scene, d / "out", keep_table=True)
        assert pr.table is not None
        data = pr.table.data.copy()
        data["sample"] = f"heap{k}"
        tables.append(ProfileTable(data, pr.table.meta))
        if systematics is None:
            systematics = analysis_systematics(scene, pr.record.extra.get("base"))
            systematics = with_edge_spread(src, scene, ExtractOptions(), pr, systematics, pr.record)
    table = ProfileTable(pd.concat([t.data for t in tables], ignore_index=True), tables[0].meta)
    return table, systematics, sc, time.perf_counter() - t0


def run_spec(spec: dict[str, Any], work: Path, *, methods: tuple[str, ...] = METHODS) -> list[dict[str, Any]]:
    """Rows ``method, parameter, truth, value, lo, hi, time_s`` (+ verdict fields) for one spec."""
    table, systematics, sc, t_ext = _extract(spec, work)
    truth = {"gamma": sc.gamma, "l_e": sc.l_e_cm, "c": sc.c_per_cm}
    effect = 2 * sc.c_per_cm * sc.h_m_cm
    base = {"model": sc.model, "effect": effect, "frames": spec["frames"], "heaps": spec.get("heaps", 1),
            "video": spec.get("video") or "still", "base": spec.get("base"), "grain": sc.grain_size_cm,
            "extract_s": t_ext}
    rows = []
    kw = {"grain_size": sc.grain_size_cm, "hmin": systematics.hmin}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        table, _ = drop_outliers(table, **kw)  # all methods see the same points
        t_clean = time.perf_counter() - t0
        for method in [m for m in ("covariance", "bootstrap") if m in methods]:
            t0 = time.perf_counter()
            extra = {"bootstrap": 200, "rng": spec["seed"]} if method == "bootstrap" else {}
            f = fit_profiles(table, model=sc.model, **kw, **extra)
            dt = time.perf_counter() - t0
            for k, tv in truth.items():
                if k in f.params:
                    p = f.params[k]
                    rows.append({**base, "method": method, "parameter": k, "truth": tv, "value": p.value,
                                 "lo": p.ci95[0], "hi": p.ci95[1], "time_s": dt})
        t0 = time.perf_counter()
        chosen, fits = select_model(table, systematics=systematics, **kw)
        dt = time.perf_counter() - t0 + t_clean
    verdict = (chosen.selection or {}).get("chosen")
    for k, tv in truth.items():
        f = fits["wet"] if k == "c" else chosen
        if k == "c" and sc.model == "dry":
            continue
        if k in f.params:
            p = f.params[k]
            rows.append({**base, "method": "budget", "parameter": k, "truth": tv, "value": p.value,
                         "lo": p.ci95[0], "hi": p.ci95[1], "time_s": dt, "verdict": verdict,
                         "largest": p.budget.largest if p.budget is not None else None})
    if not any(r["method"] == "budget" for r in rows):
        rows.append({**base, "method": "budget", "parameter": "none", "verdict": verdict, "time_s": dt})
    return rows


#: Acceptance half-widths of issue 8 (relative): an interval wider than this is not useful.
ACCEPT_HALF_WIDTH = {"gamma": 0.015, "l_e": 0.15, "c": 0.40}


def summarise(rows: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """Coverage / half-width / time per method and parameter, the verdict accuracy, and breakdowns.

    Tables: ``coverage`` (per method and parameter, with ``within_accept``: the fraction of
    intervals no wider than :data:`ACCEPT_HALF_WIDTH`), ``verdict``, ``by_kind`` (budget only:
    grain size and input kind), ``largest`` (budget: how often each item is the largest).
    """
    r = rows[rows["parameter"] != "none"].copy()
    r["covered"] = (r["lo"] <= r["truth"]) & (r["truth"] <= r["hi"])
    r["half_rel"] = (r["hi"] - r["lo"]) / 2 / r["truth"].abs()
    r["err_rel"] = (r["value"] - r["truth"]).abs() / r["truth"].abs()
    r["within_accept"] = r["half_rel"] <= r["parameter"].map(ACCEPT_HALF_WIDTH)
    cov = (r.groupby(["method", "parameter"])
           .agg(n=("covered", "size"), coverage=("covered", "mean"), median_half_width_rel=("half_rel", "median"),
                median_error_rel=("err_rel", "median"), within_accept=("within_accept", "mean"),
                median_time_s=("time_s", "median"))
           .reset_index())
    b = r[r["method"] == "budget"]
    by_kind = (b.groupby(["grain", "video", "parameter"])
               .agg(n=("covered", "size"), coverage=("covered", "mean"), median_half_width_rel=("half_rel", "median"),
                    within_accept=("within_accept", "mean"))
               .reset_index()) if len(b) else pd.DataFrame()
    largest = (b.groupby(["parameter", "largest"]).size().rename("scenes").reset_index()
               if len(b) and "largest" in b else pd.DataFrame())
    v = rows[rows["method"] == "budget"].drop_duplicates(subset=["seed_index"])
    out = []
    for model, sub in v.groupby("model"):
        if model == "wet":
            sub = sub[sub["effect"] >= 0.1]
        out.append({"truth": model, "n": len(sub), "accuracy": float((sub["verdict"] == model).mean()) if len(sub) else math.nan})
    return {"coverage": cov, "verdict": pd.DataFrame(out), "by_kind": by_kind, "largest": largest}


def run(quick: bool = False, *, n: int | None = None, seed: int = 0, specs: list[dict[str, Any]] | None = None,
        progress: bool = False, checkpoint: Path | None = None) -> dict[str, pd.DataFrame]:
    """Run the study; tables ``coverage``, ``verdict`` and ``scenes`` (one row per scene, method and parameter).

    ``checkpoint``: a JSON-lines file that gets each scene's rows as it is done; scenes already
    in it (same index and seed) are not run again, so that an interrupted study resumes.
    """
    logging.getLogger("pileimg").setLevel(logging.ERROR)
    if specs is None:
        specs = draw_specs(n if n is not None else (24 if quick else 120), seed=seed)
    all_rows = []
    done: dict[int, list[dict[str, Any]]] = {}
    if checkpoint is not None and checkpoint.exists():
        for line in checkpoint.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # the line being written when the run stopped
                continue
            if isinstance(rec, dict) and rec.get("index", len(specs)) < len(specs) and rec.get("seed") == specs[rec["index"]]["seed"]:
                    done[rec["index"]] = rec["rows"]
    with tempfile.TemporaryDirectory(prefix="pileimg-calib-") as tmp:
        for i, spec in enumerate(specs):
            if i in done:
                all_rows.extend(done[i])
                continue
            work = Path(tmp) / f"s{i:04d}"
            try:
                rows = run_spec(spec, work)
            except Exception as exc:  # a scene the pipeline cannot read is a finding, not a crash
                rows = [{"method": "budget", "parameter": "none", "verdict": f"error: {exc}", "model": spec["scene"]["model"],
                         "effect": 2 * spec["scene"]["c_per_cm"] * spec["scene"]["h_m_cm"]}]
            for r in rows:
                r["seed_index"] = i
            all_rows.extend(rows)
            if checkpoint is not None:
                with checkpoint.open("a") as fh:  # one line per scene: a cut-off line is just not resumed
                    fh.write(json.dumps({"index": i, "seed": spec["seed"], "rows": rows}, default=float) + "\n")
            if progress:
                print(f"  scene {i + 1}/{len(specs)} done", flush=True)
    df = pd.DataFrame(all_rows)
    out = summarise(df)
    out["scenes"] = df
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="24 scenes (default 120)")
    ap.add_argument("--n", type=int, default=None, help="number of drawn scenes")
    ap.add_argument("--seed", type=int, default=0, help="seed of the scene draw")
    ap.add_argument("--specs", type=Path, default=None, help="JSON list of scene specs instead of the draw")
    ap.add_argument("--out", type=Path, default=None, help="write the per-scene rows here (CSV)")
    ap.add_argument("--checkpoint", type=Path, default=None,
                    help="JSON-lines file of finished scenes; rerunning with it resumes an interrupted study")
    args = ap.parse_args()
    specs = json.loads(args.specs.read_text()) if args.specs else None
    t0 = time.perf_counter()
    res = run(args.quick, n=args.n, seed=args.seed, specs=specs, progress=True, checkpoint=args.checkpoint)
    if args.out:  # written first, atomically, so that a long run's rows survive a failing print
        tmp = args.out.with_name(args.out.name + ".part")
        res["scenes"].to_csv(tmp, index=False)
        tmp.replace(args.out)
    pd.set_option("display.width", 160)
    print(res["coverage"].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    print()
    print(res["verdict"].to_string(index=False))
    for name in ("by_kind", "largest"):
        if len(res[name]):
            print()
            print(res[name].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    sc = res["scenes"]
    if "verdict" in sc:
        bad = sc[sc["verdict"].astype(str).str.startswith("error")].drop_duplicates("seed_index")
        if len(bad):
            print(f"\n{len(bad)} scene(s) failed in the pipeline: " + "; ".join(f"{i}: {v}" for i, v in zip(bad["seed_index"], bad["verdict"])))
    print(f"\n{len(sc['seed_index'].unique())} scenes in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
