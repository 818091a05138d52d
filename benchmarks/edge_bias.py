"""Bias of the fitted tail from the sub-pixel edge: l_e, gamma and surface error against run time, per method.

Every method measures the same rendered heaps (:func:`pileimg.specs.render_heaps`; each family
is a plain-data spec below). The chain after the edge is held fixed and exact, so that only the
edge method differs: the true base line (per column, tilt included) and the true apex axis, the
surface converted to (h, x) by :func:`pileimg.geometry.to_base_frame`, the points with
h > 1 px kept (``--hmin-px 6``: above 6 px, as the pipeline fits them, its foot left out), and
the dry tail (eq. 3) fitted jointly to all frames and both sides of one heap
(:func:`pileimg.fit.fit_tail`, one offset per profile; the wet model, eq. 6, for the wet family).

Columns, per (family, method), over ``heaps`` independent heaps of ``frames`` frames each:

``gamma_bias_pct``, ``l_e_bias_pct``
    mean relative error of the heap's fit (%), truth from the renderer;
``gamma_sd_pct``, ``l_e_sd_pct``
    its standard deviation over heaps (%): the statistical scatter of one heap's result;
``l_e_bias_over_hw``
    ``|l_e bias| / (1.96 sd)``: below 1 the bias hides inside one heap's 95% statistical
    half-width (the goal); NaN where the scatter is 0 (noise-free families);
``l_e_bias_se_pct``
    standard error of the bias estimate itself (sd / sqrt(heaps));
``c_bias_pct``
    mean relative error of the wet coefficient c (wet family only);
``rms_px``, ``mean_px``
    RMS and mean error of the surface rows against ``y_true`` (px; columns away from the apex);
``ms_per_frame``
    CPU time of :func:`pileimg.surface.extract_surface` per frame (one thread), and
    ``time_ratio``, that time over the ``linear`` method's, in the same run.

Run ``python benchmarks/edge_bias.py`` (``--quick``: fewer heaps and methods, ``--heaps N``, ``--hmin-px H``).
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy loads its threading libraries

import argparse
import math
import time
import warnings
from typing import Any

import cv2
import numpy as np
import pandas as pd

from pileimg.fit import fit_tail
from pileimg.geometry import BaseLine, to_base_frame
from pileimg.specs import RenderedScene, render_heaps
from pileimg.surface import SUBPIXEL_METHODS, extract_surface

PPC = 40.0
#: The common scene: a polenta heap (0.5 mm grains, gamma = 0.98, l_e = 1.5 mm) at 40 px/cm.
BASE: dict[str, Any] = {
    "model": "dry", "gamma": 0.98, "l_e_cm": 0.15, "h_m_cm": 8.0, "width": 960, "height": 400,
    "base_y_px": 370.3, "grain_size_cm": 0.05, "texture_contrast": 0.35, "noise_sigma": 2.0,
    "blur_sigma_px": 0.7, "illumination_gradient": [0.15, 0.05], "cell_x_px": [20.0, 940.0],
    "shift_step_px": 1.7,
}
#: Scene families: changes to :data:`BASE`.
FAMILIES: dict[str, dict[str, Any]] = {
    "polenta (0.5 mm, blur 0.7, noise 2)": {},
    "clean (no texture, noise, light gradient)": {"grain_size_cm": None, "noise_sigma": 0.0,
                                                  "illumination_gradient": [0.0, 0.0]},
    "blur 1.5 px": {"blur_sigma_px": 1.5},
    "noise 6": {"noise_sigma": 6.0},
    "light gradient 0.5 / 0.2": {"illumination_gradient": [0.5, 0.2]},
    "tilt 2 deg": {"tilt_deg": 2.0},
    "JPEG q70": {"jpeg_quality": 70},
    "2 mm grains, l_e 1.5 mm": {"grain_size_cm": 0.2},
    "lead: 2 mm grains, l_e 6 mm (r = 1/3)": {"grain_size_cm": 0.2, "l_e_cm": 0.6, "h_m_cm": 7.0},
    "wet c = 0.01 /cm (wet fit; c (h + h_m) up to 0.16)": {"model": "wet", "c_per_cm": 0.01},
}
QUICK_FAMILIES = ("polenta (0.5 mm, blur 0.7, noise 2)", "blur 1.5 px", "2 mm grains, l_e 1.5 mm")


def _surface_points(r: RenderedScene, k: int, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(u, h) of frame k in cm from the true apex and base, the surface-row errors (px) and the CPU time (s)."""
    sc, tr, img = r.scene, r.truths[k], r.images[k]
    roi = None
    if sc.cell_x_px is not None:
        roi = (int(math.ceil(sc.cell_x_px[0] + 4)), 0, int(sc.cell_x_px[1] - 4), sc.height)
    grain = sc.grain_size_cm * PPC if sc.grain_size_cm else None
    t0 = time.process_time()
    s = extract_surface(img, method=method, base_y=tr.base_y_of_x, grain_px=grain, roi=roi)
    dt = time.process_time() - t0
    yt = tr.y_true_px[s.columns]
    err = (s.y - yt)[s.valid & np.isfinite(yt) & (np.abs(s.columns - tr.apex_x_px) > 3)]
    slope = -math.tan(math.radians(sc.tilt_deg))
    base = BaseLine(intercept_px=float(sc.base_y - slope * sc.apex_x), slope=slope)
    tilt = sc.tilt_deg != 0.0
    v = s.valid
    u, h = to_base_frame(s.columns[v].astype(float), s.y[v], base=base, px_per_cm_x=PPC, px_per_cm_y=PPC,
                         correct_tilt=tilt, pivot_column=sc.apex_x)
    ua, _ = to_base_frame(np.array([tr.apex_x_px]), np.array([tr.apex_y_px]), base=base, px_per_cm_x=PPC,
                          px_per_cm_y=PPC, correct_tilt=tilt, pivot_column=sc.apex_x)
    return u - ua[0], h, err, dt


def measure_heap(r: RenderedScene, method: str, *, hmin_px: float = 1.0) -> dict[str, float]:
    """Dry fit of one heap (all frames, both sides) from one method's surfaces, points above ``hmin_px``."""
    hh, xx, gg, errs, t = [], [], [], [], 0.0
    for k in range(len(r.images)):
        u, h, err, dt = _surface_points(r, k, method)
        t += dt
        errs.append(err)
        for side, sign in (("left", -1.0), ("right", 1.0)):
            m = (sign * u > 0) & (h > hmin_px / PPC)
            hh.append(h[m])
            xx.append(sign * u[m])
            gg += [f"{k}/{side}"] * int(m.sum())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fit warnings (e.g. an overhang far outside the data) are not the point
        fit = fit_tail(np.concatenate(hh), np.concatenate(xx), groups=np.array(gg), model=r.scene.model)
    e = np.concatenate(errs)
    c = fit.params["c"].value if "c" in fit.params else 0.0
    return {"gamma": fit.params["gamma"].value, "l_e": fit.params["l_e"].value, "c": c,
            "rms_px": float(np.sqrt(np.mean(e * e))), "mean_px": float(np.mean(e)), "time_s": t / len(r.images)}


def run(quick: bool = False, heaps: int | None = None, frames: int = 3, seed: int = 2026,
        hmin_px: float = 1.0) -> dict[str, pd.DataFrame]:
    """Measure; returns ``{"edge_bias": DataFrame}`` (columns in the module docstring)."""
    cv2.setNumThreads(1)
    n_heaps = heaps if heaps is not None else (3 if quick else 8)
    methods = ("linear", "erf", "mass") if quick else SUBPIXEL_METHODS
    fams = {k: FAMILIES[k] for k in QUICK_FAMILIES} if quick else FAMILIES
    rows = []
    for fi, (name, change) in enumerate(fams.items()):
        spec = {**BASE, **change, "n_frames": frames}
        rendered = render_heaps(spec, n_heaps, seed=seed + fi)
        truth = rendered[0].scene
        per = {m: [measure_heap(r, m, hmin_px=hmin_px) for r in rendered] for m in methods}
        t_lin = np.median([d["time_s"] for d in per["linear"]]) if "linear" in per else float("nan")
        for m, res in per.items():
            g = 100.0 * (np.array([d["gamma"] for d in res]) / truth.gamma - 1.0)
            le = 100.0 * (np.array([d["l_e"] for d in res]) / truth.l_e_cm - 1.0)
            sd_le = float(np.std(le, ddof=1)) if len(le) > 1 else float("nan")
            t = float(np.median([d["time_s"] for d in res]))
            c = np.array([d["c"] for d in res])
            rows.append({
                "family": name, "method": m,
                "gamma_bias_pct": float(g.mean()), "gamma_sd_pct": float(np.std(g, ddof=1)) if len(g) > 1 else math.nan,
                "l_e_bias_pct": float(le.mean()), "l_e_sd_pct": sd_le,
                "l_e_bias_se_pct": sd_le / math.sqrt(len(le)),
                "l_e_bias_over_hw": abs(float(le.mean())) / (1.96 * sd_le) if sd_le > 1e-3 else math.nan,
                "c_bias_pct": 100.0 * (float(c.mean()) / truth.c_per_cm - 1.0) if truth.c_per_cm else math.nan,
                "rms_px": float(np.mean([d["rms_px"] for d in res])),
                "mean_px": float(np.mean([d["mean_px"] for d in res])),
                "ms_per_frame": 1e3 * t, "time_ratio": t / t_lin,
            })
    return {"edge_bias": pd.DataFrame(rows)}


def main() -> None:
    """Print the table, one block per family."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="3 families, 3 methods, 3 heaps")
    p.add_argument("--heaps", type=int, default=None, help="independent heaps per family (default 8, quick 3)")
    p.add_argument("--frames", type=int, default=3, help="frames per heap (default 3)")
    p.add_argument("--hmin-px", type=float, default=1.0,
                   help="fit the points above this height (px; default 1; the pipeline's fit: 6)")
    args = p.parse_args()
    df = run(quick=args.quick, heaps=args.heaps, frames=args.frames, hmin_px=args.hmin_px)["edge_bias"]
    pd.set_option("display.width", 200)
    for fam, sub in df.groupby("family", sort=False):
        print(f"\n== {fam} ==")
        print(sub.drop(columns="family").to_string(index=False, float_format=lambda v: f"{v:.3g}"))


if __name__ == "__main__":
    main()
