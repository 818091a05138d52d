"""Memory and time of reading and fitting a large profile table (``pileimg fit`` on 10^7 rows).

Each measurement runs in its own subprocess, which reports its peak RSS as it exits: the
kernel's high-water mark ``VmHWM`` (of this process image only) next to
``resource.getrusage(RUSAGE_SELF).ru_maxrss`` (which Linux carries over from the parent
through fork and exec, so the table is generated in a subprocess too). Side by side in one run:

* ``read_csv_text``: the whole file read as text, then parsed by pandas (object columns for
  ``sample`` and ``side``), the way tables were read before;
* ``read_profiles``: :func:`pileimg.io.tables.read_profiles` (only the needed columns, float64
  arrays, categorical keys);
* ``fit``: the whole ``pileimg fit TABLE --model dry --json OUT`` command.

Usage::

    python benchmarks/table_memory.py            # 10^7 rows (about 1 min, 0.5 GB of disk in a temp dir)
    python benchmarks/table_memory.py --rows 1000000
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from pileimg.io.tables import meta_path

_READ_TEXT = """
import io, json, sys
import pandas as pd
p = sys.argv[1]
text = open(p, encoding="utf-8").read()
df = pd.read_csv(io.StringIO(text))
print(len(df))
"""

_READ_PROFILES = """
import sys
from pileimg.io.tables import read_profiles
t = read_profiles(sys.argv[1])
print(len(t))
"""

_FIT = """
import sys
from pileimg.cli import main
sys.exit(main(["fit", sys.argv[1], "--model", "dry", "--json", sys.argv[2], "-q"]))
"""


def make_table(path: Path, rows: int, *, n_profiles: int = 100, seed: int = 0) -> None:
    """A dry-heap profile table (gamma = 1, l_e = 0.15 cm) of *rows* rows in *n_profiles* profiles, as CSV."""
    rng = np.random.default_rng(seed)
    per = rows // n_profiles
    chunks = []
    h_m = 20.0
    for k in range(n_profiles):
        h = np.sort(rng.uniform(0.05, h_m - 0.05, per))
        x = (h_m - h) / 1.0 + 0.15 * np.log(h_m / h) + rng.normal(0.0, 0.01, per)
        chunks.append(pd.DataFrame({"sample": "bench", "time": float(k // 2), "side": ("left", "right")[k % 2],
                                    "h": h, "x": x}))
    df = pd.concat(chunks, ignore_index=True)
    meta = {"units": {"h": "cm", "x": "cm", "time": "frame"}}
    with open(path, "w", encoding="utf-8", newline="") as fh:
        df.to_csv(fh, index=False, lineterminator="\n", float_format="%.6f")
    meta_path(path).write_text(json.dumps(meta), encoding="utf-8")


# the child reports its own peak RSS as it exits (RUSAGE_CHILDREN would give the largest child so far)
_REPORT = """
import atexit, resource, sys
def _peak():
    hwm = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:")]
    sys.stderr.write(f"\\n__peak_rss_kib__ {hwm[0] if hwm else -1} {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}\\n")
atexit.register(_peak)
"""

_MAKE = """
import sys
sys.path.insert(0, sys.argv[3])
from table_memory import make_table
from pathlib import Path
make_table(Path(sys.argv[1]), int(sys.argv[2]))
"""


def measure(code: str, *args: str) -> tuple[float, float, float, int]:
    """(wall s, VmHWM MiB, ru_maxrss MiB, exit code) of ``python -c code args`` in a fresh process."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _REPORT + code, *args], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    peak = [line.split()[1:] for line in proc.stderr.splitlines() if line.startswith("__peak_rss_kib__")]
    if proc.returncode != 0:
        print(proc.stderr[-2000:], file=sys.stderr)
    hwm, maxrss = (int(peak[-1][0]) / 1024.0, int(peak[-1][1]) / 1024.0) if peak else (float("nan"), float("nan"))
    return wall, hwm, maxrss, proc.returncode


def run(quick: bool = False, rows: int | None = None) -> dict[str, pd.DataFrame]:
    rows = rows if rows is not None else (10**6 if quick else 10**7)
    out = []
    with tempfile.TemporaryDirectory() as d:
        table = Path(d) / "profiles.csv"
        subprocess.run([sys.executable, "-c", _MAKE, str(table), str(rows), str(Path(__file__).resolve().parent)],
                       check=True)
        size_mb = table.stat().st_size / 2**20
        for name, code, args in (
            ("read_profiles", _READ_PROFILES, (str(table),)),
            ("read_csv_text", _READ_TEXT, (str(table),)),
            ("fit", _FIT, (str(table), str(Path(d) / "fit.json"))),
        ):
            wall, hwm, maxrss, rc = measure(code, *args)
            out.append({"method": name, "rows": rows, "file_mb": round(size_mb, 1), "time_s": round(wall, 2),
                        "peak_rss_mb": round(hwm, 1), "getrusage_maxrss_mb": round(maxrss, 1), "exit": rc})
    return {"table_memory": pd.DataFrame(out)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=10**7)
    a = ap.parse_args()
    df = run(rows=a.rows)["table_memory"]
    print(df.to_string(index=False))
    base = df.set_index("method")
    print(f"read_profiles / read_csv_text: time x{base.time_s['read_profiles'] / base.time_s['read_csv_text']:.2f}, "
          f"peak RSS x{base.peak_rss_mb['read_profiles'] / base.peak_rss_mb['read_csv_text']:.2f}")


if __name__ == "__main__":
    main()
