"""Exception types.

Every error a user can cause by bad input is a :class:`PileimgError`; the
command line turns it into one line on stderr and a non-zero exit.

What an input does not show (no heap in a frame, no plate edge) is a :class:`NotFoundError`:
an outcome the pipeline expects and handles by its type (a frame is skipped, the next way of
finding the base is tried), never by matching the message. It derives from :class:`InputError`
so that where nothing at all is found, the command line still reports one line and exit 2.
"""

from __future__ import annotations

__all__ = ["PileimgError", "InputError", "NotFoundError", "NoHeapError", "NoPlateError", "FitError", "ConfigError"]


class PileimgError(Exception):
    """Base class of errors caused by input, configuration or data."""


class InputError(PileimgError, ValueError):
    """Input data or files that cannot be used (wrong shape, NaN, missing columns...)."""


class NotFoundError(InputError):
    """The input does not show what is looked for: an expected outcome, not a malformed input."""


class NoHeapError(NotFoundError):
    """No heap in this frame (or above the plate): no column has a measurable background-to-heap edge."""


class NoPlateError(NotFoundError):
    """No plate edge (base line) can be found: the scene must give ``base_y_px``."""


class FitError(PileimgError, ValueError):
    """A fit that cannot be carried out on the given data."""


class ConfigError(PileimgError, ValueError):
    """A configuration (TOML) file that is malformed or has unknown keys."""
