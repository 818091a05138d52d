"""Names of the methods the image pipeline offers, in a module with no heavy imports.

The command line builds its parsers from these (``--method``) without loading OpenCV, SciPy
or NumPy; :mod:`pileimg.surface` and :mod:`pileimg.subpixel` take them from here.
"""

from __future__ import annotations

__all__ = ["SUBPIXEL_METHODS", "DEFAULT_METHOD"]

#: Sub-pixel methods of :func:`pileimg.surface.extract_surface` (each one function of
#: :mod:`pileimg.subpixel`): ``threshold`` (integer crossing of the mid level, reported at the
#: pixel boundary), ``linear`` (linear interpolation of the mid-level crossing), ``area``
#: (area-equivalent step edge: the coverage summed over a window, which is the definition of the
#: surface), ``parabola`` (vertex of a parabola through the peak of the vertical gradient),
#: ``erf`` (least-squares fit of a Gaussian-blurred step) and ``mass`` (the area-equivalent edge
#: from a column window's summed intensity with background, heap and plate levels measured along
#: the surface; exact for any blur, at the thin foot too).
SUBPIXEL_METHODS: tuple[str, ...] = ("threshold", "linear", "area", "parabola", "erf", "mass")

#: The default sub-pixel method: ``linear``, for the fit the pipeline makes, which leaves out the
#: foot below 6 px (:data:`pileimg.analysis.FIT_HMIN_PX`); ``mass`` is the method for fits that use
#: the foot below 6 px. The measurements behind the choice are in the docs (``docs/subpixel.md``).
DEFAULT_METHOD = "linear"
