"""The layer that writes: run directories, provenance and checkpoints of every command.

Modules are imported on use (``pileimg.runs.simulation`` pulls in the simulator and the fitter).
"""

from __future__ import annotations

__all__ = ["simulation"]
