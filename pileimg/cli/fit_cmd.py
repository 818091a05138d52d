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
import logging
import math
import sys
import warnings
from typing import Any

from pileimg.cli import add_common, out_path
from pileimg.errors import InputError

__all__ = ["register", "run_fit"]

log = logging.getLogger("pileimg.cli.fit")

_EXAMPLES = """examples:
  pileimg fit profiles.csv --model dry --json fit.json
  pileimg fit sim.parquet --model dry --gamma 1.7320508 --hmin 5 --json fit.json
  pileimg fit wet.csv --model wet --eta 0.002 --grain-size 1 --json fit.json
  pileimg fit profiles.csv --model dry --by side --json fits_by_side.json
"""


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(v) and v > 0.0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return v


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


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
    p.add_argument("--model", choices=("auto", "dry", "wet"), default="dry",
                   help="tail model; auto fits both with error budgets and writes a dry/wet selection (default: dry)")
    p.add_argument("--gamma", type=_positive, default=None, help="hold gamma = tan(theta) fixed (lattice: 1.7320508)")
    p.add_argument("--eta", type=_positive, default=None, help="blocking probability eta: report c_prime (wet model)")
    p.add_argument("--grain-size", type=_positive, default=1.0, help="grain size l for r = l/l_e and c_prime (default: 1)")
    p.add_argument("--hmin", type=_finite, default=None, help="drop points with h < HMIN (the foot of the heap)")
    p.add_argument("--method", choices=("linear", "odr", "nls"), default="linear", help="fit method (default: linear)")
    p.add_argument("--fit-h0", action="store_true", help="also fit the origin h0 of the heights (linear method)")
    p.add_argument("--by", choices=("sample", "time", "side"), default=None, help="fit each value of this column separately")
    p.add_argument("--bootstrap", type=int, default=0, metavar="B", help="bootstrap resamples for the uncertainties (default: 0)")
    p.add_argument("--seed", type=int, default=None, help="seed of the bootstrap")
    p.add_argument("--json", dest="json_out", type=out_path, metavar="OUT.json", default=None,
                   help="write the result here (default: print it on stdout)")
    add_common(p)
    p.set_defaults(func=run_fit)


def run_fit(args: argparse.Namespace) -> int:
    """Run ``pileimg fit`` (errors are raised as PileimgError).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of ``pileimg fit``.

    Returns
    -------
    int
        The exit code (0).
    """
    from pileimg.fit import fit_profiles
    from pileimg.io.atomic import write_json_atomic
    from pileimg.io.outdir import check_out_file
    from pileimg.io.tables import read_profiles
    from pileimg.provenance import RunRecord

    if args.bootstrap < 0:
        raise InputError(f"--bootstrap must be >= 0, got {args.bootstrap}")
    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.json_out:
        check_out_file(args.json_out, option="--json")  # before the work, not after it
    params = {
        "profiles": str(args.profiles), "model": args.model, "gamma": args.gamma, "eta": args.eta,
        "grain_size": args.grain_size, "hmin": args.hmin, "method": args.method, "fit_h0": args.fit_h0,
        "by": args.by, "bootstrap": args.bootstrap,
    }
    record = RunRecord("fit", params, seed=args.seed)
    with record.timer.stage("read"):
        table = read_profiles(args.profiles)
    record.ran("read", f"{len(table)} points, {table.n_profiles} profile(s), unit {table.length_unit}")
    kw = dict(gamma=args.gamma, eta=args.eta, grain_size=args.grain_size, hmin=args.hmin, method=args.method,
              fit_h0=args.fit_h0)
    if args.bootstrap:
        kw.update(bootstrap=args.bootstrap, rng=args.seed)
        record.ran("bootstrap", f"B = {args.bootstrap} requested")
    else:
        record.skipped("bootstrap", "not requested (--bootstrap 0): covariance uncertainties")
    if args.model == "auto" and (args.by or args.method != "linear" or args.fit_h0 or args.bootstrap):
        raise InputError("--model auto works with the linear method, joint fits, no --fit-h0 and no --bootstrap")
    result: Any
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with record.timer.stage("fit"):
            if args.model == "auto":
                from pileimg.fit.select import select_model  # only here: it loads the error budgets

                kw.pop("method"), kw.pop("fit_h0")
                result, _ = select_model(table, **kw)
            else:
                result = fit_profiles(table, model=args.model, by=args.by, **kw)
    for w in caught:
        log.warning("warning: %s", w.message)
    record.ran("fit", f"{args.model} model, method {args.method}" + (f", by {args.by}" if args.by else ", joint"))
    if args.by:
        doc = {"by": args.by, "fits": {k: r.summary() for k, r in result.items()}}
        text = "\n\n".join(f"== {args.by} = {k}\n{r.report()}" for k, r in result.items())
    else:
        doc = result.summary()
        text = result.report()
    doc["provenance"] = record.to_dict()
    if args.json_out:
        write_json_atomic(args.json_out, doc)
        if not args.quiet:
            print(text)
            print(f"wrote {args.json_out}")
    else:
        print(json.dumps(doc, indent=2, allow_nan=False), file=sys.stdout)
    return 0
