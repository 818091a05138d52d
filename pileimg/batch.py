"""Many inputs at once: ``pileimg profiles|analyze A B C --jobs N``.

Each input goes to its own sub-directory of the output; inputs run in parallel
through joblib (worker processes, or a Dask cluster). A failing input does not
stop the others: its error comes back in its result row.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pileimg.errors import InputError, PileimgError
from pileimg.parallel import BACKENDS

__all__ = ["process_input", "run_batch", "unique_out_dirs"]

log = logging.getLogger(__name__)


def process_input(
    source: str | os.PathLike[str],
    scene_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    command: str = "profiles",
    options: Mapping[str, Any] | None = None,
    model: str = "dry",
    bin_width: float | None = None,
    resume: bool = False,
    progress: Callable[[int], None] | None = None,
    log_level: int | None = None,
) -> dict[str, Any]:
    """Run ``profiles`` or ``analyze`` on one input; errors come back as data (``ok=False``).

    Parameters
    ----------
    source : path
        Video, image, image directory or multi-page TIFF.
    scene_path : path
        The scene TOML.
    out_dir : path
        Output directory of this input.
    command : {"profiles", "analyze"}
    options : mapping, optional
        :class:`pileimg.pipeline.ExtractOptions` fields.
    model, bin_width
        For ``analyze``: tail model and δ(h) bin width (cm).
    resume : bool
        Continue from ``out_dir/.partial``.
    progress : callable, optional
        Called with the number of frames done since the last call.
    log_level : int, optional
        Level of the ``pileimg`` logger in a worker process.

    Returns
    -------
    dict
        ``input, out, ok`` and either ``error`` or the frame counts (and ``gamma``, ``l_e``).
    """
    from pileimg.pipeline import ExtractOptions, run_analyze, run_profiles
    from pileimg.scene import load_scene

    if log_level is not None:
        logging.getLogger("pileimg").setLevel(log_level)
    source, out = str(source), str(out_dir)
    try:
        scene = load_scene(scene_path)
        opts = ExtractOptions(**dict(options or {}))
        extra: dict[str, Any] = {}
        if command == "analyze":
            res = run_analyze(source, scene, out, options=opts, model=model, bin_width=bin_width, progress=progress, resume=resume)
            pr = res["profiles_run"]
            from pileimg.fit.rounding import closing_line

            extra = {"gamma": float(res["fit"].params["gamma"].value), "l_e": float(res["fit"].params["l_e"].value),
                     "closing": closing_line(res["fit"])}
        elif command == "profiles":
            pr = run_profiles(source, scene, out, options=opts, progress=progress, resume=resume)
        else:
            raise InputError(f"command must be 'profiles' or 'analyze', got {command!r}")
    except PileimgError as exc:
        return {"input": source, "out": out, "ok": False, "error": str(exc)}
    return {"input": source, "out": out, "ok": True, "frames": pr.n_frames, "analysed": pr.n_ok,
            "skipped": pr.n_skipped, "touching_roi_edge": pr.n_touching, "truncated": pr.truncated,
            "last_good_index": pr.last_good_index, **extra}


def unique_out_dirs(inputs: Sequence[str | os.PathLike[str]], out_dir: str | os.PathLike[str]) -> list[Path]:
    """One sub-directory of *out_dir* per input, named by its stem and made unique."""
    outs, seen = [], set()
    for src in inputs:
        stem = Path(src).stem or Path(src).name
        cand, k = stem, 1
        while cand in seen:
            k += 1
            cand = f"{stem}_{k}"
        seen.add(cand)
        outs.append(Path(out_dir) / cand)
    return outs


def run_batch(
    inputs: Sequence[str | os.PathLike[str]],
    scene_path: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    command: str = "profiles",
    options: Mapping[str, Any] | None = None,
    model: str = "dry",
    bin_width: float | None = None,
    jobs: int = 1,
    backend: str = "loky",
    client: Any = None,
    resume: bool = False,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> list[dict[str, Any]]:
    """Process several inputs into ``out_dir/<name>/`` and write a batch ``run.json``.

    Parameters
    ----------
    inputs : sequence of path
        The inputs.
    jobs : int
        Parallel workers (1: in this process).
    backend : {"sequential", "loky", "dask"}
        joblib backend; ``"dask"`` needs *client* (see :func:`pileimg.parallel.dask_cluster`).
    on_result : callable, optional
        Called with each input's result as it arrives.

    Other parameters are those of :func:`process_input`.

    Returns
    -------
    list of dict
        One result per input, in input order.
    """
    import joblib

    from pileimg.provenance import RunRecord

    if jobs < 1:
        raise InputError(f"jobs (--jobs) must be >= 1, got {jobs}")
    if backend not in BACKENDS:
        raise InputError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if backend == "dask" and client is None:
        raise InputError("the dask backend needs a dask.distributed client")
    outs = unique_out_dirs(inputs, out_dir)
    level = logging.getLogger("pileimg").level
    record = RunRecord(command=command, parameters={"inputs": [str(s) for s in inputs], "scene_file": str(scene_path),
                                                    **dict(options or {}), "model": model, "bin_width": bin_width,
                                                    "jobs": jobs, "backend": backend})
    kw: dict[str, Any] = dict(command=command, options=dict(options or {}), model=model, bin_width=bin_width, resume=resume, log_level=level)
    results: list[dict[str, Any]] = []

    def collect(stream: Any) -> None:
        for r in stream:
            results.append(r)
            if on_result is not None:
                on_result(r)

    with record.timer.stage("batch"):
        if jobs == 1 or backend == "sequential":
            collect(process_input(s, scene_path, o, **kw) for s, o in zip(inputs, outs))
        else:
            tasks = [joblib.delayed(process_input)(s, scene_path, o, **kw) for s, o in zip(inputs, outs)]
            config = {"backend": "dask", "client": client} if backend == "dask" else {"backend": "loky"}
            with joblib.parallel_config(**config):
                collect(joblib.Parallel(n_jobs=jobs, return_as="generator")(tasks))
    record.ran("batch", f"{len(outs)} inputs, {jobs} job(s), {backend} backend")
    record.extra["results"] = results
    record.write(out_dir)
    return results
