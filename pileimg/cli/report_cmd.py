"""``pileimg report``, ``compare``, ``demo`` and ``bench``: the user-facing whole."""

from __future__ import annotations

import argparse
import logging
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pileimg.cli import add_common, add_output_policy, out_path, show_progress
from pileimg.errors import InputError

log = logging.getLogger(__name__)

_REPORT_EXAMPLES = """examples:
  pileimg report out/analyze out/simulate --out report.html
  pileimg report out/compare --out compare.html --title "Lead spheres vs LGA"
"""

_COMPARE_EXAMPLES = """examples:
  pileimg analyze video.avi --scene scene.toml --out out/exp
  pileimg simulate --size 128 --particles 4000 --samples 4 --seed 1 --out out/sim
  pileimg compare out/exp out/sim --out out/compare
"""

_DEMO_EXAMPLES = """examples:
  pileimg demo --out demo_out        # the whole flow on data_samples/ and a small simulation
  pileimg demo --out demo_out -q     # no progress bars
"""

_BENCH_EXAMPLES = """examples:
  pileimg bench --out bench_out      # error-against-run-time tables (CSV) and plots (PNG)
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the report, compare, demo and bench sub-commands."""
    fmt = argparse.RawDescriptionHelpFormatter

    p = sub.add_parser("report", help="build an HTML report from earlier run directories", epilog=_REPORT_EXAMPLES, formatter_class=fmt,
                       description="Build one self-contained HTML report (figures embedded) from the outputs of earlier runs, without recomputing.")
    p.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR", help="output directories of profiles/analyze/simulate/compare/bench")
    p.add_argument("--out", type=out_path, required=True, help="the HTML file to write")
    p.add_argument("--title", default="pileimg report", help="page title")
    add_common(p)
    p.set_defaults(func=_report)

    p = sub.add_parser("compare", help="fit an experiment and a simulation side by side", epilog=_COMPARE_EXAMPLES, formatter_class=fmt,
                       description="Run the same fitter on an experiment and a simulation; write a side-by-side table (γ, θ, l_e, r, c') with CIs and an overlay of δ(h), heights normalised by grain size.")
    p.add_argument("exp_dir", type=Path, metavar="EXP_DIR", help="output directory of 'pileimg analyze' (or 'profiles')")
    p.add_argument("sim_dir", type=Path, metavar="SIM_DIR", help="output directory of 'pileimg simulate'")
    p.add_argument("--out", type=out_path, required=True, help="output directory")
    p.add_argument("--model", choices=("auto", "dry", "wet", "both"), default="both",
                   help="tail model(s) to fit; auto: both with error budgets and a dry/wet verdict per dataset (default both)")
    p.add_argument("--exp-grain-size", type=float, default=None, metavar="L_CM", help="experiment grain size in cm (default: from the run's scene)")
    p.add_argument("--bootstrap", type=int, default=200, metavar="B",
                   help="ci95 from B resamples of whole profiles (default 200; 0: the fitter's covariance, too narrow for correlated residuals)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_compare)

    p = sub.add_parser("demo", help="run the whole flow on the bundled data_samples", epilog=_DEMO_EXAMPLES, formatter_class=fmt,
                       description="Analyse the bundled sample video (--model auto), run a small simulation, compare them and write DIR/report.html.")
    p.add_argument("--out", type=out_path, default=Path("demo_out"), help="output directory (default demo_out)")
    p.add_argument("--seed", type=int, default=2024, help="seed of the demo simulation")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_demo)

    p = sub.add_parser("bench", help="error-against-run-time tables of every method", epilog=_BENCH_EXAMPLES, formatter_class=fmt,
                       description="Run the fit, image and simulator benchmarks at a size that takes a few minutes; write CSV tables and PNG plots.")
    p.add_argument("--out", type=out_path, required=True, help="output directory")
    p.add_argument("--only", choices=("fit", "image", "sim"), action="append", help="run only these benchmarks (repeatable)")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_bench)


def _report(args: argparse.Namespace) -> int:
    from pileimg.io.atomic import write_text_atomic
    from pileimg.io.rundir import load_run_dir
    from pileimg.report import render_report

    from pileimg.io.outdir import check_out_file

    check_out_file(args.out, option="--out")
    runs = [load_run_dir(d) for d in args.run_dirs]
    write_text_atomic(args.out, render_report(runs, title=args.title))
    log.info("wrote %s", args.out)
    return 0


def _compare(args: argparse.Namespace) -> int:
    from pileimg.runs.compare import compare_run_dirs

    from pileimg.io.outdir import staged_output
    from pileimg.io.rundir import read_run_json

    if args.bootstrap < 0:
        raise InputError(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.exp_grain_size is not None and not (math.isfinite(args.exp_grain_size) and args.exp_grain_size > 0):
        raise InputError(f"--exp-grain-size must be a finite number of cm > 0, got {args.exp_grain_size}")
    for d in (args.exp_dir, args.sim_dir):
        if not d.is_dir():
            raise InputError(f"{d}: not a run directory")
    exp_cmd = read_run_json(args.exp_dir).get("command")
    sim_cmd = read_run_json(args.sim_dir).get("command")
    with staged_output(args.out, command="compare", force=args.force) as stage:
        if exp_cmd == "simulate":
            log.warning("EXP_DIR %s holds a simulation (its run.json says 'simulate'); it is compared as the experiment",
                        args.exp_dir)
        if sim_cmd in ("profiles", "analyze"):
            log.warning("SIM_DIR %s holds an experiment (its run.json says %r); it is compared as the simulation",
                        args.sim_dir, sim_cmd)
        compare_run_dirs(args.exp_dir, args.sim_dir, out_dir=stage.path, model=args.model,
                         exp_grain_size=args.exp_grain_size, bootstrap=args.bootstrap, seed=args.seed)
    return 0


def _stage_bar(args: argparse.Namespace, names: list[str], desc: str) -> tuple[Any, Callable[[str], None] | None]:
    """A tqdm bar over named stages (None with -q or off a terminal) and its on_stage callback."""
    if not show_progress(args):
        return None, None
    from tqdm import tqdm

    bar = tqdm(total=len(names), desc=desc, unit="stage", leave=False)
    started: list[str] = []

    def on_stage(name: str) -> None:
        if started:
            bar.update(1)
        started.append(name)
        bar.set_postfix_str(name)

    return bar, on_stage


def _demo(args: argparse.Namespace) -> int:
    from pileimg.runs.demo import DEMO_STAGES, run_demo
    from pileimg.io.outdir import staged_output

    if not 0 <= args.seed < 2**64:
        raise InputError(f"--seed must be in [0, 2**64), got {args.seed}")
    # staged like every run (the demo's sub-runs name each other by relative paths): an earlier
    # demo in DIR is replaced only when this one succeeds
    with staged_output(args.out, command="demo", force=args.force, resumable=False) as stage:
        bar, on_stage = _stage_bar(args, list(DEMO_STAGES), "demo")
        try:
            report = run_demo(stage.path, seed=args.seed, on_stage=on_stage)
        finally:
            if bar is not None:
                bar.close()
    print(f"report: {stage.shown(report)}")
    return 0


def _bench(args: argparse.Namespace) -> int:
    from pileimg.runs.bench import BENCHMARKS, run_benchmarks

    from pileimg.io.outdir import staged_output

    names = args.only or list(BENCHMARKS)
    with staged_output(args.out, command="bench", force=args.force) as stage:
        bar, on_stage = _stage_bar(args, names, "bench")
        try:
            written = run_benchmarks(stage.path, only=names, on_start=on_stage)
        finally:
            if bar is not None:
                bar.close()
    for path in written:
        print(stage.shown(path))
    return 0
