"""Exception types of the simulator (dependency-free, so that ``sim`` needs nothing from ``pileimg``).

Every error a caller can cause with bad parameters, seeds, states or files is a
:class:`SimError`; the ``pileimg`` command line turns it into one line on stderr and exit
status 2, like its own errors. Both concrete types are also ``ValueError``.
"""

from __future__ import annotations

__all__ = ["SimError", "InputError", "ConfigError"]


class SimError(Exception):
    """Base class of errors caused by input, configuration or data given to the simulator."""


class InputError(SimError, ValueError):
    """Arguments, states or files that cannot be used (wrong type, range or shape, damaged file)."""


class ConfigError(SimError, ValueError):
    """Parameters that are malformed, unknown or inconsistent (TOML keys, a checkpoint's parameters)."""
