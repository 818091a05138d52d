"""How the cost of ``pileimg profiles`` / ``pileimg analyze`` grows with the length of a video.

Videos: a dry heap rendered by :mod:`pileimg.synthetic` at 1200 x 1000 px, 40 px/cm, MJPG AVI at
25 fps, growing 0.06 px (0.015 mm) a frame, so that the heap stays inside the frame over 3000
frames (180 px of growth); the shorter videos are the first frames of the longest, copied out of
it packet by packet (no re-encoding). Plus an interlaced case: PAL DV (720 x 576, 16:15 pixels,
bottom field first, encoded by FFmpeg), analysed as two fields a frame. The scenes give only
``px_per_cm`` (``_x``/``_y`` for DV), ``heap_brightness`` and the grain size.

Each measurement runs as its own command in a subprocess, side by side with a bare decode loop of
the same file (OpenCV ``read`` + grey conversion, the issue's floor), so that the ratios hold on a
busy machine. At the start and the end the script prints how much faster as many busy processes
as cores get through their work than one alone (the parallelism the machine offers then; other
jobs take the rest):

``bare``      the OpenCV loop;
``decode``    PyAV's decode of the luma plane (:class:`pileimg.io.frames.FrameReader`), no analysis;
``profiles``  ``pileimg profiles`` (calibration, decoding, extraction in worker processes, tables);
              with ``--sequential`` also ``profiles_w1``: the same with ``--workers 1`` (one process);
``analyze``   ``pileimg analyze`` (default ``--model auto``: the above, the edge-method spread, both
              fits with their error budgets, outputs).

Columns: ``time_s`` (wall), ``cpu_s`` (user + system of the command and its worker processes),
``peak_rss_mb`` (peak RSS of the command's own process, ``VmHWM``), ``tree_pss_mb`` (peak of the
PSS summed over its process tree, workers included, sampled every 0.1 s: shared pages, libraries
and the shared frame block, count once), ``ratio`` (``time_s`` over the bare loop's on the same
file, in the same run), ``exponent`` (growth exponent: slope of log time against log frames from
the previous size). ``analyze`` rows also split its time by stage from its
``run.json`` (``timings_s``): ``extract_s`` (calibrate, decode+extract, write tables, finish),
``fit_s`` (the fit with its budget: the ``analyze`` stage less ``edge-spread``; its growth
exponent ``fit_exponent``), ``edge_s``.

Usage::

    python benchmarks/video_scaling.py                          # 100, 300, 1000, 3000 frames + DV 300
    python benchmarks/video_scaling.py --sizes 100 300 --dv 100 --analyze-max 300
    python benchmarks/video_scaling.py --work /tmp/vs           # keep (and reuse) the rendered videos

Rendering the 3000-frame video takes several minutes (once, with ``--work``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

GROWTH_PX = 0.06  # heap growth per frame (px): 180 px over 3000 frames keeps the heap in the frame
SIZES = (100, 300, 1000, 3000)
_HEAP = dict(model="dry", gamma=0.98, l_e_cm=0.15, h_m_cm=9.0, grain_size_cm=0.05, heap_brightness="brighter",
             noise_sigma=2.0, blur_sigma_px=1.0)
_SCENE = '[scene]\npx_per_cm = 40.0\nheap_brightness = "brighter"\n\n[material]\ngrain_size_cm = 0.05\n'
_DV_SCENE = ('[scene]\npx_per_cm_x = 22.5\npx_per_cm_y = 24.0\nheap_brightness = "brighter"\n\n'
             '[material]\ngrain_size_cm = 0.2\n')

_BARE = """
import sys, cv2
cap = cv2.VideoCapture(sys.argv[1]); n = 0
while True:
    ok, img = cap.read()
    if not ok:
        break
    cv2.cvtColor(img, cv2.COLOR_BGR2GRAY); n += 1
print(n)
"""
_DECODE = """
import sys
from pileimg.io.frames import FrameReader
print(sum(1 for _ in FrameReader(sys.argv[1], gray=True)))
"""


def render(work: Path, n_max: int) -> Path:
    """The longest MJPG video (rendered once into *work*, reused when its parameters match)."""
    from pileimg.synthetic import HeapScene, write_scene

    out = work / f"heap_{n_max}"
    stamp = json.dumps({"heap": _HEAP, "growth": GROWTH_PX, "n": n_max, "seed": 7}, sort_keys=True)
    if (out / "heap.avi").is_file() and (out / "stamp.json").is_file() and (out / "stamp.json").read_text() == stamp:
        return out / "heap.avi"
    t0 = time.perf_counter()
    truth = write_scene(HeapScene(**_HEAP), np.arange(n_max) * GROWTH_PX, out, seed=7, video_name="heap.avi")
    truth.pop("y_true_px", None)
    (out / "truth.json").write_text(json.dumps(truth))
    (out / "scene.toml").write_text(_SCENE)
    (out / "stamp.json").write_text(stamp)
    print(f"rendered {n_max} frames in {time.perf_counter() - t0:.0f} s", flush=True)
    return out / "heap.avi"


def prefix(src: Path, n: int, work: Path) -> Path:
    """The first *n* frames of the MJPG *src*, copied packet by packet (every MJPG packet is a frame)."""
    import av

    d = work / f"heap_{n}"
    dst = d / "heap.avi"
    if dst.is_file() and (d / "n.txt").is_file() and (d / "n.txt").read_text() == f"{n} of {src}":
        return dst
    d.mkdir(parents=True, exist_ok=True)
    with av.open(str(src)) as inp, av.open(str(dst), "w") as out:
        s_in = inp.streams.video[0]
        s_out = out.add_stream_from_template(s_in)
        k = 0
        for packet in inp.demux(s_in):
            if packet.size == 0:
                continue
            if k == n:
                break
            packet.stream = s_out
            out.mux(packet)
            k += 1
    (d / "scene.toml").write_text(_SCENE)
    (d / "n.txt").write_text(f"{n} of {src}")
    return dst


def render_dv(work: Path, n: int) -> Path:
    """PAL DV, interlaced (bottom field first), 16:15 pixels, encoded by FFmpeg (imageio-ffmpeg's binary)."""
    import imageio_ffmpeg

    from pileimg.synthetic import HeapScene, render_sequence

    d = work / f"dv_{n}"
    path = d / "heap.dv"
    if path.is_file():
        return path
    d.mkdir(parents=True, exist_ok=True)
    hs = HeapScene(**{**_HEAP, "grain_size_cm": 0.2, "h_m_cm": 5.0}, width=720, height=576, px_per_cm_x=22.5,
                   px_per_cm_y=24.0, base_y_px=560.0, interlaced=True)
    s = np.arange(n) * GROWTH_PX
    shifts = np.stack([s + GROWTH_PX / 2, s], axis=1)  # bottom field first: the top field is the later one
    cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "gray",
           "-s", "720x576", "-r", "25", "-i", "-", "-vf", "setsar=16/15,setfield=bff", "-pix_fmt", "yuv420p",
           "-c:v", "dvvideo", str(path)]
    with subprocess.Popen(cmd, stdin=subprocess.PIPE) as proc:
        assert proc.stdin is not None
        for img, _ in render_sequence(hs, shifts, seed=7):
            proc.stdin.write(np.ascontiguousarray(img).tobytes())
        proc.stdin.close()
        if proc.wait() != 0:
            raise RuntimeError("ffmpeg failed to write the DV file")
    (d / "scene.toml").write_text(_DV_SCENE)
    return path


def _memory(pid: int) -> tuple[int, int]:
    """(peak RSS of the command's own process so far: VmHWM, PSS summed over its process tree now), bytes."""
    import psutil

    hwm = 0
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    hwm = int(line.split()[1]) * 1024
        p = psutil.Process(pid)
        procs = [p, *p.children(recursive=True)]
    except (OSError, psutil.Error):
        return hwm, 0
    pss = 0
    for q in procs:
        try:
            pss += q.memory_full_info().pss
        except (psutil.Error, AttributeError):
            pass
    return hwm, pss


def measure(cmd: list[str], *, timeout: float) -> dict[str, float]:
    """Wall time, CPU time (with the waited-for children) and peak memory of *cmd*.

    Memory: the peak RSS of the command's process (``VmHWM``) and the peak of the PSS summed over
    its process tree (worker processes included; PSS shares each shared page out among the
    processes that map it, so that libraries and the shared frame block count once), sampled
    every 0.1 s.
    """
    peak = [0, 0]
    errfile = tempfile.TemporaryFile(mode="w+")
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=errfile, text=True)
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            hwm, pss = _memory(proc.pid)
            peak[0], peak[1] = max(peak[0], hwm), max(peak[1], pss)
            done.wait(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        _, status, usage = os.wait4(proc.pid, 0) if timeout <= 0 else _wait4(proc, timeout)
    finally:
        done.set()
        sampler.join()
    wall = time.perf_counter() - t0
    errfile.seek(0)
    err = errfile.read()
    errfile.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd[:4])}... failed ({proc.returncode}): {err.strip()[-500:]}")
    return {"time_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime, "peak_rss_mb": peak[0] / 2**20,
            "tree_pss_mb": peak[1] / 2**20}


def _wait4(proc: subprocess.Popen[str], timeout: float) -> tuple[int, int, os.struct_rusage]:
    deadline = time.monotonic() + timeout
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            return pid, status, usage
        if time.monotonic() > deadline:
            proc.kill()
            os.wait4(proc.pid, 0)
            raise TimeoutError(f"{proc.args!r} ran past {timeout:.0f} s")
        time.sleep(0.05)


_SPIN = """
import sys, time
from concurrent.futures import ProcessPoolExecutor
def spin(n):
    s = 0
    for i in range(n):
        s += i
    return s
if __name__ == "__main__":
    n, k = 10_000_000, int(sys.argv[1])
    ratios = []
    with ProcessPoolExecutor(k) as ex:
        list(ex.map(spin, [1000] * k))
        for _ in range(3):  # the median of three: other jobs come and go
            t = time.perf_counter(); spin(n); one = time.perf_counter() - t
            t = time.perf_counter(); list(ex.map(spin, [n] * k)); many = time.perf_counter() - t
            ratios.append(k * one / many)
    print(sorted(ratios)[1])
"""


def available_speedup(cores: int) -> float:
    """How many times faster *cores* busy processes get through their work than one alone, now.

    On a machine shared with other work this is what parallel extraction can gain at best (it
    is *cores* on an idle machine).
    """
    out = subprocess.run([sys.executable, "-c", _SPIN, str(cores)], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


def _pileimg(command: str, video: Path, out: Path) -> list[str]:
    exe = Path(sys.executable).with_name("pileimg")
    head = [str(exe)] if exe.is_file() else [sys.executable, "-c", "import sys; from pileimg.cli import run; run()"]
    return [*head, command, str(video), "--scene", str(video.with_name("scene.toml")), "--out", str(out), "-q",
            "--force"]


def _stage_times(run_json: Path) -> dict[str, float]:
    t = json.loads(run_json.read_text()).get("timings_s", {})
    extract = sum(t.get(k, 0.0) for k in ("calibrate", "decode+extract", "write tables", "finish"))
    edge = t.get("edge-spread", 0.0)
    return {"extract_s": extract, "edge_s": edge, "fit_s": max(0.0, t.get("analyze", 0.0) - edge),
            **{f"t[{k}]": float(v) for k, v in t.items()}}


def run_case(name: str, video: Path, frames: int, work: Path, *, analyze: bool, timeout: float,
             sequential: bool = False) -> list[dict]:
    """The bare loop, PyAV's decode, ``profiles`` (and ``--workers 1``) and (``analyze``) ``analyze`` on one file."""
    py = sys.executable
    cases = [("bare", [py, "-c", _BARE, str(video)]), ("decode", [py, "-c", _DECODE, str(video)]),
             ("profiles", _pileimg("profiles", video, work / f"out_{name}_p"))]
    if sequential:
        cases.append(("profiles_w1", [*_pileimg("profiles", video, work / f"out_{name}_s"), "--workers", "1"]))
    if analyze:
        cases.append(("analyze", _pileimg("analyze", video, work / f"out_{name}_a")))
    rows = []
    for stage, cmd in cases:
        m = measure(cmd, timeout=timeout)
        row = {"case": name, "frames": frames, "stage": stage, **m}
        out = {"profiles": "p", "profiles_w1": "s", "analyze": "a"}.get(stage)
        if out is not None:
            row.update(_stage_times(work / f"out_{name}_{out}" / "run.json"))
        rows.append(row)
        print(f"  {name:>9s} {stage:9s} {m['time_s']:8.1f} s  cpu {m['cpu_s']:8.1f} s  rss {m['peak_rss_mb']:6.0f} MB  "
              f"tree pss {m['tree_pss_mb']:6.0f} MB", flush=True)
    bare = rows[0]["time_s"]
    for r in rows:
        r["ratio"] = r["time_s"] / bare
    return rows


def exponents(df: pd.DataFrame) -> pd.DataFrame:
    """Growth exponents from one size to the next (MJPG cases): of each stage's time (``exponent``) and,
    for ``analyze``, of its fit with the budget (``fit_exponent``)."""
    df = df.copy()
    df["exponent"] = np.nan
    df["fit_exponent"] = np.nan
    mjpg = df[df["case"].str.startswith("mjpg")]
    for _, g in mjpg.groupby("stage"):
        g = g.sort_values("frames")
        prev = None
        for idx, r in g.iterrows():
            if prev is not None:
                grow = math.log(r["frames"] / prev["frames"])
                df.loc[idx, "exponent"] = math.log(r["time_s"] / prev["time_s"]) / grow
                if r.get("fit_s", 0) and prev.get("fit_s", 0) and r["fit_s"] > 0 and prev["fit_s"] > 0:
                    df.loc[idx, "fit_exponent"] = math.log(r["fit_s"] / prev["fit_s"]) / grow
            prev = r
    return df


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES), help="frames of the MJPG videos")
    ap.add_argument("--dv", type=int, default=300, help="frames of the interlaced DV video (0: none)")
    ap.add_argument("--analyze-max", type=int, default=None, metavar="N",
                    help="run 'pileimg analyze' only up to N frames (default: all sizes)")
    ap.add_argument("--work", type=Path, default=None, help="folder for the videos and outputs (kept; default: temporary)")
    ap.add_argument("--timeout", type=float, default=3600.0, help="seconds per command")
    ap.add_argument("--csv", type=Path, default=None, help="also write the table here")
    ap.add_argument("--sequential", action="store_true", help="also run 'pileimg profiles --workers 1'")
    args = ap.parse_args()
    tmp = None
    if args.work is None:
        tmp = tempfile.mkdtemp(prefix="video_scaling_")
        work = Path(tmp)
    else:
        work = args.work
        work.mkdir(parents=True, exist_ok=True)
    try:
        sizes = sorted(set(args.sizes))
        longest = render(work, sizes[-1])
        cores = os.cpu_count() or 1
        speedup = [available_speedup(cores)]
        print(f"{cores} cores; {cores} busy processes run {speedup[0]:.2f} times as fast as one, now", flush=True)
        rows: list[dict] = []
        for n in sizes:
            video = longest if n == sizes[-1] else prefix(longest, n, work)
            print(f"MJPG 1200 x 1000, {n} frames", flush=True)
            rows += run_case(f"mjpg_{n}", video, n, work, timeout=args.timeout, sequential=args.sequential,
                             analyze=args.analyze_max is None or n <= args.analyze_max)
        if args.dv:
            dv = render_dv(work, args.dv)
            print(f"DV 720 x 576 interlaced, {args.dv} frames ({2 * args.dv} fields)", flush=True)
            rows += run_case(f"dv_{args.dv}", dv, args.dv, work, timeout=args.timeout,
                             analyze=args.analyze_max is None or args.dv <= args.analyze_max)
        speedup.append(available_speedup(cores))
        print(f"at the end: {speedup[1]:.2f} times as fast (on an idle machine: {cores})", flush=True)
        df = exponents(pd.DataFrame(rows))
        cols = ["case", "frames", "stage", "time_s", "cpu_s", "peak_rss_mb", "tree_pss_mb", "ratio", "exponent",
                "extract_s", "fit_s", "edge_s", "fit_exponent"]
        with pd.option_context("display.width", 200, "display.max_columns", 20, "display.float_format", "{:.3g}".format):
            print(df[[c for c in cols if c in df.columns]].to_string(index=False))
        if args.csv is not None:
            df.to_csv(args.csv, index=False)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
