"""``pileimg compare``: the same fitter on an experiment and a simulation, side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

from pileimg.checks import NON_NEGATIVE, POSITIVE
from pileimg.cli import add_common, add_output_policy, out_path

__all__ = ["register"]

_EXAMPLES = """examples:
  pileimg analyze video.avi --scene scene.toml --out out/exp
  pileimg simulate --size 128 --particles 4000 --samples 4 --seed 1 --out out/sim
  pileimg compare out/exp out/sim --out out/compare
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``compare`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser("compare", help="fit an experiment and a simulation side by side", epilog=_EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Run the same fitter on an experiment and a simulation; write a side-by-side table (γ, θ, l_e, r, c') with CIs and an overlay of δ(h), heights normalised by grain size.")
    p.add_argument("exp_dir", type=Path, metavar="EXP_DIR", help="output directory of 'pileimg analyze' (or 'profiles')")
    p.add_argument("sim_dir", type=Path, metavar="SIM_DIR", help="output directory of 'pileimg simulate'")
    p.add_argument("--out", type=out_path, required=True, help="output directory")
    p.add_argument("--model", choices=("auto", "dry", "wet", "both"), default="both",
                   help="tail model(s) to fit; auto: both with error budgets and a dry/wet verdict per dataset (default both)")
    p.add_argument("--exp-grain-size", type=POSITIVE.parse, default=None, metavar="L_CM", help="experiment grain size in cm (default: from the run's scene)")
    p.add_argument("--bootstrap", type=NON_NEGATIVE.parse, default=200, metavar="B",
                   help="ci95 from B resamples of whole profiles (default 200; 0: the fitter's covariance, too narrow for correlated residuals)")
    p.add_argument("--seed", type=NON_NEGATIVE.parse, default=0, help="seed of the bootstrap (default 0)")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_compare)


def _compare(args: argparse.Namespace) -> int:
    from pileimg.io.outdir import staged_output
    from pileimg.io.rundir import load_run_dir
    from pileimg.runs.compare import compare_run_dirs

    # read (and check) both directories before the output directory is staged
    exp, sim = load_run_dir(args.exp_dir), load_run_dir(args.sim_dir)
    with staged_output(args.out, command="compare", force=args.force) as stage:
        compare_run_dirs(exp, sim, out_dir=stage.path, model=args.model, exp_grain_size=args.exp_grain_size,
                         bootstrap=args.bootstrap, seed=args.seed)
    return 0
