"""``pileimg compare``: the same fitter on an experiment and a simulation, side by side."""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

from pileimg.cli import add_common, add_output_policy, out_path
from pileimg.errors import InputError

__all__ = ["register"]

log = logging.getLogger(__name__)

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
    p.add_argument("--exp-grain-size", type=float, default=None, metavar="L_CM", help="experiment grain size in cm (default: from the run's scene)")
    p.add_argument("--bootstrap", type=int, default=200, metavar="B",
                   help="ci95 from B resamples of whole profiles (default 200; 0: the fitter's covariance, too narrow for correlated residuals)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    add_output_policy(p)
    add_common(p)
    p.set_defaults(func=_compare)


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
