"""``pileimg bench``: error-against-run-time tables and plots of every method."""

from __future__ import annotations

import argparse

from pileimg.cli import add_common, add_output_policy, out_path
from pileimg.cli._progress import stage_progress

__all__ = ["register"]

_EXAMPLES = """examples:
  pileimg bench --out bench_out      # error-against-run-time tables (CSV) and plots (PNG)
  pileimg bench --out b --only intervals   # covariance / bootstrap / budget: cost against coverage
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``bench`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser("bench", help="error-against-run-time tables of every method", epilog=_EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Run the fit, image, interval and simulator benchmarks at a size that takes a few "
                                   "minutes; write CSV tables and PNG plots.")
    p.add_argument("--out", type=out_path, required=True, help="output directory")
    p.add_argument("--only", choices=("fit", "image", "intervals", "sim"), action="append",
                   help="run only these benchmarks (repeatable); intervals: cost of each interval method "
                        "against its coverage")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_bench)


def _bench(args: argparse.Namespace) -> int:
    from pileimg.runs.bench import BENCHMARKS, run_benchmarks
    from pileimg.io.outdir import staged_output

    names = args.only or list(BENCHMARKS)
    with (staged_output(args.out, command="bench", force=args.force) as stage,
          stage_progress(args, names, "bench") as on_stage):
        written = run_benchmarks(stage.path, only=names, on_start=on_stage)
    for path in written:
        print(stage.shown(path))
    return 0
