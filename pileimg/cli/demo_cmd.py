"""``pileimg demo``: the whole flow on the bundled data_samples and a small simulation."""

from __future__ import annotations

import argparse
from pathlib import Path

from pileimg.cli import add_common, add_output_policy, out_path
from pileimg.cli._progress import stage_progress
from pileimg.errors import InputError

__all__ = ["register"]

_EXAMPLES = """examples:
  pileimg demo --out demo_out        # the whole flow on data_samples/ and a small simulation
  pileimg demo --out demo_out -q     # no progress bars
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``demo`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser("demo", help="run the whole flow on the bundled data_samples", epilog=_EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Analyse the bundled sample video (--model auto), run a small simulation, compare them and write DIR/report.html.")
    p.add_argument("--out", type=out_path, default=Path("demo_out"), help="output directory (default demo_out)")
    p.add_argument("--seed", type=int, default=2024, help="seed of the demo simulation")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_demo)


def _demo(args: argparse.Namespace) -> int:
    from pileimg.runs.demo import DEMO_STAGES, demo_headline, run_demo
    from pileimg.io.outdir import staged_output

    if not 0 <= args.seed < 2**64:
        raise InputError(f"--seed must be in [0, 2**64), got {args.seed}")
    # staged like every run (the demo's sub-runs name each other by relative paths): an earlier
    # demo in DIR is replaced only when this one succeeds
    with (staged_output(args.out, command="demo", force=args.force, resumable=False) as stage,
          stage_progress(args, list(DEMO_STAGES), "demo") as on_stage):
        report = run_demo(stage.path, seed=args.seed, on_stage=on_stage)
        headline = demo_headline(stage.path)
    print(headline)
    print(f"report: {stage.shown(report)}")
    return 0
