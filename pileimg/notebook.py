"""How results show in a notebook: a short text form and an HTML summary of each result.

:class:`~pileimg.fit.result.FitResult`, :class:`~pileimg.analysis.Analysis` and
:class:`~pileimg.compare.Comparison` have a ``__repr__`` of one line (the command line's
closing line) and a ``_repr_html_`` that Jupyter shows: the summary box (verdict, each
parameter as value ± total uncertainty) and the error-budget table, as in the HTML report.
Their methods call the functions here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import pandas as pd

from pileimg.fit.rounding import closing_line, format_measurement

if TYPE_CHECKING:
    from pileimg.analysis import Analysis
    from pileimg.compare import Comparison
    from pileimg.fit.result import FitResult, Param

__all__ = ["param_repr", "fit_repr", "fit_html", "analysis_repr", "analysis_html", "comparison_repr", "comparison_html",
           "REPR_LIMIT"]

#: Text forms of results are shorter than this (characters).
REPR_LIMIT = 400

_STYLE = ("<style>.pileimg-nb table{border-collapse:collapse;margin:0.4em 0}.pileimg-nb td,.pileimg-nb th{"
          "border:1px solid #bbb;padding:2px 6px;text-align:right;font-size:0.9em}.pileimg-nb th{background:#eee}"
          ".pileimg-nb td.l,.pileimg-nb th.l{text-align:left}.pileimg-nb .summary{border:2px solid #2a6;"
          "background:#f3fbf6;padding:0.4em 1em}.pileimg-nb .muted{color:#777;font-size:0.85em}"
          ".pileimg-nb .flag{color:#a40}</style>")


def _cut(text: str) -> str:
    return text if len(text) < REPR_LIMIT else text[: REPR_LIMIT - 2] + "…"


def param_repr(param: Param) -> str:
    """The text form of a parameter: its value with its uncertainty, rounded to it, and its ci95.

    Parameters
    ----------
    param : Param
        The parameter.

    Returns
    -------
    str
        For example ``Param(gamma = 0.98000 +/- 0.00017, ci95 [0.97966, 0.98034], total; largest: statistical)``.
    """
    if param.fixed:
        return f"Param({param.name} = {param.value:.8g}, fixed)"
    text = f"Param({param.name} = {format_measurement(param.value, param.stderr)}"
    lo, hi = param.ci95
    if math.isfinite(lo) and math.isfinite(hi):
        text += f", ci95 [{lo:.6g}, {hi:.6g}]"
    if param.budget is not None:
        text += f", total; largest: {param.budget.largest}"
    return _cut(text + ")")


def fit_repr(fit: FitResult) -> str:
    """The text form of a fit: the command line's closing line, the profiles and points.

    For example ``FitResult(dry; gamma = 0.98000 +/- 0.00017, l_e = 0.1501 +/- 0.0014 cm; 60 profile(s), ...)``.

    Parameters
    ----------
    fit : FitResult
        The fit.

    Returns
    -------
    str
        Shorter than :data:`REPR_LIMIT` characters.
    """
    return _cut(f"FitResult({closing_line(fit)}; {len(fit.groups)} profile(s), {fit.n_points} points, "
                f"method {fit.method})")


def _fit_body(summary: dict[str, Any], title: str) -> str:
    from pileimg.report import budget_table, html_table, summary_box

    parts = [summary_box(summary, title=title)]
    bt = budget_table(summary)
    if len(bt):
        parts.append("<p>Error budget (standard uncertainties, in the parameters' units):</p>" + html_table(bt))
    return "".join(parts)


def fit_html(fit: FitResult, *, title: str = "Tail fit") -> str:
    """The summary box and the error-budget table of a fit, for Jupyter.

    Parameters
    ----------
    fit : FitResult
        The fit.
    title : str
        Heading of the summary box.

    Returns
    -------
    str
        An HTML fragment.
    """
    return f'<div class="pileimg-nb">{_STYLE}{_fit_body(fit.summary(), title)}</div>'


def analysis_repr(analysis: Analysis) -> str:
    """The text form of an analysis: the chosen fit's closing line, profiles, points and outliers.

    Parameters
    ----------
    analysis : Analysis
        The analysis.

    Returns
    -------
    str
        Shorter than :data:`REPR_LIMIT` characters.
    """
    fit = analysis.fit
    return _cut(f"Analysis({closing_line(fit)}; {len(fit.groups)} profile(s), {fit.n_points} points, "
                f"{analysis.n_outliers} outlier(s) dropped; .plot() draws delta(h))")


def analysis_html(analysis: Analysis) -> str:
    """The chosen fit's summary box and error budget, and the fits of both models, for Jupyter.

    Parameters
    ----------
    analysis : Analysis
        The analysis.

    Returns
    -------
    str
        An HTML fragment.
    """
    from pileimg.report import html_table, params_table

    parts = [_fit_body(analysis.fit.summary(), "Analysis")]
    others = {k: f for k, f in analysis.fits.items() if f is not analysis.fit}
    for name, f in others.items():
        parts.append(f"<p>The {name} fit, not chosen:</p>" + html_table(params_table(f.summary(), per_profile=False)))
    if analysis.fit_warnings:
        parts.append("".join(f'<p class="flag">{w}</p>' for w in analysis.fit_warnings))
    return f'<div class="pileimg-nb">{_STYLE}{"".join(parts)}</div>'


def _quantity_text(table: pd.DataFrame, model: str, quantity: str, column: str) -> str | None:
    rows = table[(table["model"] == model) & (table["quantity"] == quantity)]
    if not len(rows):
        return None
    r = rows.iloc[0]
    v, lo, hi = (float(r.get(k, math.nan)) for k in (column, f"{column}_ci95_low", f"{column}_ci95_high"))
    if not math.isfinite(v):
        return None
    half = (hi - lo) / 3.92 if math.isfinite(lo) and math.isfinite(hi) else math.nan
    return format_measurement(v, half)


def _compare_model(table: pd.DataFrame) -> str:
    models = [m for m in ("dry", "wet") if (table["model"] == m).any()]
    return models[0] if models else "dry"


def comparison_repr(comparison: Comparison) -> str:
    """The text form of a comparison: l_e/l and gamma of experiment and simulation (and the verdicts).

    Parameters
    ----------
    comparison : Comparison
        The comparison.

    Returns
    -------
    str
        Shorter than :data:`REPR_LIMIT` characters; ± is the ci95's half-width / 1.96.
    """
    t = comparison.table
    model = _compare_model(t)
    parts = []
    for q in ("l_e_over_l", "gamma"):
        e = _quantity_text(t, model, q, "experiment")
        s = _quantity_text(t, model, q, "simulation")
        if e or s:
            parts.append(f"{q.replace('_over_', '/')} experiment {e or '–'}, simulation {s or '–'}")
    verdict = t[t["quantity"] == "verdict"]
    tail = ""
    if len(verdict):
        r = verdict.iloc[0]
        tail = f"; verdicts: experiment {r.get('experiment')}, simulation {r.get('simulation')}"
    return _cut(f"Comparison({model}: {'; '.join(parts)}{tail})")


def comparison_html(comparison: Comparison) -> str:
    """The experiment-against-simulation table and the error budget, for Jupyter.

    Parameters
    ----------
    comparison : Comparison
        The comparison.

    Returns
    -------
    str
        An HTML fragment.
    """
    from pileimg.report import html_table

    parts = ["<p><b>Experiment against simulation</b> (lengths in grain sizes l)</p>", html_table(comparison.table)]
    if len(comparison.budget):
        parts.append("<p>Error budget (standard uncertainties)</p>" + html_table(comparison.budget))
    return f'<div class="pileimg-nb">{_STYLE}{"".join(parts)}</div>'
