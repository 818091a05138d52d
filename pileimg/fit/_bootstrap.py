"""Bootstrap uncertainties: resampling whole profiles (several) or points (one profile)."""

from __future__ import annotations

import logging
import math
from types import SimpleNamespace
from typing import Any

import numpy as np

from pileimg.errors import FitError
from pileimg.fit._coef import fit_coef
from pileimg.fit._derived import derive_params
from pileimg.fit.result import Param

__all__ = ["bootstrap_params"]

log = logging.getLogger(__name__)


def bootstrap_params(
    data: Any,
    params: dict[str, Param],
    *,
    n_boot: int,
    rng: np.random.Generator | int | None,
    method: str,
    fit_h0: bool,
    eta: float | None,
    grain_size: float,
    wet: bool,
    B_fixed: float | None,
    absolute_sigma: bool,
) -> dict[str, Param]:
    """Replace stderr and ci95 of ``params`` by bootstrap estimates (values unchanged).

    With several profiles whole profiles are resampled with replacement (each drawn copy
    gets its own offset), which keeps the correlation of points within a profile; with one
    profile the points are resampled. stderr is the standard deviation of the replicates,
    ci95 the 2.5 and 97.5 percentiles. ``h_m`` of a profile uses the replicates that drew it.

    Parameters
    ----------
    data : object
        The validated input of :func:`pileimg.fit.fit_tail` (``h``, ``x``, ``gidx``, ``G``,
        ``w``, ``sigma``, ``sigma_h``, ``labels``, ...).
    params : dict of str to Param
        The parameters of the full-data fit.
    n_boot : int
        Number of resamples.
    rng : numpy.random.Generator or int or None
        Random source (explicit, for reproducibility).
    method : {"linear", "odr", "nls"}
        Fit method of each replicate.
    fit_h0 : bool
        Fit the height origin ``h0`` in each replicate.
    eta : float or None
        Blocking probability, for ``c_prime``.
    grain_size : float
        Grain size ``l`` (length unit).
    wet : bool
        The wet model.
    B_fixed : float or None
        ``B = -1/gamma`` held fixed, or ``None``.
    absolute_sigma : bool
        Sigmas taken as absolute.

    Returns
    -------
    dict of str to Param
        ``params`` with the bootstrap stderr and percentile ci95 (NaN where fewer than two
        replicates could be fitted; fixed parameters unchanged).
    """
    gen = np.random.default_rng(rng)
    G = data.G
    members = [np.flatnonzero(data.gidx == g) for g in range(G)]
    samples: dict[str, list[float]] = {k: [] for k in params}
    failed = 0
    for _ in range(n_boot):
        if G > 1:
            pick = gen.integers(0, G, G)
            idx = np.concatenate([members[g] for g in pick])
            gidx = np.concatenate([np.full(members[g].size, j, dtype=np.intp) for j, g in enumerate(pick)])
            Gb = G
        else:
            pick = np.zeros(1, dtype=np.intp)
            idx = gen.integers(0, data.h.size, data.h.size)
            gidx = np.zeros(idx.size, dtype=np.intp)
            Gb = 1
        sub = SimpleNamespace(
            h=data.h[idx], x=data.x[idx], gidx=gidx, G=Gb, w=data.w[idx],
            sigma=None if data.sigma is None else data.sigma[idx],
            sigma_h=None if data.sigma_h is None else data.sigma_h[idx],
        )
        labels = [str(j) for j in range(Gb)]
        try:
            fit = fit_coef(sub, method=method, fit_h0=fit_h0, wet=wet, B_fixed=B_fixed, absolute_sigma=absolute_sigma)
            s = sub.h - fit.value("h0")
            s_top = np.array([s[gidx == j].max() for j in range(Gb)])
            rep, _, _ = derive_params(fit, wet=wet, groups=labels, s_top=s_top, eta=eta, grain_size=grain_size,
                                      absolute_sigma=absolute_sigma)
        except FitError:
            failed += 1
            continue
        seen: set[int] = set()
        for j, g in enumerate(pick):
            if int(g) in seen:
                continue
            seen.add(int(g))
            src = "h_m" if Gb == 1 else f"h_m[{j}]"
            dst = "h_m" if G == 1 else f"h_m[{data.labels[g]}]"
            samples[dst].append(rep[src].value)
        for k, p in rep.items():
            if not k.startswith("h_m") and k in samples:
                samples[k].append(p.value)
    if failed:
        log.info("bootstrap: %d of %d resamples could not be fitted", failed, n_boot)
    out: dict[str, Param] = {}
    for k, p in params.items():
        vals = np.asarray(samples[k], dtype=float)
        vals = vals[np.isfinite(vals)]
        if p.fixed:
            out[k] = p
        elif vals.size >= 2:
            lo, hi = np.percentile(vals, [2.5, 97.5])
            out[k] = Param(k, p.value, float(np.std(vals, ddof=1)), (float(lo), float(hi)))
        else:
            out[k] = Param(k, p.value, math.nan, (math.nan, math.nan))
    return out
