"""``pileimg analyze``: lab frames to surface profiles, and on to the tail fit, its error budget and verdict."""

from __future__ import annotations

from typing import Any

from pileimg.checks import POSITIVE
from pileimg.cli import add_common
from pileimg.cli.profiles_cmd import add_extraction_parser

__all__ = ["register"]

_ANALYZE_EPILOG = """\
outputs: those of 'pileimg profiles' plus
  alignment.csv        frame, sample, time, side, shift_cm, residual_rms_cm (shift vs the first frame)
  profiles_aligned.csv the profiles shifted onto the first frame's
  deviation.csv        side, h, mean, std, count: delta(h) = x - (h_m - h)/gamma (the paper's Fig. 1c)
  fit.json             the fit, as 'pileimg fit --json' writes it (cm)

examples:
  pileimg analyze data_samples/heap.avi --scene data_samples/scene.toml --out lead
  pileimg analyze heap.avi --scene scene.toml --out wet --model wet --frames ::2
"""


def register(subparsers: Any) -> None:
    """Add the ``analyze`` sub-command (the options of ``profiles`` plus the fit's).

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = add_extraction_parser(subparsers, "analyze", "profiles + alignment, averaging delta(h) and the tail fit",
                              _ANALYZE_EPILOG)
    p.add_argument("--model", choices=("auto", "dry", "wet"), default="auto",
                   help="tail model: auto fits both and chooses with a test robust to correlated residuals (default: auto)")
    p.add_argument("--bin-width", type=POSITIVE.parse, default=None, metavar="CM",
                   help="bin width of delta(h) in cm (default: half a grain, else 1/50 of the height)")
    add_common(p)
