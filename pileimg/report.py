"""Self-contained HTML reports built from earlier run outputs.

:func:`render_report` turns run directories (paths, or loaded as :class:`pileimg.io.rundir.RunOutputs`)
and results held in memory (``Analysis``, ``FitResult``, ``Comparison``) into one HTML document with every figure embedded as a base64 PNG, so it opens
offline. Each section appears only when the run has the data for it. Every
string that comes from the user (paths, notes, parameters) is HTML-escaped.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import pandas as pd

from pileimg import __version__, plots
from pileimg.fit.rounding import format_measurement
from pileimg.errors import InputError
from pileimg.fit.uncertainty import Budget
from pileimg.io.rundir import RunOutputs, load_run_dir

__all__ = ["render_report", "as_run_outputs", "html_table", "fit_deviation_curve", "params_table", "budget_table",
           "summary_box", "dry_wet_pairs", "simulation_curves", "preset_paper_curves", "preset_axes", "preset_figures"]

log = logging.getLogger(__name__)

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1100px;color:#222;line-height:1.4}
h1{font-size:1.6em;border-bottom:2px solid #444}h2{font-size:1.3em;margin-top:2em;border-bottom:1px solid #aaa}
h3{font-size:1.05em}table{border-collapse:collapse;margin:0.5em 0 1em}td,th{border:1px solid #bbb;padding:3px 8px;text-align:right;font-size:0.9em}
th{background:#eee}td.l,th.l{text-align:left}figure{margin:1em 0;display:inline-block;vertical-align:top}
figcaption{font-size:0.85em;color:#555;max-width:600px}img{max-width:100%;height:auto;border:1px solid #ddd}
.muted{color:#777;font-size:0.85em}code{background:#f4f4f4;padding:0 3px}
.summary{border:2px solid #2a6;background:#f3fbf6;padding:0.6em 1.2em;margin:1em 0}.summary h2{margin-top:0.2em;border:0}
.flag{color:#a40;font-weight:bold}
"""


def _e(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _img(ax: Any, caption: str) -> str:
    png = plots.figure_png(ax)
    uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
    return f'<figure><img src="{uri}" alt="{_e(caption)}"><figcaption>{_e(caption)}</figcaption></figure>'


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "–"
        return f"{v:.6g}"
    return _e(v)


def _table_html(df: pd.DataFrame, *, max_rows: int = 60) -> str:
    head = "".join(f'<th class="l">{_e(c)}</th>' if i == 0 else f"<th>{_e(c)}</th>" for i, c in enumerate(df.columns))
    rows = []
    for _, row in df.head(max_rows).iterrows():
        cells = "".join(
            f'<td class="l">{_fmt(v)}</td>' if i == 0 else f"<td>{_fmt(v)}</td>" for i, v in enumerate(row.tolist())
        )
        rows.append(f"<tr>{cells}</tr>")
    more = f'<p class="muted">{len(df) - max_rows} more rows in the CSV.</p>' if len(df) > max_rows else ""
    return f"<table><tr>{head}</tr>{''.join(rows)}</table>{more}"


def _per_profile(name: str) -> bool:
    return "[" in name and name.endswith("]")


def params_table(fit: Mapping[str, Any], *, per_profile: bool = True) -> pd.DataFrame:
    """A fit JSON's parameters as a table: name, value +/- total (rounded to the uncertainty), value,
    stderr, ci95 low, ci95 high.

    With ``per_profile=False`` the per-profile entries (``h_m[label]``) are left out.

    Parameters
    ----------
    fit : mapping
        A fit JSON (``FitResult.summary()``, ``fit.json``).
    per_profile : bool
        Keep the per-profile ``h_m[label]`` rows.

    Returns
    -------
    pandas.DataFrame
        Columns ``parameter``, ``value ± total`` (text with unit), ``value``, ``stderr``,
        ``ci95 low``, ``ci95 high`` (the parameter's unit).
    """
    units = fit.get("units") or {}
    rows = []
    for name, p in (fit.get("params") or {}).items():
        if not isinstance(p, Mapping) or (not per_profile and _per_profile(name)):
            continue
        ci = p.get("ci95") or [None, None]
        v, se = p.get("value"), p.get("stderr")
        shown = "–"
        if v is not None:
            shown = format_measurement(float(v), float(se) if se is not None else math.nan,
                                       str(units.get(name.split("[")[0], "")))
            budget = _budget_of(p)
            if budget is not None and budget.at_bound:
                shown += " (at the bound)"
        rows.append({"parameter": name, "value ± total": shown, "value": v, "stderr": se,
                     "ci95 low": ci[0], "ci95 high": ci[1]})
    return pd.DataFrame(rows, columns=["parameter", "value ± total", "value", "stderr", "ci95 low", "ci95 high"])


def _budget_of(p: Any) -> Budget | None:
    """The typed budget of one parameter of a fit JSON, or None."""
    b = p.get("budget") if isinstance(p, Mapping) else None
    return Budget.from_dict(b) if isinstance(b, Mapping) and b.get("components") else None


def budget_table(fit: Mapping[str, Any]) -> pd.DataFrame:
    """The error budget of a fit JSON: one row per budgeted parameter, one column per component
    (standard uncertainties, the parameter's unit), then the total and the largest item. Empty when
    the fit has no budget.

    Parameters
    ----------
    fit : mapping
        A fit JSON (``FitResult.summary()``).

    Returns
    -------
    pandas.DataFrame
        Columns ``parameter``, one per budget component, ``total``, ``covariance only``, ``largest``.
    """
    rows = []
    for name, p in (fit.get("params") or {}).items():
        b = _budget_of(p)
        if b is None:
            continue
        row: dict[str, Any] = {"parameter": name}
        for c in b.components:
            row[c.name] = c.stderr
        row["total"] = b.total_stderr
        row["covariance only"] = b.covariance_stderr
        row["largest"] = b.largest
        rows.append(row)
    return pd.DataFrame(rows)


def _main_fit(r: RunOutputs) -> tuple[str, Mapping[str, Any]] | None:
    if "fit" in r.fits:
        return "fit", r.fits["fit"]
    for name, f in r.fits.items():
        return name, f
    return None


def _verdict_sentence(fit: Mapping[str, Any]) -> str:
    sel = fit.get("selection") or {}
    if sel:
        return str(sel.get("reasons", sel.get("chosen", "?")))
    return f"Model {fit.get('model', '?')} as requested (no dry/wet selection in this fit)."


def summary_box(fit: Mapping[str, Any], *, title: str = "Result") -> str:
    """The answer first: verdict, each main parameter as value +/- total uncertainty with its unit
    (rounded to two significant digits of the error), the largest budget item, and the flags.

    Parameters
    ----------
    fit : mapping
        A fit JSON (``FitResult.summary()``).
    title : str
        Heading of the box (escaped).

    Returns
    -------
    str
        An HTML fragment (``<div class="summary">``).
    """
    units = fit.get("units") or {}
    items = []
    largest: dict[str, str] = {}
    for name in ("gamma", "theta_deg", "l_e", "r", "c", "c_prime"):
        p = (fit.get("params") or {}).get(name)
        if not isinstance(p, Mapping) or p.get("value") is None:
            continue
        se = p.get("stderr")
        text = format_measurement(float(p["value"]), float(se) if se is not None else math.nan, str(units.get(name, "")))
        b = _budget_of(p)
        if b is not None and b.at_bound:
            text += " (at the bound c ≥ 0)"
        if b is not None:
            largest[name] = b.largest
        items.append(f"<li><b>{_e(name)}</b> = {_e(text)}"
                     + (f' <span class="muted">(largest item: {_e(b.largest)})</span>' if b is not None else "")
                     + "</li>")
    flags = list((fit.get("info") or {}).get("flags") or [])
    flag_html = "".join(f'<p class="flag">{_e(f)}</p>' for f in flags)
    ci_note = ("ci95 and ± are the total uncertainty (statistical part and systematics; the budget table below)."
               if largest else "± is the fitter's standard error (no error budget in this fit).")
    return (f'<div class="summary"><h2>{_e(title)}</h2><p><b>Verdict:</b> {_e(_verdict_sentence(fit))}</p>'
            f"<ul>{''.join(items)}</ul>{flag_html}<p class=\"muted\">{_e(ci_note)}</p></div>")


def dry_wet_pairs(runs: Sequence[RunOutputs]) -> list[tuple[RunOutputs, RunOutputs]]:
    """Pairs of runs of one input (same ``parameters.input``) whose main fits are dry and wet.

    Parameters
    ----------
    runs : sequence of RunOutputs
        Loaded run directories.

    Returns
    -------
    list of (RunOutputs, RunOutputs)
        ``(dry run, wet run)`` pairs, in the order of the inputs.
    """
    by_input: dict[str, dict[str, RunOutputs]] = {}
    for r in runs:
        main = _main_fit(r)
        src = (r.run.get("parameters") or {}).get("input")
        if main is None or src is None:
            continue
        by_input.setdefault(str(src), {})[str(main[1].get("model"))] = r
    return [(d["dry"], d["wet"]) for d in by_input.values() if "dry" in d and "wet" in d]


def _dry_wet_section(dry: RunOutputs, wet: RunOutputs) -> str:
    fd, fw = _main_fit(dry), _main_fit(wet)
    assert fd is not None and fw is not None
    d, w = fd[1], fw[1]
    rows = []
    for name in ("gamma", "l_e", "r", "c"):
        cells = {}
        for label, f in (("dry run", d), ("wet run", w)):
            p = (f.get("params") or {}).get(name)
            if isinstance(p, Mapping) and p.get("value") is not None:
                se = p.get("stderr")
                cells[label] = format_measurement(float(p["value"]), float(se) if se is not None else math.nan,
                                                  str((f.get("units") or {}).get(name, "")))
            else:
                cells[label] = "–"
        rows.append({"parameter": name, **cells})
    sel = w.get("selection") or d.get("selection") or {}
    ev = sel.get("evidence") or {}
    out = [f"<h2>Dry against wet: <code>{_e(dry.path)}</code> and <code>{_e(wet.path)}</code></h2>",
           _table_html(pd.DataFrame(rows))]
    if sel:
        out.append(f"<p><b>Verdict: {_e(str(sel.get('chosen')).upper())}.</b> {_e(sel.get('reasons', ''))}</p>")
        out.append(f'<p class="muted">Criterion: {_e(sel.get("criterion", ""))}. '
                   f"Naive ΔAIC (dry − wet) = {_fmt(ev.get('delta_aic_naive'))}: it assumes independent residuals "
                   "and is not used.</p>")
    return "".join(out)


def _param(fit: Mapping[str, Any], name: str) -> float | None:
    p = (fit.get("params") or {}).get(name)
    if isinstance(p, Mapping) and p.get("value") is not None:
        return float(p["value"])
    if isinstance(p, (int, float)):
        return float(p)
    return None


def fit_deviation_curve(fit: Mapping[str, Any], h: np.ndarray, *, h_m: float) -> np.ndarray | None:
    """δ(h) = x(h) − (h_m − h)/γ of a fitted model (equation 3 or 6) on heights *h*, or ``None``.

    Parameters
    ----------
    fit : mapping
        A fit JSON (``FitResult.summary()``): needs ``gamma`` and ``l_e`` (and ``c`` for wet).
    h : ndarray, shape (n,)
        Heights, in the fit's length unit; must be > 0.
    h_m : float
        The heap height the deviation was computed with.

    Returns
    -------
    ndarray, shape (n,), or None
        The model's δ(h) (fit's length unit); None when the fit lacks ``gamma`` or ``l_e``
        or ``h_m <= 0``.
    """
    gamma, l_e = _param(fit, "gamma"), _param(fit, "l_e")
    if gamma is None or l_e is None or h_m <= 0:
        return None
    h = np.asarray(h, float)
    delta = l_e * np.log(h_m / h)
    c = _param(fit, "c")
    if fit.get("model") == "wet" and c is not None:
        delta = delta - (h_m - h) / gamma * c * (h + h_m)
    return delta


def _stages(run: Mapping[str, Any]) -> str:
    parts = []
    for key, title in (("stages_run", "Stages run"), ("stages_skipped", "Stages skipped")):
        rows = run.get(key) or []
        if rows:
            df = pd.DataFrame([{"stage": r.get("stage"), "why": r.get("why")} for r in rows])
            parts.append(f"<h3>{title}</h3>" + _table_html(df))
    return "".join(parts)


def _provenance(run: Mapping[str, Any]) -> str:
    if not run:
        return ""
    top = {k: run.get(k) for k in ("command", "version", "git_sha", "started", "finished", "seed", "platform") if k in run}
    out = ["<h3>Provenance</h3>", _table_html(pd.DataFrame({"field": list(top), "value": [str(v) for v in top.values()]}))]
    params = run.get("parameters") or {}
    if params:
        out.append("<h3>Parameters</h3>")
        out.append(
            _table_html(pd.DataFrame({"parameter": list(params), "value": [json.dumps(v, default=str) for v in params.values()]}))
        )
    timings = run.get("timings_s") or {}
    if timings:
        out.append("<h3>Timings</h3>")
        out.append(_table_html(pd.DataFrame({"stage": list(timings), "seconds": [float(v) for v in timings.values()]})))
    return "".join(out)


def _unit(r: RunOutputs) -> str:
    if r.profiles is not None:
        return r.profiles.length_unit
    return "lattice" if r.kind == "simulation" else "cm"


def _fit_sections(r: RunOutputs, unit: str) -> str:
    out = []
    for name, fit in r.fits.items():
        out.append(f"<h3>Fit <code>{_e(name)}</code>: model {_e(fit.get('model', '?'))}, method {_e(fit.get('method', '?'))}</h3>")
        facts = {k: fit.get(k) for k in ("n_points", "redchi", "aic", "bic", "runtime_s") if k in fit}
        if facts:
            out.append(_table_html(pd.DataFrame({"quantity": list(facts), "value": list(facts.values())})))
        out.append(_table_html(params_table(fit, per_profile=False)))
        bt = budget_table(fit)
        if len(bt):
            stat = ((fit.get("info") or {}).get("budget") or {}).get("statistical") or {}
            out.append("<p>Error budget (standard uncertainties; the total is their quadrature sum, and "
                       f"ci95 = value ± t × total). Statistical part: {_e(stat.get('method', '?'))}.</p>")
            out.append(_table_html(bt))
        for f in (fit.get("info") or {}).get("flags") or []:
            out.append(f'<p class="flag">{_e(f)}</p>')
        per = params_table(fit)
        per = per[per["parameter"].map(_per_profile)]
        if len(per):
            v = per["value"].astype(float)
            se = per["stderr"].astype(float)
            out.append(
                f'<p>{len(per)} per-profile parameters ({_e(", ".join(sorted({n.split("[")[0] for n in per["parameter"]})))}): '
                f"values {_fmt(float(v.min()))} to {_fmt(float(v.max()))}, median stderr {_fmt(float(se.median()))}; "
                "every value with its ci95 is in the fit JSON.</p>"
            )
    main = _main_fit(r)
    sel = (main[1].get("selection") if main else None) or {}
    if sel:
        ev = sel.get("evidence") or {}
        out.append("<h3>Dry or wet</h3>")
        out.append(f"<p><b>Verdict: {_e(str(sel.get('chosen')).upper())}.</b> {_e(sel.get('reasons', ''))}</p>")
        out.append(_table_html(pd.DataFrame({"evidence": list(ev), "value": list(ev.values())})))
        out.append(f'<p class="muted">Criterion: {_e(sel.get("criterion", ""))}.</p>')
    for dataset, names in _model_groups(r.fits).items():
        if len(names) < 2 or sel:
            continue
        rows = [
            {"fit": n, "model": r.fits[n].get("model"), "aic": r.fits[n].get("aic"), "bic": r.fits[n].get("bic"), "redchi": r.fits[n].get("redchi")}
            for n in names
        ]
        df = pd.DataFrame(rows)
        if df["aic"].notna().any():
            aic = df["aic"].astype(float)
            df["Δaic"] = aic - aic.min()
            best = df.loc[cast(int, aic.idxmin()), "fit"]  # df has a RangeIndex
            label = f" ({_e(dataset)})" if dataset else ""
            out.append(f"<h3>Model comparison (AIC){label}</h3>" + _table_html(df))
            out.append(f"<p>Lowest AIC: <code>{_e(best)}</code>. AIC counts every point as independent; "
                       "correlated residuals along a profile make it favour the larger model, so it is no verdict "
                       "(use <code>--model auto</code>).</p>")
    return "".join(out)


def _model_groups(fits: Mapping[str, Mapping[str, Any]]) -> dict[str, list[str]]:
    """Fit names grouped by dataset: ``fit_experiment_dry`` and ``fit_experiment_wet`` compare; others don't mix."""
    groups: dict[str, list[str]] = {}
    for name, fit in fits.items():
        model = str(fit.get("model", ""))
        dataset = name.removesuffix(f"_{model}").removeprefix("fit").strip("_")
        groups.setdefault(dataset, []).append(name)
    return groups


def _run_section(r: RunOutputs, index: int) -> str:
    unit = _unit(r)
    out = [f"<h2>{index}. {_e(r.kind.capitalize())}: <code>{_e(r.path)}</code></h2>"]
    notes = (r.run.get("parameters") or {}).get("notes")
    if notes:
        out.append(f"<p><b>Notes:</b> {_e(notes)}</p>")
    figs = []
    if r.frame is not None and r.surface is not None and len(r.surface):
        first = r.surface["frame"].min()
        s = r.surface[r.surface["frame"] == first]
        valid = s["valid"].astype(bool).to_numpy() if "valid" in s else None
        ax = plots.plot_frame_surface(r.frame, s["column"].to_numpy(), s["y_px"].to_numpy(), valid=valid)
        figs.append(_img(ax, f"Frame {first} with the detected surface"))
    if r.profiles is not None and len(r.profiles):
        figs.append(_img(plots.plot_profiles(r.profiles.data, unit=unit, title="Profiles as measured"), "Superposed profiles before alignment"))
    if r.profiles_aligned is not None and len(r.profiles_aligned):
        figs.append(
            _img(plots.plot_profiles(r.profiles_aligned.data, unit=unit, title="Profiles after alignment"), "Superposed profiles after horizontal alignment")
        )
    if r.deviation is not None and len(r.deviation):
        fit = next(iter(r.fits.values()), None)
        h_m = _deviation_h_m(r, fit)
        fit_h = fit_delta = None
        if fit is not None and h_m is not None and math.isfinite(h_m):
            fit_h = np.linspace(max(r.deviation["h"].min(), 1e-9 * h_m), r.deviation["h"].max(), 200)
            fit_delta = fit_deviation_curve(fit, fit_h, h_m=h_m)
        ax = plots.plot_deviation(r.deviation, fit_h=fit_h, fit_delta=fit_delta, unit=unit)
        figs.append(_img(ax, "Deviation from the straight line δ(h), mean ± std per bin, with the fitted curve"))
    resid = _residuals(r)
    if resid is not None:
        figs.append(_img(plots.plot_residuals(resid[0], resid[1], unit=unit), "Residuals x − x_model of the fit, against height"))
    if r.kinks is not None and len(r.kinks) and "rho" in r.kinks:
        rho0 = r.kinks["rho0"].to_numpy() if "rho0" in r.kinks else None
        figs.append(_img(plots.plot_kink_density(r.kinks["h"].to_numpy(), r.kinks["rho"].to_numpy(), rho0=rho0), "Kink density ρ(h) against 1/(r h)"))
    if r.run.get("command") == "simulate":
        figs.extend(_simulation_paper_figures(r))
        figs.extend(preset_figures(r))
    if r.compare_deviation is not None and len(r.compare_deviation):
        curves = {str(k): g for k, g in r.compare_deviation.groupby("label", sort=False)}
        figs.append(_img(plots.plot_overlay_deviation(curves), "δ(h) of experiment and simulation, normalised by grain size"))
    out.extend(figs)
    if r.alignment is not None and len(r.alignment):
        out.append("<h3>Alignment (shift per frame, residual RMS)</h3>" + _table_html(r.alignment, max_rows=12))
    if r.compare is not None and len(r.compare):
        out.append("<h3>Experiment against simulation</h3>" + _table_html(r.compare))
    out.append(_fit_sections(r, unit))
    for name, table in r.bench.items():
        out.append(f"<h3>Error against run time: {_e(name)}</h3>" + _table_html(table))
        try:
            out.append(_img(plots.plot_work_precision(table), f"Error against run time: {name}"))
        except (ValueError, KeyError) as exc:
            log.info("no work-precision plot for %s: %s", name, exc)
    out.append(_stages(r.run))
    out.append(_provenance(r.run))
    return "".join(out)


def _deviation_h_m(r: RunOutputs, fit: Mapping[str, Any] | None) -> float | None:
    """The apex height to draw the fitted δ(h) with: the run's own, else the median of the fit's h_m."""
    for key in ("h_m", "deviation_h_m"):
        v = r.run.get(key)
        if v is not None:
            return float(v)
    if fit is None:
        return None
    values = [
        float(p["value"]) for name, p in (fit.get("params") or {}).items()
        if (name == "h_m" or name.startswith("h_m[")) and isinstance(p, Mapping) and p.get("value") is not None
    ]
    return float(np.median(values)) if values else None


def _residuals(r: RunOutputs) -> tuple[np.ndarray, np.ndarray] | None:
    res = r.residuals
    if res is None or not len(res) or not {"h", "residual"} <= set(res.columns):
        return None
    return res["h"].to_numpy(float), res["residual"].to_numpy(float)


def html_table(df: pd.DataFrame, *, max_rows: int = 60) -> str:
    """A table as the report shows it (first column left-aligned, numbers to 6 significant digits).

    Parameters
    ----------
    df : pandas.DataFrame
        The table.
    max_rows : int
        Rows shown; a note counts the others.

    Returns
    -------
    str
        An HTML fragment (``<table>``), every cell escaped.
    """
    return _table_html(df, max_rows=max_rows)


def as_run_outputs(item: Any, *, name: str | None = None) -> RunOutputs:
    """A report's input as loaded run outputs: a run directory, or a result held in memory.

    Parameters
    ----------
    item : RunOutputs, str, os.PathLike, Analysis, FitResult or Comparison
        A loaded run, a run directory's path, or an in-memory result
        (:class:`pileimg.analysis.Analysis`, :class:`pileimg.fit.result.FitResult`,
        :class:`pileimg.compare.Comparison`).
    name : str, optional
        The heading of an in-memory result's section (default its kind).

    Returns
    -------
    RunOutputs
        What the report reads; an in-memory result has the tables and fits its run directory would hold.

    Raises
    ------
    InputError
        Anything else.
    """
    if isinstance(item, RunOutputs):
        return item
    if isinstance(item, (str, os.PathLike)):
        return load_run_dir(item)
    # duck-typed: importing the result classes here would close an import cycle (they render through this module)
    if all(hasattr(item, a) for a in ("fit", "fits", "deviation", "aligned", "alignment")):  # Analysis
        fits = {"fit": item.fit.summary()}
        if len(item.fits) > 1:
            fits.update({f"fit_{k}": f.summary() for k, f in item.fits.items()})
        label = name or "analysis (in memory)"
        return RunOutputs(path=Path(label), run={"command": "analyze", "parameters": {"input": label}},
                          profiles_aligned=item.aligned, alignment=item.alignment, deviation=item.deviation,
                          residuals=item.fit.residual_table(), fits=fits)
    if all(hasattr(item, a) for a in ("table", "deviation", "fits", "budget")):  # Comparison
        label = name or "comparison (in memory)"
        return RunOutputs(path=Path(label), run={"command": "compare"}, compare=item.table,
                          compare_deviation=item.deviation, fits={f"fit_{k}": f.summary() for k, f in item.fits.items()})
    if all(hasattr(item, a) for a in ("params", "summary", "residual_table")):  # FitResult
        label = name or "fit (in memory)"
        return RunOutputs(path=Path(label), run={"command": "fit", "parameters": {"input": label}},
                          residuals=item.residual_table(), fits={"fit": item.summary()})
    raise InputError(f"render_report: cannot report a {type(item).__name__}: give run directories (paths or "
                     "RunOutputs), Analysis, FitResult or Comparison results")


def render_report(runs: Iterable[Any], *, title: str = "pileimg report") -> str:
    """One self-contained HTML document for the given runs.

    Parameters
    ----------
    runs : iterable
        Shown in order: loaded run directories (:class:`~pileimg.io.rundir.RunOutputs`), paths
        of run directories, or results held in memory (``Analysis``, ``FitResult``,
        ``Comparison``; :func:`as_run_outputs`).
    title : str
        Page title (escaped).

    Returns
    -------
    str
        The HTML document, figures embedded as data URIs (opens offline).

    Examples
    --------
    >>> import numpy as np
    >>> from pileimg.fit import fit_profiles
    >>> from pileimg.models import DryTail
    >>> from pileimg.profiles import make_profile_table
    >>> h = np.linspace(0.05, 2.9, 100)
    >>> fit = fit_profiles(make_profile_table(h, DryTail(0.98, 0.15, 3.0).x_of_h(h)), model="dry")
    >>> html = render_report([fit], title="one fit")
    >>> html.startswith("<!DOCTYPE html>") and "gamma" in html
    True
    """
    runs = [as_run_outputs(r) for r in runs]
    body = [f"<h1>{_e(title)}</h1>", f'<p class="muted">pileimg {_e(__version__)}; {len(runs)} run(s).</p>']
    pairs = dry_wet_pairs(runs)
    paired = {id(x) for pair in pairs for x in pair}
    for dry, wet in pairs:
        sel = (_main_fit(wet) or ("", {}))[1].get("selection") or {}
        chosen = dry if sel.get("chosen", "dry") == "dry" else wet
        main = _main_fit(chosen)
        assert main is not None
        body.append(summary_box(main[1], title=f"Result: {(chosen.run.get('parameters') or {}).get('input', chosen.path)}"))
    for r in runs:
        main = _main_fit(r)
        if main is not None and id(r) not in paired and main[0] == "fit" and "params" in main[1]:
            src = (r.run.get("parameters") or {}).get("input", r.path)
            body.append(summary_box(main[1], title=f"Result: {src}"))
    for dry, wet in pairs:
        body.append(_dry_wet_section(dry, wet))
    for i, r in enumerate(runs, start=1):
        body.append(_run_section(r, i))
    return (
        '<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>{''.join(body)}</body></html>\n"
    )


def simulation_curves(r: RunOutputs) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], float | None]:
    """δ(h) of equation 3 (and 6 for η > 0) at the paper's constants and at the run's fitted ones.

    Parameters
    ----------
    r : RunOutputs
        A ``pileimg simulate`` run directory (``deviation.csv``, ``fit.json``, ``fit_wet.json``).

    Returns
    -------
    curves : dict of label to (h, delta)
        Arrays of shape (200,), lattice units; a model whose fit is absent is left out.
    h_m : float or None
        The apex height the curves are drawn with (median of the fitted h_m); None without data.
    """
    eta = float((r.run.get("parameters") or {}).get("eta") or 0.0)
    sqrt3 = math.sqrt(3.0)
    dry_fit = r.fits.get("fit")
    h_m = _deviation_h_m(r, dry_fit)
    if r.deviation is None or not len(r.deviation) or h_m is None or not math.isfinite(h_m):
        return {}, None
    hh = np.linspace(max(float(r.deviation["h"].min()), 1e-9 * h_m), float(r.deviation["h"].max()), 200)
    models: dict[str, Mapping[str, Any] | None] = {
        "eq. (3), paper: γ = √3, l_e = 3": {"model": "dry", "params": {"gamma": sqrt3, "l_e": 3.0}},
        "eq. (3), fitted": dry_fit,
    }
    if eta > 0:
        models["eq. (6), paper: c′ = 0.39, r = 0.35"] = {
            "model": "wet", "params": {"gamma": sqrt3, "l_e": 1 / 0.35, "c": sqrt3 / 2 * 0.39 * eta}}
        models["eq. (6), fitted"] = r.fits.get("fit_wet")
    curves = {}
    for name, fit in models.items():
        delta = fit_deviation_curve(fit, hh, h_m=h_m) if fit is not None else None
        if delta is not None:
            curves[name] = (hh, delta)
    return curves, h_m


def _simulation_paper_figures(r: RunOutputs) -> list[str]:
    """A simulated ensemble like the paper's Figs. 3 and 4: δ(h) with the model curves, ρ(h) and ρ0(h)."""
    figs: list[str] = []
    eta = float((r.run.get("parameters") or {}).get("eta") or 0.0)
    curves, h_m = simulation_curves(r)
    if curves and r.deviation is not None:
        ax = plots.plot_deviation_models(r.deviation, curves, label=f"simulated ensemble, η = {eta:g}")
        figs.append(_img(ax, f"δ(h) of the ensemble (h_m of each profile from the eq.-(3) fit; curves drawn with the median "
                              f"h_m = {h_m:.4g}) against the paper's constants and the fitted ones (paper's Figs. 3 and 4)"))
    if r.kinks is not None and len(r.kinks) and {"h", "rho", "rho0"} <= set(r.kinks.columns):
        ax = plots.plot_blocked_density(r.kinks["h"].to_numpy(), r.kinks["rho0"].to_numpy(), rho=r.kinks["rho"].to_numpy(),
                                        level=0.28 if eta > 0 else None)
        figs.append(_img(ax, "Blocked surface density ρ0(h) and kink density ρ(h), linear axes "
                             "(paper's Fig. 4: ρ0 ∝ h below h ≈ 100, then ≈ 0.28)"))
    return figs


# The paper's constants its figures are drawn with (Fig. 3: eq. 3; Fig. 4: eq. 6 and rho0).
_PAPER_L_E, _PAPER_C_PRIME, _PAPER_R, _PAPER_RHO0_LEVEL = 3.0, 0.39, 0.35, 0.28


def _paper_delta_fitted_apex(model: Mapping[str, Any], dev: pd.DataFrame, hh: np.ndarray, *, h_m: float,
                             gamma: float, h_max: float = math.inf) -> tuple[np.ndarray, float]:
    """The paper's x(h) at its constants with its own apex H fitted to the points, as δ against the data's line.

    δ of the data is x(h) − (h_m − h)/γ with the run's h_m; the paper's curve goes through the
    same subtraction, δ_p(h) = x_p(h; H) − (h_m − h)/γ, with H the least-squares apex height
    (one parameter: the paper fits h_m per profile too), at most *h_max* (where the paper's
    eq. (5) turns vertical).
    """
    from scipy.optimize import minimize_scalar

    d = dev.loc[np.isfinite(dev["mean"].to_numpy(float))]
    h, y = d["h"].to_numpy(float), d["mean"].to_numpy(float)

    def curve(H: float, at: np.ndarray) -> np.ndarray:
        base = fit_deviation_curve(model, at, h_m=H)
        assert base is not None
        return base + (H - h_m) / gamma

    top = float(h.max())
    hi = min(2.0 * top, h_max)
    lo = min(max(top, 1e-9), hi)
    best = minimize_scalar(lambda H: float(np.sum((curve(H, h) - y) ** 2)), bounds=(lo, hi), method="bounded")
    return curve(float(best.x), hh), float(best.x)


def preset_paper_curves(r: RunOutputs, *, min_samples: int = 3) -> dict[str, Any]:
    """The paper's curves for a run made with ``pileimg simulate --preset``: δ(h) and the density.

    Dry (Fig. 3): eq. (3) with γ = √3, l_e = 3, and the kink density ρ = 1/(r h) with r = 1/3.
    Wet (Fig. 4): eq. (6) with c′ = 0.39, r = 0.35 at the run's η, and ρ0 = c′ η h (the paper's
    argument, below h = 100) with its saturation level 0.28 above h = 100. The paper's
    profile keeps its constants; its apex height H is the one that brings it closest to the
    run's mean δ(h) (bins with at least *min_samples* samples), and it goes through the same
    subtraction (h_m − h)/√3 as the data.

    Parameters
    ----------
    r : RunOutputs
        A ``pileimg simulate`` run directory whose ``run.json`` names a preset.
    min_samples : int
        Fewest samples a δ(h) bin needs to enter the choice of H.

    Returns
    -------
    dict
        ``{}`` for a run without a preset or without δ(h); else ``preset`` (name), ``eta``,
        ``h_m`` (median of the eq.-(3) fit's apex heights: the data's δ subtraction),
        ``paper_h_m`` (the paper curve's fitted apex H), ``delta`` (``{label: (h, δ)}``) and
        ``density`` (``{label: (h, ρ)}``), arrays in lattice units.
    """
    params = r.run.get("parameters") or {}
    name = params.get("preset")
    if not name or r.deviation is None or not len(r.deviation):
        return {}
    eta = float(params.get("eta") or 0.0)
    h_m = _deviation_h_m(r, r.fits.get("fit"))
    if h_m is None or not math.isfinite(h_m) or h_m <= 0:
        return {}
    sqrt3 = math.sqrt(3.0)
    dev = r.deviation.loc[r.deviation["n_samples"] >= min_samples] if "n_samples" in r.deviation else r.deviation
    if not len(dev):
        return {}
    hh = np.linspace(max(float(dev["h"].min()), 1e-9 * h_m), float(dev["h"].max()), 200)
    if eta > 0:
        model = {"model": "wet", "params": {"gamma": sqrt3, "l_e": 1 / _PAPER_R, "c": sqrt3 / 2 * _PAPER_C_PRIME * eta}}
        label = f"paper, eq. (6): c′ = {_PAPER_C_PRIME}, r = {_PAPER_R}"
        low = hh[hh <= 100.0]
        density = {f"paper: ρ0 = c′ η h, c′ = {_PAPER_C_PRIME} (h < 100)": (low, _PAPER_C_PRIME * eta * low),
                   f"paper: saturation ρ0 ≈ {_PAPER_RHO0_LEVEL} (h > 100)": (
                       np.array([100.0, hh.max()]), np.full(2, _PAPER_RHO0_LEVEL))}
    else:
        model = {"model": "dry", "params": {"gamma": sqrt3, "l_e": _PAPER_L_E}}
        label = f"paper, eq. (3): γ = √3, l_e = {_PAPER_L_E:g}"
        density = {"paper: ρ = 1/(r h), r = 1/3": (hh, _PAPER_L_E / hh)}
    # eq. (5) turns vertical where sqrt 3 (c' eta h - 1/(r h)) = 1: the paper's profile ends there
    a = _PAPER_C_PRIME * eta
    h_vertical = (1 / sqrt3 + math.sqrt(1 / 3 + 4 * a / _PAPER_R)) / (2 * a) if eta > 0 else math.inf
    delta, apex = _paper_delta_fitted_apex(model, dev, hh, h_m=h_m, gamma=sqrt3, h_max=h_vertical)
    return {"preset": str(name), "eta": eta, "h_m": float(h_m), "paper_h_m": apex,
            "delta": {f"{label} (apex fitted: {apex:.4g})": (hh, delta)}, "density": density}


def preset_axes(r: RunOutputs, *, min_samples: int = 3) -> list[tuple[Any, str]]:
    """The preset figures of a run as (axes, caption): δ(h) and ρ0(h) (ρ(h) when dry) against the paper.

    Error bars are 95 % intervals between samples; height bins reached by fewer than
    *min_samples* samples (the apex of the tallest heaps) are left out, since a Student
    interval from two values is almost unbounded.

    Parameters
    ----------
    r : RunOutputs
        A ``pileimg simulate`` run directory; runs without a preset give no figure.
    min_samples : int
        Fewest samples a bin must have to be drawn.

    Returns
    -------
    list of (matplotlib.axes.Axes, str)
        Empty without a preset or the data.
    """
    curves = preset_paper_curves(r, min_samples=min_samples)
    if not curves or r.deviation is None or "ci95_samples" not in r.deviation:
        return []
    name, eta, h_m = curves["preset"], curves["eta"], curves["h_m"]
    dev = r.deviation.loc[r.deviation["n_samples"] >= min_samples]
    n = int(r.deviation["n_samples"].max())
    bars = dev.assign(std=dev["ci95_samples"])  # the error bars are the between-sample interval
    out = [(plots.plot_deviation_models(bars, curves["delta"], label=f"preset {name}, {n} samples (bars: 95 % between samples)"),
            f"Preset {name}: δ(h) = x − (h_m − h)/√3, mean over samples with 95 % between-sample intervals (h_m of each "
            f"profile from the eq.-(3) fit; bins with fewer than {min_samples} samples left out), against the paper's "
            f"profile at its constants with its apex fitted, drawn through the same subtraction (median h_m = {h_m:.4g})")]
    col = "rho0" if eta > 0 else "rho"
    k = r.kinks
    if k is not None and len(k) and {"h", col, f"{col}_ci95", "n_surfaces"} <= set(k.columns):
        k = k.loc[k["n_surfaces"] >= min_samples]
        what = "blocked surface density ρ0(h)" if eta > 0 else "kink density ρ(h)"
        ax = plots.plot_density_between_samples(k["h"].to_numpy(float), k[col].to_numpy(float), k[f"{col}_ci95"].to_numpy(float),
                                                curves=curves["density"], label=f"preset {name}, {n} samples",
                                                ylabel=f"{'ρ0' if eta > 0 else 'ρ'} per unit height")
        out.append((ax, f"Preset {name}: {what} with 95 % between-sample intervals, against the paper"))
    return out


def preset_figures(r: RunOutputs) -> list[str]:
    """Figures of a preset run next to the paper's curves (:func:`preset_axes`), as HTML.

    Parameters
    ----------
    r : RunOutputs
        A ``pileimg simulate`` run directory; runs without a preset give no figure.

    Returns
    -------
    list of str
        HTML ``<figure>`` elements (empty without a preset or the data).
    """
    return [_img(ax, caption) for ax, caption in preset_axes(r)]
