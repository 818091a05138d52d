"""Start-up time of the command line: ``pileimg --help`` and ``pileimg COMMAND --help``.

Each line is run REPEAT times in a fresh interpreter; the table gives the best and the median
wall time against the goal of 0.3 s, next to a bare ``python -c pass`` (the floor no command
can beat). With ``--baseline SRC`` (a source tree of another version, e.g. from
``git archive cb2d007 | tar -x -C /tmp/base``) the same lines are timed with that tree first on
``PYTHONPATH``, interleaved with the current one, and the ratios printed.

    python benchmarks/cli_startup.py
    python benchmarks/cli_startup.py --repeat 9 --baseline /tmp/base

Not a timed test: the figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

GOAL_S = 0.3
_MAIN = "import sys; from pileimg.cli import main; sys.exit(main(sys.argv[1:]))"


def command_names() -> list[str]:
    """The sub-commands of the current ``pileimg`` parser, in --help order."""
    from pileimg.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


def wall_time(argv: list[str], *, src: Path | None) -> float:
    """Seconds one fresh process running *argv* takes (its output discarded); *src* goes first on PYTHONPATH."""
    env = dict(os.environ)
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr.strip()[-500:]}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="fresh processes per line (default 7)")
    ap.add_argument("--baseline", type=Path, default=None, metavar="SRC",
                    help="source tree of another version to time side by side (its pileimg/ shadows this one)")
    args = ap.parse_args()
    if args.baseline is not None and not (args.baseline / "pileimg" / "__init__.py").is_file():
        raise SystemExit(f"{args.baseline}: no pileimg/ source tree there")
    lines: list[tuple[str, list[str]]] = [("python -c pass", [sys.executable, "-c", "pass"])]
    lines.append(("pileimg --help", [sys.executable, "-c", _MAIN, "--help"]))
    lines += [(f"pileimg {c} --help", [sys.executable, "-c", _MAIN, c, "--help"]) for c in command_names()]
    trees: list[tuple[str, Path | None]] = [("now", None)] + ([("baseline", args.baseline)] if args.baseline else [])
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPU(s), load average "
          f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}; {args.repeat} fresh processes per line, interleaved")
    head = f"{'line':28s} {'best s':>7s} {'median s':>9s} {'<= 0.3 s':>9s}"
    if args.baseline:
        head += f" {'base best':>10s} {'base med':>9s} {'median x':>9s}"
    print(head)
    for label, argv in lines:
        times: dict[str, list[float]] = {name: [] for name, _ in trees}
        wall_time(argv, src=None)  # warm the file cache once, untimed
        for _ in range(args.repeat):
            for name, src in trees:  # interleaved, so that a change of load hits both alike
                times[name].append(wall_time(argv, src=src))
        now = times["now"]
        row = f"{label:28s} {min(now):7.3f} {statistics.median(now):9.3f} "
        row += f"{'-' if label.startswith('python') else ('yes' if statistics.median(now) <= GOAL_S else 'NO'):>9s}"
        if args.baseline:
            base = times["baseline"]
            row += (f" {min(base):10.3f} {statistics.median(base):9.3f} "
                    f"{statistics.median(base) / statistics.median(now):8.1f}x")
        print(row)


if __name__ == "__main__":
    main()
