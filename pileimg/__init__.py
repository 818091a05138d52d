"""pileimg: surface profiles of 2-D sand heaps, tail fits and comparison with a lattice-gas simulator.

See Alonso & Herrmann, Phys. Rev. Lett. 76, 4911 (1996) for the physics.

The public names (listed in ``__init__.pyi``) are imported on first use, as in scikit-image,
so that ``import pileimg`` (and the command line's ``--help``) does not load pandas, SciPy
or Numba. ``EAGER_IMPORT=1`` in the environment imports them all at once.
"""

from __future__ import annotations

import logging

import lazy_loader as _lazy

__version__ = "0.1.0"

__getattr__, __dir__, _names = _lazy.attach_stub(__name__, __file__)
__all__ = ["__version__", *_names]

logging.getLogger("pileimg").addHandler(logging.NullHandler())
