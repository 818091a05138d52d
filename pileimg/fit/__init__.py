"""Fitting the tail models to surface profiles (issue 2).

The default fit is weighted linear least squares in ``x(h)`` form, which is exact
on exact data; see :func:`fit_tail` for the other methods (``h0`` variable
projection, orthogonal distance, nonlinear LSQ in ``h(x)``, bootstrap).
"""

from pileimg.fit.api import METHODS, MODELS, fit_profiles, fit_tail
from pileimg.fit.result import FitResult, FitWarning, Param, UncertaintyWarning

__all__ = ["fit_tail", "fit_profiles", "FitResult", "Param", "FitWarning", "UncertaintyWarning", "METHODS", "MODELS"]
