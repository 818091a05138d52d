"""Exception types.

Every error a user can cause by bad input is a :class:`PileimgError`; the
command line turns it into one line on stderr and a non-zero exit.
"""

from __future__ import annotations

__all__ = ["PileimgError", "InputError", "FitError", "ConfigError"]


class PileimgError(Exception):
    """Base class of errors caused by input, configuration or data."""


class InputError(PileimgError, ValueError):
    """Input data or files that cannot be used (wrong shape, NaN, missing columns...)."""


class FitError(PileimgError, ValueError):
    """A fit that cannot be carried out on the given data."""


class ConfigError(PileimgError, ValueError):
    """A configuration (TOML) file that is malformed or has unknown keys."""
