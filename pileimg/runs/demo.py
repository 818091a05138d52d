"""``pileimg demo``: the whole flow on the bundled ``data_samples`` and a small simulation.

1. Analyse the bundled video with ``--model auto``: profiles, alignment, averaging,
   both tail models with their error budgets, and the dry/wet verdict (``fit.json``,
   ``fit_dry.json``, ``fit_wet.json``).
2. Run a small dry lattice-gas ensemble.
3. Compare experiment and simulation in grain units (``--model auto``: budgets and verdicts).
4. A quick error-against-run-time table of the fitter.
5. One self-contained HTML report of all of it.

The sub-runs name each other by paths relative to the directory that names them
(``compare/run.json`` records ``../experiment``; ``report.html`` heads its sections
``experiment``, ``simulation``, ...), so a demo directory stays valid wherever it is moved:
in particular when ``pileimg demo`` writes it into a staging directory and moves it into
place only once every stage has succeeded.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Callable
from dataclasses import replace
from importlib.resources import files
from pathlib import Path

from pileimg.errors import InputError
from pileimg.fit.rounding import closing_line, format_measurement
from pileimg.io.atomic import write_text_atomic
from pileimg.io.runlog import capture_run_log
from pileimg.io.rundir import RunOutputs, load_run_dir, read_run_json
from pileimg.io.tables import write_table
from pileimg.runs.analyze import run_analyze
from pileimg.provenance import RunRecord
from pileimg.report import render_report
from pileimg.runs.bench import load_benchmark
from pileimg.runs.compare import compare_run_dirs
from pileimg.scene import load_scene
from sim.params import SimParams
from pileimg.runs.simulation import simulate_to_dir

__all__ = ["DEMO_SIMULATION", "DEMO_STAGES", "data_samples_dir", "run_demo", "demo_headline"]

log = logging.getLogger(__name__)

#: The demo's simulation: small enough for seconds on one core, big enough for a tail.
DEMO_SIMULATION = {"L": 256, "particles": 20000, "inject_every": 8, "samples": 4}


#: The stages of the demo, in order.
DEMO_STAGES = ("experiment", "simulation", "compare", "bench", "report")


def data_samples_dir() -> Path:
    """The bundled ``data_samples/`` folder.

    ``$PILEIMG_DATA_SAMPLES`` overrides; a wheel install carries it as ``pileimg.data_samples``;
    an editable install finds it beside the package in the source tree.

    Returns
    -------
    Path
        The first of those folders that holds ``scene.toml``.

    Raises
    ------
    InputError
        None of them does.
    """
    env = os.environ.get("PILEIMG_DATA_SAMPLES")
    candidates = [Path(env)] if env else []
    try:
        # a namespace package: resolve through a file in it, not the (multiplexed) folder
        candidates.append(Path(str(files("pileimg.data_samples").joinpath("scene.toml"))).parent)
    except ModuleNotFoundError:
        pass  # editable install: the source tree's folder below
    candidates.append(Path(__file__).resolve().parents[2] / "data_samples")
    for here in candidates:
        if (here / "scene.toml").is_file():
            return here
    raise InputError(
        f"data samples not found (looked in {', '.join(str(c) for c in candidates)}); reinstall pileimg or set PILEIMG_DATA_SAMPLES"
    )


def _material(data: Path) -> str:
    """What the bundled sample is, from its ``truth.json`` description (no truth in the code)."""
    try:
        desc = str(json.loads((data / "truth.json").read_text(encoding="utf-8")).get("description", ""))
    except (OSError, ValueError):
        return "the bundled heap"
    low = desc.lower()
    for word in ("polenta", "lead spheres", "glass beads", "sand"):
        if word in low:
            return word
    return "the bundled heap"


def _named(directory: Path, base: Path) -> RunOutputs:
    """The run *directory*, loaded, with its path relative to *base* (the directory that names it)."""
    return replace(load_run_dir(directory), path=Path(os.path.relpath(directory, base)))


def _experiment(data: Path, out: Path, record: RunRecord) -> Path:
    """Stage 1: ``analyze --model auto`` of the bundled video."""
    exp_dir = out / "experiment"
    video = data / "heap.avi"
    with record.timer.stage("experiment"), capture_run_log(exp_dir):
        res = run_analyze(video, load_scene(data / "scene.toml"), exp_dir, model="auto")
    record.ran("experiment", f"analyze --model auto {video.name} with {data.name}/scene.toml: {closing_line(res['fit'])}")
    record.extra["headline"] = f"experiment: {closing_line(res['fit'])}"
    return exp_dir


def _simulation(out: Path, record: RunRecord, seed: int) -> Path:
    """Stage 2: a small dry ensemble (:data:`DEMO_SIMULATION`)."""
    sim_dir = out / "simulation"
    sim = DEMO_SIMULATION
    with record.timer.stage("simulation"), capture_run_log(sim_dir):
        params = SimParams(L=sim["L"], particles=sim["particles"], inject_every=sim["inject_every"])
        simulate_to_dir(params, sim_dir, samples=sim["samples"], seed=seed, backend="sequential")
    record.ran("simulation", f"{sim['samples']} dry samples, L = {sim['L']}, {sim['particles']} particles")
    return sim_dir


def _compare(exp_dir: Path, sim_dir: Path, out: Path, record: RunRecord) -> Path:
    """Stage 3: ``compare --model auto``, naming the two runs by paths relative to its own directory."""
    cmp_dir = out / "compare"
    with record.timer.stage("compare"), capture_run_log(cmp_dir):
        compare_run_dirs(_named(exp_dir, cmp_dir), _named(sim_dir, cmp_dir), out_dir=cmp_dir, model="auto")
    record.ran("compare", "same fitter on experiment and simulation, in grain units")
    return cmp_dir


def _bench(out: Path, record: RunRecord) -> Path:
    """Stage 4: the quick fit work-precision table (left out where the benchmark scripts are absent)."""
    bench_dir = out / "bench"
    with record.timer.stage("bench"):
        try:
            bench = load_benchmark("fit")
        except InputError as exc:
            record.skipped("bench", str(exc))
            return bench_dir
        with capture_run_log(bench_dir):
            tables = bench.run(quick=True)
        for name, table in tables.items():
            write_table(table, bench_dir / f"bench_fit_{name}.csv")
        RunRecord("bench", parameters={"benchmarks": ["fit"], "quick": True}).write(bench_dir)
    record.ran("bench", "quick fit work-precision table")
    return bench_dir


def demo_headline(out_dir: str | os.PathLike[str]) -> str:
    """The demo's answer in one line: the experiment's verdict, gamma and l_e with their total
    uncertainties, and the simulation's l_e in grain units.

    Parameters
    ----------
    out_dir : path
        A demo directory (:func:`run_demo`).

    Returns
    -------
    str
        E.g. ``"experiment: dry; gamma = 0.98000 +/- 0.00017, l_e = 0.1501 +/- 0.0014 cm; simulation: l_e/l = ..."``.

    Raises
    ------
    InputError
        The directory holds no demo run.
    """
    out = Path(out_dir)
    run = read_run_json(out)
    if run.get("command") != "demo" or "headline" not in run:
        raise InputError(f"{out}: not a demo directory (no headline in its run.json)")
    return str(run["headline"])


def run_demo(
    out_dir: str | os.PathLike[str],
    *,
    seed: int = 2024,
    on_stage: Callable[[str], None] | None = None,
) -> Path:
    """Run the demo into *out_dir* and return the path of ``report.html``.

    Parameters
    ----------
    out_dir : path
        Output directory; gets ``experiment/``, ``simulation/``, ``compare/``, ``bench/``,
        ``report.html`` and ``run.json``. Nothing written names *out_dir* itself (paths are
        relative), so the directory may be moved into place afterwards.
    seed : int
        Root seed of the simulation ensemble.
    on_stage : callable, optional
        Called with each stage's name (:data:`DEMO_STAGES`) as it starts.

    Returns
    -------
    Path
        ``report.html`` in *out_dir*.
    """
    out = Path(out_dir)
    data = data_samples_dir()
    record = RunRecord("demo", parameters={"data_samples": str(data), "video": "heap.avi", "simulation": DEMO_SIMULATION},
                       seed=seed)

    def stage(name: str) -> None:
        log.info("demo: %s", name)
        if on_stage is not None:
            on_stage(name)

    stage("experiment")
    exp_dir = _experiment(data, out, record)
    stage("simulation")
    sim_dir = _simulation(out, record, seed)
    stage("compare")
    cmp_dir = _compare(exp_dir, sim_dir, out, record)
    sim_fit = load_run_dir(sim_dir).fits.get("fit", {})
    le = (sim_fit.get("params") or {}).get("l_e") or {}
    if le.get("value") is not None:  # lattice units: the grain is one site
        record.extra["headline"] += (f"; simulation: l_e/l = "
                                     f"{format_measurement(float(le['value']), float(le.get('stderr') or 'nan'))}")
    stage("bench")
    bench_dir = _bench(out, record)
    stage("report")
    with record.timer.stage("report"):
        runs = [_named(d, out) for d in (exp_dir, sim_dir, cmp_dir, bench_dir) if d.is_dir()]
        report = write_text_atomic(out / "report.html", render_report(runs, title=f"pileimg demo: {_material(data)} and the lattice gas"))
    record.ran("report", "report.html from the run directories")
    record.write(out)
    return report
