"""pileimg: surface profiles of 2-D sand heaps, tail fits and comparison with a lattice-gas simulator.

See Alonso & Herrmann, Phys. Rev. Lett. 76, 4911 (1996) for the physics.
"""

from __future__ import annotations

import logging

__version__ = "0.1.0"

from pileimg.errors import ConfigError, FitError, InputError, PileimgError  # noqa: E402
from pileimg.profiles import COLUMNS, SIDES, ProfileTable, make_profile_table  # noqa: E402
from pileimg.models import DryTail, OverhangError, WetTail  # noqa: E402
from pileimg.fit import FitResult, fit_profiles, fit_tail  # noqa: E402
from pileimg.scene import Scene, load_scene  # noqa: E402
from pileimg.average import deviation_profile  # noqa: E402
from pileimg.align import Alignment, align_profiles  # noqa: E402

logging.getLogger("pileimg").addHandler(logging.NullHandler())

__all__ = [
    "__version__",
    "PileimgError",
    "InputError",
    "FitError",
    "ConfigError",
    "COLUMNS",
    "SIDES",
    "ProfileTable",
    "make_profile_table",
    "DryTail",
    "WetTail",
    "OverhangError",
    "FitResult",
    "fit_tail",
    "fit_profiles",
    "Scene",
    "load_scene",
    "deviation_profile",
    "Alignment",
    "align_profiles",
]
