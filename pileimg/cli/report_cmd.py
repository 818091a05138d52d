"""``pileimg report``: one self-contained HTML page from earlier run directories."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from pileimg.cli import add_common, out_path

__all__ = ["register"]

log = logging.getLogger(__name__)

_EXAMPLES = """examples:
  pileimg report out/analyze out/simulate --out report.html
  pileimg report out/compare --out compare.html --title "Lead spheres vs LGA"
"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``report`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser("report", help="build an HTML report from earlier run directories", epilog=_EXAMPLES,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Build one self-contained HTML report (figures embedded) from the outputs of earlier runs, without recomputing.")
    p.add_argument("run_dirs", nargs="+", type=Path, metavar="RUN_DIR", help="output directories of profiles/analyze/simulate/compare/bench")
    p.add_argument("--out", type=out_path, required=True, help="the HTML file to write")
    p.add_argument("--title", default="pileimg report", help="page title")
    add_common(p)
    p.set_defaults(func=_report)


def _report(args: argparse.Namespace) -> int:
    from pileimg.io.atomic import write_text_atomic
    from pileimg.io.outdir import check_out_file
    from pileimg.io.rundir import load_run_dir
    from pileimg.report import render_report

    check_out_file(args.out, option="--out")
    runs = [load_run_dir(d) for d in args.run_dirs]
    write_text_atomic(args.out, render_report(runs, title=args.title))
    log.info("wrote %s", args.out)
    return 0
