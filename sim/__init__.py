"""sim: the lattice-gas automaton for 2-D granular heaps (Alonso & Herrmann 1996; Peng & Herrmann 1994).

The specification is ``docs/model.md`` (see ``docs/simulator.md``). ``sim`` imports nothing from
``pileimg``; the run directory of ``pileimg simulate`` is ``pileimg.runs.simulation``.

The names below are loaded on first use (module ``__getattr__``), so ``import sim.rng`` or
``import sim.params`` does not pull in pandas, numba or the kernels.
"""

from __future__ import annotations

import importlib
import logging
from typing import Any

logging.getLogger("sim").addHandler(logging.NullHandler())

#: Public name -> the module that defines it.
_WHERE = {
    # measurements, checkpoints, ensembles
    "LatticeSurface": "sim.measure",
    "surface": "sim.measure",
    "surface_table": "sim.measure",
    "kink_density": "sim.measure",
    "shift_collapse": "sim.measure",
    "run_resumable": "sim.checkpoint",
    "save_checkpoint": "sim.checkpoint",
    "load_checkpoint": "sim.checkpoint",
    "run_ensemble": "sim.ensembles",
    "run_sample": "sim.ensembles",
    "sample_seeds": "sim.ensembles",
    "SampleResult": "sim.ensembles",
    "EnsembleResult": "sim.ensembles",
    "Preset": "sim.presets",
    "PRESETS": "sim.presets",
    "get_preset": "sim.presets",
    # parameters, lattice state, rules, the driver
    "SimParams": "sim.params",
    "SimState": "sim.lattice",
    "Snapshot": "sim.lattice",
    "REST": "sim.lattice",
    "MOVING_MASK": "sim.lattice",
    "HEAP": "sim.lattice",
    "BLOCKED": "sim.lattice",
    "BOTTOM": "sim.lattice",
    "COUNTERS": "sim.lattice",
    "site_xy": "sim.lattice",
    "source_site": "sim.lattice",
    "source_x": "sim.lattice",
    "COLLISION_TABLES": "sim.rules",
    "REDISTRIBUTION_RULES": "sim.rules",
    "advance": "sim.engine",
    "is_done": "sim.engine",
    "simulate": "sim.engine",
    "SimResult": "sim.engine",
    # errors
    "SimError": "sim.errors",
    "InputError": "sim.errors",
    "ConfigError": "sim.errors",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    try:
        module = _WHERE[name]
    except KeyError:
        raise AttributeError(f"module 'sim' has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
