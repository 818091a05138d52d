"""Write the report's preset figures (δ(h) and ρ0(h) or ρ(h) against the paper) of preset runs as PNG files.

``python benchmarks/preset_figures.py OUT_DIR RUN_DIR [RUN_DIR ...]``

Each RUN_DIR is a ``pileimg simulate --preset NAME`` output; the figures are those of
``pileimg report`` (``pileimg.report.preset_axes``), written as
``OUT_DIR/preset_<name>_delta.png`` and ``OUT_DIR/preset_<name>_density.png``.
"""

from __future__ import annotations

import sys
from pathlib import Path

from pileimg import plots
from pileimg.io.atomic import write_bytes_atomic
from pileimg.io.rundir import load_run_dir
from pileimg.report import preset_axes


def main(argv: list[str]) -> int:
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    for arg in argv[1:]:
        run = load_run_dir(Path(arg))
        figures = preset_axes(run)
        if not figures:
            print(f"{arg}: not a preset run", file=sys.stderr)
            return 2
        name = run.run["parameters"]["preset"]
        for (ax, caption), kind in zip(figures, ("delta", "density")):
            ax.set_title(caption.split(":")[0], fontsize="medium")
            write_bytes_atomic(out / f"preset_{name}_{kind}.png", plots.figure_png(ax))
            print(f"wrote preset_{name}_{kind}.png: {caption}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
