"""Values rounded to their uncertainty: two significant digits of the error (``0.1509 +/- 0.0012``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pileimg.fit.result import FitResult

__all__ = ["round_to_uncertainty", "format_measurement", "closing_line"]


def round_to_uncertainty(value: float, error: float, *, digits: int = 2) -> tuple[str, str]:
    """``value`` and ``error`` as strings, the error to ``digits`` significant digits, the value to the same place.

    Parameters
    ----------
    value, error : float
        Estimate and its (total) standard uncertainty, any unit.
    digits : int
        Significant digits of the error.

    Returns
    -------
    (str, str)
        E.g. ``round_to_uncertainty(0.150911, 0.00123) == ("0.1509", "0.0012")``. A non-finite
        or zero error gives the value with 6 significant digits and ``"?"`` or ``"0"``.
    """
    if not math.isfinite(value):
        return "nan", "?" if not math.isfinite(error) else f"{error:.{digits}g}"
    if not math.isfinite(error) or error <= 0.0:
        return f"{value:.6g}", "?" if not math.isfinite(error) else "0"
    place = math.floor(math.log10(error)) - (digits - 1)  # decimal place of the last kept digit
    err_r = round(error, -place)
    if err_r >= 10.0 ** (place + digits):  # 0.0995 -> 0.10: one more place up
        place += 1
        err_r = round(error, -place)
    dec = max(-place, 0)
    val_r = round(value, -place)
    if val_r == 0.0:
        val_r = 0.0  # no "-0.00"
    return f"{val_r:.{dec}f}", f"{err_r:.{dec}f}"


def format_measurement(value: float, error: float, unit: str = "", *, digits: int = 2) -> str:
    """``"0.1509 +/- 0.0012 cm"`` (the unit left out when empty or ``"1"``).

    Parameters
    ----------
    value, error : float
        Estimate and its (total) standard uncertainty, in *unit*.
    unit : str
        Unit appended after a space (``"cm"``, ``"px"``...); ``""`` or ``"1"``: none.
    digits : int
        Significant digits of the error (:func:`round_to_uncertainty`).

    Returns
    -------
    str
        ``"value +/- error unit"``, both rounded to the error's last kept digit (a non-finite or
        zero error as in :func:`round_to_uncertainty`).
    """
    v, e = round_to_uncertainty(value, error, digits=digits)
    u = "" if unit in ("", "1") else f" {unit}"
    return f"{v} +/- {e}{u}"


def closing_line(fit: FitResult) -> str:
    """One line for the CLI: verdict and the main parameters rounded to their total uncertainty.

    E.g. ``"dry; gamma = 0.9802 +/- 0.0011, l_e = 0.1509 +/- 0.0012 cm"``.

    Parameters
    ----------
    fit : FitResult
        A fit; its ``gamma``, ``l_e`` and ``c`` (those present) are shown in their units, and the
        verdict comes from ``FitResult.selection`` when set.

    Returns
    -------
    str
        The line, without a newline; ``(at the bound)`` follows a parameter held at its bound.
    """
    parts = []
    for k in ("gamma", "l_e", "c"):
        p = fit.params.get(k)
        if p is None:
            continue
        unit = fit.units.get(k, "")
        text = f"{k} = {format_measurement(p.value, p.stderr, unit)}"
        if p.budget is not None and p.budget.at_bound:
            text += " (at the bound)"
        parts.append(text)
    verdict = (fit.selection or {}).get("chosen", fit.model)
    head = verdict if verdict == fit.model else f"{fit.model} fit (verdict: {verdict})"
    return f"{head}; " + ", ".join(parts)
