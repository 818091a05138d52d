"""``pileimg fit``: fit the dry or wet tail model to a profile table.

Contract (other tools rely on it)::

    pileimg fit PROFILES.csv|.parquet --model dry|wet|auto [--gamma G] [--eta E] [--grain-size L]
                [--hmin H] --json OUT.json

writes ``{"model", "params": {"gamma": {"value", "stderr", "ci95": [lo, hi]}, "l_e", "c",
"c_prime", ...}, "units", "n_points", "method", "runtime_s", ...}`` plus the run's
provenance under ``"provenance"``. ``--model auto`` adds ``"selection"`` and makes the shared
parameters' ``stderr``/``ci95`` the totals of their ``"budget"``. With ``--by`` the document is
``{"by": COLUMN, "fits": {VALUE: <the document above>}, "provenance": ...}``.
"""

from __future__ import annotations

import argparse
import json
import sys

from pileimg.checks import FINITE, NON_NEGATIVE, POSITIVE
from pileimg.cli import add_common, out_path
from pileimg.runs.fit import BY_COLUMNS, FIT_METHODS, MODELS

__all__ = ["register", "run_fit"]

_EXAMPLES = """examples:
  pileimg fit profiles.csv --model dry --json fit.json
  pileimg fit sim.parquet --model dry --gamma 1.7320508 --hmin 5 --json fit.json
  pileimg fit wet.csv --model wet --eta 0.002 --grain-size 1 --json fit.json
  pileimg fit profiles.csv --model dry --by side --json fits_by_side.json
"""


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``fit`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "fit",
        help="fit the tail model (dry eq. 3 / wet eq. 6) to a profile table",
        description="Fit x(h) of Alonso & Herrmann (1996) to the profiles of a table (columns sample, time, side, h, x). "
        "All profiles are fitted jointly (one offset h_m each, gamma, l_e, c shared) unless --by is given.",
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("profiles", metavar="PROFILES", help="profile table, .csv or .parquet")
    p.add_argument("--model", choices=MODELS, default="dry",
                   help="tail model; auto fits both with error budgets and writes a dry/wet selection (default: dry)")
    p.add_argument("--gamma", type=POSITIVE.parse, default=None, help="hold gamma = tan(theta) fixed (lattice: 1.7320508)")
    p.add_argument("--eta", type=POSITIVE.parse, default=None, help="blocking probability eta: report c_prime (wet model)")
    p.add_argument("--grain-size", type=POSITIVE.parse, default=1.0, help="grain size l for r = l/l_e and c_prime (default: 1)")
    p.add_argument("--hmin", type=FINITE.parse, default=None, help="drop points with h < HMIN (the foot of the heap)")
    p.add_argument("--method", choices=FIT_METHODS, default="linear", help="fit method (default: linear)")
    p.add_argument("--fit-h0", action="store_true", help="also fit the origin h0 of the heights (linear method)")
    p.add_argument("--by", choices=BY_COLUMNS, default=None, help="fit each value of this column separately")
    p.add_argument("--bootstrap", type=NON_NEGATIVE.parse, default=0, metavar="B", help="bootstrap resamples for the uncertainties (default: 0)")
    p.add_argument("--seed", type=NON_NEGATIVE.parse, default=None, help="seed of the bootstrap")
    p.add_argument("--json", dest="json_out", type=out_path, metavar="OUT.json", default=None,
                   help="write the result here (default: print it on stdout)")
    add_common(p)
    p.set_defaults(func=run_fit)


def run_fit(args: argparse.Namespace) -> int:
    """Run ``pileimg fit`` (:func:`pileimg.runs.fit.run_fit`; errors are raised as PileimgError).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of ``pileimg fit``.

    Returns
    -------
    int
        The exit code (0).
    """
    from pileimg.io.outdir import check_out_file
    from pileimg.runs.fit import FitOptions, run_fit as run

    opts = FitOptions(model=args.model, gamma=args.gamma, eta=args.eta, grain_size=args.grain_size, hmin=args.hmin,
                          method=args.method, fit_h0=args.fit_h0, by=args.by, bootstrap=args.bootstrap, seed=args.seed)
    if args.json_out:
        check_out_file(args.json_out, option="--json")  # before the work, not after it
    done = run(args.profiles, opts, json_out=args.json_out or None)
    if args.json_out:
        if not args.quiet:
            print(done.report())
            print(f"wrote {args.json_out}")
    else:
        print(json.dumps(done.summary(), indent=2, allow_nan=False), file=sys.stdout)
    return 0
