"""sim: the lattice-gas automaton for 2-D granular heaps (Alonso & Herrmann 1996; Peng & Herrmann 1994).

The specification is ``MODEL.md`` (see ``docs/simulator.md``).
"""

from __future__ import annotations

import logging

logging.getLogger("sim").addHandler(logging.NullHandler())

__all__: list[str] = []

# sim-ensembles: measurements, checkpoints, ensembles
from sim.measure import Surface, kink_density, shift_collapse, surface, surface_table  # noqa: E402
from sim.checkpoint import load_checkpoint, run_resumable, save_checkpoint  # noqa: E402
from sim.ensembles import EnsembleResult, SampleResult, run_ensemble, run_sample, sample_seeds  # noqa: E402

__all__ += [
    "Surface",
    "surface",
    "surface_table",
    "kink_density",
    "shift_collapse",
    "run_resumable",
    "save_checkpoint",
    "load_checkpoint",
    "run_ensemble",
    "run_sample",
    "sample_seeds",
    "SampleResult",
    "EnsembleResult",
]

# sim-core: parameters, lattice state, rules, counter-based RNG, kernels' driver
from sim.params import SimParams  # noqa: E402
from sim.lattice import BLOCKED, BOTTOM, COUNTERS, HEAP, MOVING_MASK, REST, SimState, site_xy, source_site, source_x  # noqa: E402
from sim.rules import COLLISION_TABLES, REDISTRIBUTION_RULES  # noqa: E402
from sim.engine import SimResult, Snapshot, advance, is_done, simulate  # noqa: E402

__all__ += [
    "SimParams",
    "SimState",
    "REST",
    "MOVING_MASK",
    "HEAP",
    "BLOCKED",
    "BOTTOM",
    "COUNTERS",
    "site_xy",
    "source_site",
    "source_x",
    "COLLISION_TABLES",
    "REDISTRIBUTION_RULES",
    "advance",
    "is_done",
    "simulate",
    "SimResult",
    "Snapshot",
]

# an ensemble written to an output directory (pileimg simulate)
from sim.rundir import simulate_to_dir, write_lattice  # noqa: E402

__all__ += ["simulate_to_dir", "write_lattice"]
