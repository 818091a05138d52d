"""``pileimg fit``'s run: a profile table in, the tail fit and its ``fit.json`` document out.

:func:`run_fit` reads the table, times the stages in a :class:`~pileimg.provenance.RunRecord`,
fits the chosen model (``"wet"`` held at the physical bound ``c >= 0``,
:func:`pileimg.fit.select.fit_wet`; with ``model="auto"``, both with error budgets and a dry/wet
selection, :func:`pileimg.fit.select.select_model`) and writes the document atomically when
given a path. The command line (``pileimg.cli.fit_cmd``) only parses its arguments into a
:class:`FitOptions` and prints.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pileimg.errors import InputError

if TYPE_CHECKING:
    from pileimg.fit.result import FitResult
    from pileimg.provenance import RunRecord

__all__ = ["FitOptions", "FitRun", "run_fit", "MODELS", "FIT_METHODS", "BY_COLUMNS"]

log = logging.getLogger(__name__)

#: Tail models: both with a selection, eq. (3), eq. (6).
MODELS = ("auto", "dry", "wet")
#: Fit methods of :func:`pileimg.fit.fit_tail`.
FIT_METHODS = ("linear", "odr", "nls")
#: Columns a table can be fitted separately by.
BY_COLUMNS = ("sample", "time", "side")


@dataclass(frozen=True)
class FitOptions:
    """How to fit a profile table (the parameters of ``pileimg fit``).

    Parameters
    ----------
    model : {"dry", "wet", "auto"}
        Tail model; ``"auto"`` fits both with error budgets and chooses.
    gamma : float, optional
        Hold gamma = tan(theta) fixed.
    eta : float, optional
        Blocking probability: report ``c_prime`` (wet model).
    grain_size : float
        Grain size l for ``r = l / l_e`` and ``c_prime`` (table's length unit).
    hmin : float, optional
        Drop points with ``h < hmin`` (the foot of the heap).
    method : {"linear", "odr", "nls"}
        Fit method.
    fit_h0 : bool
        Also fit the origin h0 of the heights (linear method).
    by : {None, "sample", "time", "side"}
        Fit each value of this column separately.
    bootstrap : int
        Bootstrap resamples for the uncertainties (0: the covariance's).
    seed : int, optional
        Seed of the bootstrap.

    Raises
    ------
    InputError
        A value out of range, or ``model="auto"`` with options it does not support.
    """

    model: str = "dry"
    gamma: float | None = None
    eta: float | None = None
    grain_size: float = 1.0
    hmin: float | None = None
    method: str = "linear"
    fit_h0: bool = False
    by: str | None = None
    bootstrap: int = 0
    seed: int | None = None

    def __post_init__(self) -> None:
        from pileimg.checks import FINITE, NON_NEGATIVE, POSITIVE

        for name, allowed in (("model", MODELS), ("method", FIT_METHODS)):
            if getattr(self, name) not in allowed:
                raise InputError(f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        if self.by is not None and self.by not in BY_COLUMNS:
            raise InputError(f"by must be one of {', '.join(BY_COLUMNS)} or None, got {self.by!r}")
        for name in ("gamma", "eta"):
            if getattr(self, name) is not None:
                POSITIVE.check(getattr(self, name), name)
        POSITIVE.check(self.grain_size, "grain_size")
        if self.hmin is not None:
            FINITE.check(self.hmin, "hmin")
        NON_NEGATIVE.check(self.bootstrap, "bootstrap")
        if self.seed is not None:
            NON_NEGATIVE.check(self.seed, "seed")
        if self.model == "auto" and (self.by or self.method != "linear" or self.fit_h0 or self.bootstrap):
            raise InputError("model 'auto' works with the linear method, joint fits (no 'by'), without fit_h0 and "
                             "without bootstrap resamples")


@dataclass(frozen=True, eq=False)
class FitRun:
    """What :func:`run_fit` made.

    Attributes
    ----------
    results : FitResult or mapping of str to FitResult
        The fit; with ``options.by``, one fit per value of that column.
    options : FitOptions
        The options it ran with.
    record : RunRecord
        Its provenance (parameters, stages run, timings).
    """

    results: FitResult | Mapping[str, FitResult]
    options: FitOptions
    record: RunRecord

    def summary(self) -> dict[str, Any]:
        """The ``fit.json`` document.

        Returns
        -------
        dict
            The fit's :meth:`~pileimg.fit.result.FitResult.summary` (with ``by``:
            ``{"by": COLUMN, "fits": {VALUE: summary}}``) and ``"provenance"``.
        """
        by = self.options.by
        if by is not None:
            assert isinstance(self.results, Mapping)
            doc: dict[str, Any] = {"by": by, "fits": {k: r.summary() for k, r in self.results.items()}}
        else:
            assert not isinstance(self.results, Mapping)
            doc = self.results.summary()
        doc["provenance"] = self.record.to_dict()
        return doc

    def report(self) -> str:
        """The fit's text report (one per group with ``by``).

        Returns
        -------
        str
            :meth:`~pileimg.fit.result.FitResult.report` of each fit.
        """
        by = self.options.by
        if by is not None:
            assert isinstance(self.results, Mapping)
            return "\n\n".join(f"== {by} = {k}\n{r.report()}" for k, r in self.results.items())
        assert not isinstance(self.results, Mapping)
        return self.results.report()


def run_fit(profiles: str | os.PathLike[str], options: FitOptions | None = None, *,
            json_out: str | os.PathLike[str] | None = None) -> FitRun:
    """Fit the profiles of a table file and, given *json_out*, write the document there atomically.

    Warnings of the fit (uncertainties that cannot be estimated, ...) are logged.

    Parameters
    ----------
    profiles : str or os.PathLike
        Profile table, ``.csv`` or ``.parquet`` (columns sample, time, side, h, x).
    options : FitOptions, optional
        How to fit (default: the dry model, linear method, joint fit).
    json_out : str or os.PathLike, optional
        Where to write :meth:`FitRun.summary` (JSON; NaN refused).

    Returns
    -------
    FitRun
        The fit(s), the options and the run's record.

    Raises
    ------
    InputError
        An unreadable table, or data the fit cannot use.
    """
    from pileimg.fit import fit_profiles
    from pileimg.io.atomic import write_json_atomic
    from pileimg.io.tables import read_profiles
    from pileimg.provenance import RunRecord

    opts = options if options is not None else FitOptions()
    params = {"profiles": str(profiles), **{k: v for k, v in asdict(opts).items() if k != "seed"}}
    record = RunRecord("fit", params, seed=opts.seed)
    with record.timer.stage("read"):
        table = read_profiles(profiles)
    record.ran("read", f"{len(table)} points, {table.n_profiles} profile(s), unit {table.length_unit}")
    kw: dict[str, Any] = dict(gamma=opts.gamma, eta=opts.eta, grain_size=opts.grain_size, hmin=opts.hmin)
    if opts.bootstrap:
        kw.update(bootstrap=opts.bootstrap, rng=opts.seed)
        record.ran("bootstrap", f"B = {opts.bootstrap} requested")
    else:
        record.skipped("bootstrap", "not requested (no bootstrap resamples): covariance uncertainties")
    results: Any
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with record.timer.stage("fit"):
            if opts.model == "auto":
                from pileimg.fit.select import select_model  # only here: it loads the error budgets

                results, _ = select_model(table, **kw)
            elif opts.model == "wet":
                from pileimg.fit.select import fit_wet

                results = fit_wet(table, by=opts.by, method=opts.method, fit_h0=opts.fit_h0, **kw)
            else:
                results = fit_profiles(table, model=opts.model, by=opts.by, method=opts.method, fit_h0=opts.fit_h0,
                                       **kw)
    for w in caught:
        log.warning("warning: %s", w.message)
    record.ran("fit", f"{opts.model} model, method {opts.method}" + (f", by {opts.by}" if opts.by else ", joint")
               + (" (wet: c held at the physical bound c >= 0, the dry fit where the free c < 0)"
                  if opts.model == "wet" else ""))
    run = FitRun(results, opts, record)
    if json_out is not None:
        write_json_atomic(Path(json_out), run.summary())
    return run
