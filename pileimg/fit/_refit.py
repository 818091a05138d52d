"""One refit of a tail model for the budget and the outlier cut: warnings silenced, failure is None."""

from __future__ import annotations

import logging
import warnings
from collections.abc import Mapping
from typing import Any

from pileimg.errors import FitError, InputError
from pileimg.fit.api import fit_profiles
from pileimg.fit.result import FitResult
from pileimg.profiles import ProfileTable

__all__ = ["refit"]

log = logging.getLogger(__name__)


def refit(table: ProfileTable, model: str, options: Mapping[str, Any]) -> FitResult | None:
    """:func:`pileimg.fit.fit_profiles` for a budget term: warnings silenced, failure is None (logged).

    Parameters
    ----------
    table : ProfileTable
        The profiles.
    model : {"dry", "wet"}
        The model.
    options : mapping
        Fit options.

    Returns
    -------
    FitResult or None
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            res = fit_profiles(table, model=model, **options)
        except (InputError, FitError) as exc:
            log.info("budget refit failed: %s", exc)
            return None
    assert isinstance(res, FitResult)
    return res
