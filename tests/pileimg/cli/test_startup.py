"""The command line starts without the heavy libraries (its timing is benchmarks/cli_startup.py)."""

from __future__ import annotations

import json
import subprocess
import sys

HEAVY = ("pandas", "scipy", "numba", "cv2")

_PROBE = """
import contextlib, io, json, sys
import pileimg.cli
loaded = {"import": sorted(m for m in %(heavy)r if m in sys.modules)}
from pileimg.cli import build_parser
commands = list(next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices).choices)
for argv in [["--help"]] + [[c, "--help"] for c in commands]:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.suppress(SystemExit):
        pileimg.cli.main(argv)
    loaded[" ".join(argv)] = sorted(m for m in %(heavy)r if m in sys.modules)
print(json.dumps(loaded))
"""


def test_import_and_help_load_no_heavy_library() -> None:
    out = subprocess.run([sys.executable, "-c", _PROBE % {"heavy": HEAVY}], capture_output=True, text=True, check=True)
    loaded = json.loads(out.stdout)
    assert loaded["import"] == []  # import pileimg.cli
    assert len(loaded) == 1 + 1 + 10  # --help and the help of each of the ten commands
    assert {k: v for k, v in loaded.items() if v} == {}


def test_written_out_choices_agree_with_the_library() -> None:
    from pileimg.runs.bench import BENCHMARKS
    from pileimg.cli import build_parser, simulate_cmd
    from sim.presets import PRESET_NAMES
    from sim.rules import COLLISION_TABLES, REDISTRIBUTION_RULES, WET_BLOCKING_RULES

    assert simulate_cmd.COLLISION_TABLES == tuple(COLLISION_TABLES)
    assert simulate_cmd.REDISTRIBUTION_RULES == tuple(REDISTRIBUTION_RULES)
    assert simulate_cmd.WET_BLOCKING_RULES == tuple(WET_BLOCKING_RULES)
    assert simulate_cmd.PRESET_NAMES == PRESET_NAMES
    sub = next(a for a in build_parser()._actions if hasattr(a, "choices") and a.choices)
    only = next(a for a in sub.choices["bench"]._actions if a.dest == "only")
    assert tuple(only.choices) == tuple(BENCHMARKS)
