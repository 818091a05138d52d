"""``pileimg simulate``: an ensemble of lattice-gas heaps, written to an output directory.

Writes into ``--out DIR``:

* ``profiles.csv`` and ``profiles.parquet``: right and left x(h) of every sample (lattice units,
  ``time`` in steps), final and at the ``--snapshots`` particle counts;
* ``kinks.csv``: kink density rho(h) and blocked-surface density rho_0(h) of the final heaps;
* ``counters.csv``: per-sample counters (injection waits, wall losses, hops, steps, ...);
* ``lattice_<k>.npz``: the final lattice of sample k (``sim.lattice.SimState.from_npz`` reads
  it), with its seed, the parameters and the snapshots;
* ``run.json``: version, git SHA, all parameters, seeds, library versions (numba included),
  timings and counters;
* ``checkpoints/checkpoint_<k>.npz`` with ``--checkpoint-every`` (``--resume`` continues them).
"""

from __future__ import annotations

import argparse
import logging
from typing import Any

from pileimg.cli import add_common, add_output_policy, out_path
from pileimg.checks import COUNT, WORKERS
from pileimg.cli._progress import dask_client, progress_bar
from pileimg.errors import InputError

__all__ = ["register", "params_from_args", "COLLISION_TABLES", "REDISTRIBUTION_RULES", "WET_BLOCKING_RULES"]

log = logging.getLogger(__name__)

# The rule names of sim.rules, written out so that building the parser does not import sim (and
# numpy); a test checks that they agree. SimParams validates them again.
COLLISION_TABLES = ("reconstructed", "no-rest-stop", "none")
REDISTRIBUTION_RULES = ("uniform-free", "free-not-up", "free-not-down", "blind-walk")
WET_BLOCKING_RULES = ("landing", "contact", "collision", "contact-mark", "hop")

_EXAMPLES = """examples:
  # a small dry heap, 4 samples on all cores
  pileimg simulate --size 128 --particles 4000 --samples 4 --seed 1 --out out/sim
  # the paper's dry run: L = 512, 80 000 particles, one every 8 steps, 16 samples
  pileimg simulate --size 512 --particles 80000 --inject-every 8 --samples 16 --seed 7 --out out/paper
  # wet sand, time series for the horizontal-shift check, checkpoints every 100 000 steps
  pileimg simulate --size 256 --particles 20000 --eta 0.005 --snapshots 5000,10000,15000 \\
      --checkpoint-every 100000 --seed 3 --out out/wet
  # continue a run that was killed
  pileimg simulate --size 256 --particles 20000 --eta 0.005 --snapshots 5000,10000,15000 \\
      --checkpoint-every 100000 --seed 3 --out out/wet --resume
  # the same ensemble on a Dask cluster
  pileimg simulate --size 256 --particles 20000 --samples 32 --seed 3 --backend dask \\
      --dask-scheduler tcp://10.0.0.5:8786 --out out/cluster
"""


def _snapshot_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.replace(" ", "").split(",") if v)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected comma-separated particle counts, got {text!r}") from exc
    return values


def _memory_size(text: str) -> int:
    from pileimg._parallel import parse_bytes

    try:
        return parse_bytes(text)
    except InputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``simulate`` sub-command.

    Parameters
    ----------
    sub : argparse._SubParsersAction
        The top-level parser's sub-commands (:func:`pileimg.cli.build_parser`).
    """
    p = sub.add_parser(
        "simulate",
        help="run the lattice-gas heap simulator (ensembles, checkpoints)",
        description=(
            "Grow 2-D heaps with the lattice-gas automaton of Alonso & Herrmann (1996), as specified in MODEL.md, "
            "and write their x(h) profiles, kink densities, final lattices and run.json. Lengths are lattice units "
            "(nearest-neighbour distance 1); h is measured from the plate (row 0 at h = sqrt(3)/2), x from the source column."
        ),
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    m = p.add_argument_group("model")
    m.add_argument("--size", type=int, default=512, metavar="L", help="box of L x L sites, L >= 16 (default 512)")
    m.add_argument("--particles", type=int, default=80_000, metavar="N", help="particles to inject (default 80000)")
    m.add_argument("--inject-every", type=int, default=8, metavar="K", help="one particle every K steps (default 8)")
    m.add_argument("--p", type=float, default=0.5, metavar="P", help="dissipation probability in [0, 1] (default 0.5)")
    m.add_argument("--g", type=float, default=0.5, metavar="G", help="gravity probability in (0, 1] (default 0.5)")
    m.add_argument("--eta", type=float, default=0.0, metavar="E", help="wet sand: blocking probability in [0, 1] (default 0, dry)")
    m.add_argument("--s", type=float, default=0.5, metavar="S", help="free-flight steering of downward movers (default 0.5)")
    m.add_argument("--g-up", type=float, default=None, metavar="GU", help="free-flight steering of upward movers (default: G)")
    m.add_argument("--side-walls", choices=("reflect", "open"), default="reflect", help="reflecting or open (removing) side walls")
    m.add_argument("--collision-table", choices=COLLISION_TABLES, default="reconstructed", help="free-collision table variant")
    m.add_argument("--redistribution", choices=REDISTRIBUTION_RULES, default="uniform-free", help="redistribution target rule")
    m.add_argument("--wet-blocking", choices=WET_BLOCKING_RULES, default="landing",
                   help="when a particle is blocked: on landing with probability ETA (MODEL.md), or at each event of the "
                        "rule with probability KAPPA*ETA (docs/simulator.md)")
    m.add_argument("--wet-kappa", type=float, default=1.0, metavar="KAPPA",
                   help="event rules: blocking probability per event is KAPPA*ETA (default 1; landing ignores it)")
    m.add_argument("--source-drop", type=int, default=0, metavar="ROWS",
                   help="inject this many rows (even) below the top; x keeps the source column as origin (default 0)")
    m.add_argument("--no-supported-join", action="store_true", help="switch off rule 11 (supported free rest particles join the heap)")
    m.add_argument("--max-steps", type=int, default=None, metavar="STEPS", help="hard cap on steps per sample (default 2*N*K + 100*L)")
    r = p.add_argument_group("run")
    r.add_argument("--samples", type=int, default=1, metavar="M", help="independent samples (default 1)")
    r.add_argument("--seed", type=int, default=0, metavar="SEED", help="root seed; samples use SeedSequence(SEED).spawn(M) (default 0)")
    r.add_argument("--kernel", choices=("fast", "dense"), default="fast", help="fast active-set kernel or dense reference (identical results)")
    r.add_argument("--jobs", type=WORKERS.parse, default=-1, metavar="J", help="worker processes (joblib; -1 = all cores, 1 = this process)")
    r.add_argument("--backend", choices=("auto", "sequential", "loky", "dask"), default="auto",
                   help="where samples run: auto = sequential for --jobs 1 or one sample, else loky processes")
    r.add_argument("--dask-scheduler", default=None, metavar="ADDRESS", help="scheduler address for --backend dask (default: a local cluster)")
    r.add_argument("--snapshots", type=_snapshot_list, default=(), metavar="N1,N2,...",
                   help="particle counts at which profiles are also recorded (time series for the horizontal-shift check)")
    r.add_argument("--kink-bin", type=float, default=4.0, metavar="W", help="height bin of kinks.csv in lattice units (default 4)")
    r.add_argument("--checkpoint-every", type=COUNT.parse, default=None, metavar="STEPS", help="checkpoint each sample every STEPS steps")
    r.add_argument("--resume", action="store_true", help="continue from the checkpoints in DIR (same parameters and seed)")
    r.add_argument("--max-memory", type=_memory_size, default=None, metavar="SIZE",
                   help="refuse runs estimated to need more memory than this (e.g. 8G; default: the memory available)")
    p.add_argument("--out", type=out_path, required=True, metavar="DIR", help="output directory")
    add_output_policy(p, resume=True)
    add_common(p)
    p.set_defaults(func=_run)


def params_from_args(args: argparse.Namespace) -> Any:
    """The :class:`sim.params.SimParams` of parsed arguments (validated there).

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of ``pileimg simulate``.

    Returns
    -------
    sim.params.SimParams
        The simulation's parameters.
    """
    from sim.params import SimParams

    return SimParams(
        L=args.size,
        particles=args.particles,
        inject_every=args.inject_every,
        p=args.p,
        g=args.g,
        eta=args.eta,
        s=args.s,
        g_up=args.g_up,
        side_walls=args.side_walls,
        collision_table=args.collision_table,
        redistribution=args.redistribution,
        wet_blocking=args.wet_blocking,
        wet_kappa=args.wet_kappa,
        source_drop=args.source_drop,
        supported_rest_joins_heap=not args.no_supported_join,
        max_steps=args.max_steps,
    )


def _say_ignored_wet_options(args: argparse.Namespace, params: Any) -> None:
    """Warn for wet-rule options that the run cannot use (they would be silently without effect)."""
    given = [f"--wet-blocking {args.wet_blocking}"] if args.wet_blocking != "landing" else []
    given += [f"--wet-kappa {args.wet_kappa:g}"] if args.wet_kappa != 1.0 else []
    if params.eta == 0 and given:
        log.warning("%s: no effect with --eta 0 (dry sand, nothing blocks)", " and ".join(given))
    elif args.wet_blocking == "landing" and args.wet_kappa != 1.0:
        log.warning("--wet-kappa %g: no effect with --wet-blocking landing (it has no event to scale)", args.wet_kappa)


def _run(args: argparse.Namespace) -> int:
    from pileimg.io.outdir import staged_output
    from pileimg.runs.simulation import plan_resources, simulate_to_dir

    params = params_from_args(args)
    _say_ignored_wet_options(args, params)
    if args.resume and args.fresh:
        raise InputError("--resume and --fresh exclude each other")
    backend, jobs = plan_resources(params, samples=args.samples, jobs=args.jobs, backend=args.backend,
                                   snapshots=len(set(args.snapshots)), max_memory=args.max_memory)
    with (progress_bar(args, total=args.samples * params.particles, unit="particle", desc="simulate", leave=False) as bar,
          staged_output(args.out, command="simulate", force=args.force, resume=args.resume, fresh=args.fresh) as stage,
          dask_client(backend, args.dask_scheduler, n_workers=jobs) as client):
        on_sample, on_progress = _particle_counters(bar, params.particles)
        simulate_to_dir(
            params, stage.path, samples=args.samples, seed=args.seed, kernel=args.kernel, backend=backend,
            n_jobs=jobs, snapshot_at=args.snapshots, kink_bin=args.kink_bin,
            checkpoint_every=args.checkpoint_every, resume=args.resume, client=client,
            on_sample=on_sample, on_progress=on_progress,
        )
    return 0


def _particle_counters(bar: Any, particles: int) -> tuple[Any, Any]:
    """``on_sample`` and ``on_progress`` callbacks that advance *bar* by particles injected (None, None without one).

    Over all samples: per chunk in this process, per finished sample from workers.
    """
    if bar is None:
        return None, None
    done: dict[int, int] = {}

    def on_progress(index: int, state: Any) -> None:
        n = int(state.counter("injected"))
        bar.update(n - done.get(index, 0))
        done[index] = n

    def on_sample(sample: Any) -> None:
        bar.update(particles - done.get(sample.index, 0))
        done[sample.index] = particles

    return on_sample, on_progress
