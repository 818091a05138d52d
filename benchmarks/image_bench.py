"""Image-analysis speed and accuracy: frames/s per stage, and surface error against time per sub-pixel method.

Frames are 1200 x 1000 px, 8-bit grey, rendered by :mod:`pileimg.synthetic` (a heap of 2 mm grains at
40 px/cm with noise, blur and an illumination gradient). Everything runs on one thread
(``cv2.setNumThreads(1)``, ``OMP_NUM_THREADS=1`` when run as a script) and ``time_s`` is CPU time of
this process per frame (``time.process_time``), so the rates are per core: the median over
:data:`BATCHES` batches that cycle through all frames (so each frame arrives from memory, not from
the cache, as from a decoder), which a busy shared machine disturbs less than one long run.
Decoding is timed on an MJPG AVI of the same frames, written with :func:`pileimg.io.write_video`,
by PyAV (the luma plane) and by OpenCV (BGR, converted back to grey), one thread each.

Run ``python benchmarks/image_bench.py`` (or ``--quick``); ``pileimg bench`` calls :func:`run` with
``quick=True``. Tables returned:

``stages``
    one row per stage: ``method`` (stage), ``time_s`` (per frame), ``ms_per_frame``, ``frames_per_s``,
    ``surface_error_rms_px`` (the error column; NaN where a stage does not produce a surface). The
    extraction stages (segmentation, then coarse surface + sub-pixel refinement) add up to
    "extraction total" less a few per cent of bookkeeping; decoding is not part of it.
``subpixel``
    one row per (method, scene): ``method``, ``scene``, ``time_s`` (per frame, whole extraction),
    ``ms_per_frame``, ``surface_error_rms_px``, ``valid_fraction``.
``base``
    one row per (scene, detector): the base row's error at the apex column (px: mean, RMS and
    worst over ``n`` detections), the median reported 1-sigma ``stderr_px`` (compare with the RMS),
    and CPU time per frame: ``detect_plate`` (the plate's edge in the image), ``detect_base`` (the
    surface's bare-plate stretch) and the pipeline (both on each frame, the agreeing one of smaller
    stderr kept, combined over 5 frames; one detection per 5 frames).
``formats``
    one row per lab format (renders encoded by FFmpeg, 720 x 576, dry heap, 2 mm grains, 24 px/cm;
    DV with 16:15 pixels): fields and order found, decode frames/s (``FrameReader``, CPU),
    analysis frames/s (``run_analyze`` wall time per frame or field, end to end: probe, base on up to
    5 frames, extraction, fit and outputs), base error,
    gamma and l_e relative errors. Needs ``imageio-ffmpeg``.
"""

from __future__ import annotations

import os

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # before numpy loads its threading libraries

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from pileimg.geometry import BaseLine, find_apex, split_sides, to_base_frame
from pileimg.io.frames import Frame, FrameReader, write_video
from pileimg.calibration import calibrate, detect_base_on
from pileimg.extraction import extract_frame
from pileimg.geometry import combine_base_lines
from pileimg.plate import detect_base, detect_plate
from pileimg.scene import scene_from_mapping
from pileimg.surface import SUBPIXEL_METHODS, as_heap_bright, coarse_surface, extract_surface, refine_surface, segment_heap
from pileimg.synthetic import HeapScene, render_sequence

W, H = 1200, 1000
BASE_Y = 940.0
#: Timing batches per stage; ``time_s`` is their median.
BATCHES = 3


def _scene(**kw) -> HeapScene:
    base = dict(width=W, height=H, h_m_cm=10.0, base_y_px=BASE_Y, noise_sigma=4.0, blur_sigma_px=1.0,
                illumination_gradient=(0.3, 0.1), cell_x_px=(20.0, 1180.0))
    base.update(kw)
    return HeapScene(**base)


def _frames(scene: HeapScene, n: int, seed: int = 0):
    shifts = np.linspace(0.0, 20.0, n)
    return list(render_sequence(scene, shifts, seed=seed))


def _score(y: np.ndarray, valid: np.ndarray, truth) -> tuple[float, float]:
    yt = truth.y_true_px
    cols = np.arange(yt.size)
    m = np.isfinite(yt) & (truth.base_y_of_x - yt > 4.0) & (np.abs(cols - truth.apex_x_px) > 3)
    ok = m & valid
    e = (y - yt)[ok]
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan"), float(ok.sum() / max(1, m.sum()))


def _time(fn, reps: int) -> float:
    """CPU seconds per call of this process (one thread), the median of :data:`BATCHES` batches of
    about ``reps / BATCHES`` calls: a per-core figure that other processes on a shared machine do
    not inflate as much as wall time."""
    n = max(1, reps // BATCHES)
    for _ in range(n):  # warm up: the allocator's first large blocks cost page faults, later ones reuse memory
        fn()
    per_call = []
    for _ in range(BATCHES):
        t0 = time.process_time()
        for _ in range(n):
            fn()
        per_call.append((time.process_time() - t0) / n)
    return float(np.median(per_call))


def run(quick: bool = False, formats: bool | None = None) -> dict[str, pd.DataFrame]:
    """Measure; returns ``{"stages": ..., "subpixel": ..., "base": ..., "formats": ...}`` (see the module
    docstring). ``formats`` (default: not *quick*) adds the lab-format table (FFmpeg encodes, slower)."""
    cv2.setNumThreads(1)
    n_frames = 4 if quick else 12
    reps = 3 if quick else 10
    textured = _scene(grain_size_cm=0.2)
    frames = _frames(textured, n_frames)
    imgs = [f[0] for f in frames]
    truths = [f[1] for f in frames]

    # --- stages, default method --------------------------------------------------------------
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "bench.avi"
        write_video((im for im in imgs * (2 if quick else 5)), video, fps=25.0)
        for decoder in ("pyav", "opencv"):  # the luma plane, or OpenCV's BGR converted back to grey
            n_dec = 0
            t0 = time.process_time()
            for _ in FrameReader(video, gray=True, decoder=decoder, threads=1):
                n_dec += 1
            t_dec = (time.process_time() - t0) / max(n_dec, 1)
            rows.append({"method": f"decode (MJPG avi, grey, {decoder})", "time_s": t_dec,
                         "surface_error_rms_px": float("nan")})

    g = [as_heap_bright(im, heap_brighter=True) for im in imgs]
    k = [0]

    def seg() -> None:
        segment_heap(g[k[0] % n_frames], grain_px=8.0, base_row=BASE_Y)
        k[0] += 1

    t_seg = _time(seg, reps * n_frames)
    rows.append({"method": "segmentation (coarse mask)", "time_s": t_seg, "surface_error_rms_px": float("nan")})
    coarse = []
    for im in g:
        mask, f = segment_heap(im, grain_px=8.0, base_row=BASE_Y)
        coarse.append(coarse_surface(mask, f, W) + (f,))
    floor = np.full(W, BASE_Y)

    def refine() -> None:
        i = k[0] % n_frames
        yc, has, f = coarse[i]
        refine_surface(g[i], yc - 0.5 * f, has, half_window=3 * f + 6, floor=floor)
        k[0] += 1

    t_ref = _time(refine, reps * n_frames)
    rows.append({"method": "sub-pixel refinement (linear)", "time_s": t_ref, "surface_error_rms_px": float("nan")})
    masks = [segment_heap(im, grain_px=8.0, base_row=BASE_Y) for im in g]

    def coarse_and_refine() -> None:
        i = k[0] % n_frames
        mask, f = masks[i]
        yc, has = coarse_surface(mask, f, W)
        refine_surface(g[i], yc - 0.5 * f, has, half_window=3 * f + 6, floor=floor)
        k[0] += 1

    t_cr = _time(coarse_and_refine, reps * n_frames)
    rows.append({"method": "coarse surface + refinement (linear)", "time_s": t_cr,
                 "surface_error_rms_px": float("nan")})
    surfs = [extract_surface(im, base_y=BASE_Y, grain_px=8.0) for im in imgs]
    base = BaseLine.horizontal(BASE_Y)

    def geom() -> None:
        s = surfs[k[0] % n_frames]
        v = s.valid
        u, h = to_base_frame(s.columns[v], s.y[v], base=base, px_per_cm_x=40.0, px_per_cm_y=40.0,
                             correct_tilt=False, pivot_column=600.0)
        ua, _ = find_apex(u[h > 0.025], h[h > 0.025])
        split_sides(u, h, u_apex=ua, h_min=0.025)
        k[0] += 1

    t_geo = _time(geom, reps * n_frames)
    rows.append({"method": "geometry (base frame, apex, sides)", "time_s": t_geo, "surface_error_rms_px": float("nan")})

    def extract() -> None:
        extract_surface(imgs[k[0] % n_frames], base_y=BASE_Y, grain_px=8.0)
        k[0] += 1

    t_ext = _time(extract, reps * n_frames)
    err = np.mean([_score(s.y, s.valid, t)[0] for s, t in zip(surfs, truths)])
    rows.append({"method": "extraction total (surface, default)", "time_s": t_ext, "surface_error_rms_px": err})
    sc = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter", "base_y_px": BASE_Y,
                                       "sides": ["left", "right"]}, "material": {"grain_size_cm": 0.2}})
    cal = calibrate(imgs[:1], sc)

    def per_frame() -> None:
        i = k[0] % n_frames
        extract_frame(Frame(index=i, image=imgs[i], field=None, source="bench"), sc, cal)
        k[0] += 1

    t_all = _time(per_frame, reps * n_frames)
    rows.append({"method": "per frame: surface + profiles (pipeline)", "time_s": t_all, "surface_error_rms_px": err})
    stages = pd.DataFrame(rows)
    stages["ms_per_frame"] = 1e3 * stages["time_s"]
    stages["frames_per_s"] = 1.0 / stages["time_s"]

    # --- error against time, per sub-pixel method and scene ------------------------------------
    scenes = {
        "moderate noise (sigma 4, blur 1)": _scene(),
        "2 mm grains + noise 4": textured,
    }
    if not quick:
        scenes["strong noise (sigma 12, blur 1.5)"] = _scene(noise_sigma=12.0, blur_sigma_px=1.5)
        scenes["grains + JPEG q75"] = _scene(grain_size_cm=0.2, jpeg_quality=75)
    sub = []
    for name, hs in scenes.items():
        fr = frames if hs is textured else _frames(hs, n_frames, seed=1)
        for method in SUBPIXEL_METHODS:
            errs, fracs = [], []
            for im, tr in fr:
                s = extract_surface(im, method=method, base_y=BASE_Y, grain_px=8.0 if hs.grain_size_cm else None)
                e, fv = _score(s.y, s.valid, tr)
                errs.append(e)
                fracs.append(fv)
            j = [0]

            def one(method: str = method, fr: list = fr, hs: HeapScene = hs, j: list = j) -> None:
                im = fr[j[0] % len(fr)][0]
                extract_surface(im, method=method, base_y=BASE_Y, grain_px=8.0 if hs.grain_size_cm else None)
                j[0] += 1

            t = _time(one, reps * len(fr))
            sub.append({"method": method, "scene": name, "time_s": t, "ms_per_frame": 1e3 * t,
                        "surface_error_rms_px": float(np.mean(errs)), "valid_fraction": float(np.mean(fracs))})
    return {"stages": stages, "subpixel": pd.DataFrame(sub), "base": _base_table(scenes, frames, textured, n_frames),
            "formats": _formats_table(quick) if (not quick if formats is None else formats) else pd.DataFrame()}


def _base_table(scenes: dict, frames: list, textured: HeapScene, n_frames: int) -> pd.DataFrame:
    """Base error at the apex column per scene and detector (see the module docstring)."""
    rows = []
    for name, hs in scenes.items():
        fr = frames if hs is textured else _frames(hs, n_frames, seed=1)
        grain = 8.0 if hs.grain_size_cm else None
        for det in ("detect_plate", "detect_base"):
            errs, ses, times = [], [], []
            for im, tr in fr:
                t0 = time.process_time()
                try:
                    if det == "detect_plate":
                        first = detect_plate(im)
                        s = extract_surface(im, base_y=float(first.y_at(tr.apex_x_px)), grain_px=grain)
                        heap = np.zeros(W, bool)
                        heap[s.columns[s.valid]] = first.y_at(s.columns[s.valid]) - s.y[s.valid] > 0.5
                        b = detect_plate(im, heap_columns=heap, at_column=tr.apex_x_px)
                    else:
                        s = extract_surface(im, grain_px=grain)
                        b = detect_base(s.columns, s.y, s.valid)
                except Exception:  # a detector that finds nothing scores NaN
                    b = None
                times.append(time.process_time() - t0)
                errs.append(float("nan") if b is None else float(b.y_at(tr.apex_x_px)) - tr.base_y_px)
                ses.append(float("nan") if b is None else b.stderr_px)
            rows.append(_base_row(name, det, errs, ses, times))
        # the pipeline: both detectors per frame (pileimg.calibration.detect_base_on), combined over 5 frames
        sc = scene_from_mapping({"scene": {"px_per_cm": 40.0, "heap_brightness": "brighter"},
                                 "material": {"grain_size_cm": hs.grain_size_cm} if hs.grain_size_cm else {}})
        errs, ses, times = [], [], []
        gs = min(5, len(fr))
        for g0 in range(0, len(fr) - gs + 1, gs):
            t0 = time.process_time()
            found = []
            for k in range(g0, g0 + gs):
                b, how, apex = detect_base_on(fr[k][0], sc)
                if b is not None:
                    found.append((b, apex))
            base = combine_base_lines([f[0] for f in found], at_column=float(np.median([f[1] for f in found])))
            times.append((time.process_time() - t0) / gs)
            errs.append(float(base.y_at(fr[g0][1].apex_x_px)) - fr[g0][1].base_y_px)
            ses.append(base.stderr_px)
        rows.append(_base_row(name, f"pipeline ({gs} frames combined)", errs, ses, times))
    return pd.DataFrame(rows)


def _base_row(scene: str, method: str, errs: list, ses: list, times: list) -> dict:
    e = np.asarray(errs, dtype=float)
    return {"scene": scene, "method": method, "n": int(e.size), "base_error_mean_px": float(np.mean(e)),
            "base_error_rms_px": float(np.sqrt(np.mean(e * e))), "base_error_max_px": float(np.max(np.abs(e))),
            "stderr_px": float(np.nanmedian(ses)), "time_s_per_frame": float(np.median(times))}


def _formats_table(quick: bool) -> pd.DataFrame:
    """Decode and analysis speed, base and fit accuracy per lab format (see the module docstring)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository: its test renders
    try:
        from tests.pileimg.io.video_renders import FORMATS, encode
    except ImportError:  # imageio-ffmpeg missing, or run outside the repository
        return pd.DataFrame()
    from pileimg.runs.analyze import run_analyze

    n = 6 if quick else 16
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, case in FORMATS.items():
            ppy = 24.0
            ppx = ppy * case.sar[1] / case.sar[0]
            hs = HeapScene(width=720, height=576, px_per_cm_x=ppx, px_per_cm_y=ppy, h_m_cm=9.0, base_y_px=576 - 0.6 * ppy,
                           noise_sigma=3.0, blur_sigma_px=1.0, grain_size_cm=0.2)
            src = encode(case, hs, np.arange(n) * 1.5, Path(tmp) / name)
            t0 = time.process_time()
            n_dec = sum(1 for _ in FrameReader(src, gray=True))
            t_dec = (time.process_time() - t0) / max(n_dec, 1)
            sc = ({"px_per_cm": ppx} if ppx == ppy else {"px_per_cm_x": ppx, "px_per_cm_y": ppy})
            scene = scene_from_mapping({"scene": {**sc, "heap_brightness": "brighter"},
                                        "material": {"grain_size_cm": 0.2}})
            t0 = time.perf_counter()
            res = run_analyze(src, scene, Path(tmp) / (name + "_out"))
            t_an = time.perf_counter() - t0
            pr = res["profiles_run"]
            video = pr.record.extra["video"]
            base = pr.record.extra["base"]
            p = res["fit"].params
            rows.append({"format": name, "fields": video["fields"], "field_order": video.get("field_order"),
                         "decode_frames_per_s": 1.0 / t_dec, "analysis_frames_per_s": pr.n_frames / t_an,
                         "base_error_px": base["intercept_px"] + base["slope"] * hs.apex_x - hs.base_y,
                         "base_stderr_px": base["stderr_px"],
                         "gamma_rel_error": p["gamma"].value / hs.gamma - 1, "l_e_rel_error": p["l_e"].value / hs.l_e_cm - 1})
    return pd.DataFrame(rows)


def main() -> None:
    """Print the tables."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer frames and repetitions")
    p.add_argument("--formats", action="store_true", help="with --quick: also the lab-format table")
    args = p.parse_args()
    tables = run(quick=args.quick, formats=True if args.formats else None)
    pd.set_option("display.width", 160)
    for name, df in tables.items():
        size = "720x576 px, 16 frames (6 with --quick)" if name == "formats" else f"{W}x{H} px"
        print(f"\n== {name} ({size}, 8-bit, 1 thread) ==")
        print(df.to_string(index=False, float_format=lambda v: f"{v:.4g}"))


if __name__ == "__main__":
    main()
