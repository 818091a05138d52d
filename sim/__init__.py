"""sim: the lattice-gas automaton for 2-D granular heaps (Alonso & Herrmann 1996; Peng & Herrmann 1994).

The specification is ``MODEL.md`` (see ``docs/simulator.md``).
"""

from __future__ import annotations

import logging

logging.getLogger("sim").addHandler(logging.NullHandler())

__all__: list[str] = []
