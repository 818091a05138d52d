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

__all__ = ["register", "params_from_args", "COLLISION_TABLES", "REDISTRIBUTION_RULES", "WET_BLOCKING_RULES", "PRESET_NAMES"]

log = logging.getLogger(__name__)

# The rule names of sim.rules and the preset names of sim.presets, written out so that building the
# parser does not import sim (and numpy); a test checks that they agree. SimParams validates them again.
COLLISION_TABLES = ("reconstructed", "no-rest-stop", "none")
REDISTRIBUTION_RULES = ("uniform-free", "free-not-up", "free-not-down", "blind-walk")
WET_BLOCKING_RULES = ("landing", "contact", "collision", "contact-mark", "hop")
PRESET_NAMES = ("fig3", "fig4-eta0.002", "fig4-eta0.005")

_EXAMPLES = """examples:
  # the paper's figures as docs/simulator.md argues for them (16 samples each unless --samples)
  pileimg simulate --preset fig3 --seed 7 --out out/fig3
  pileimg simulate --preset fig4-eta0.005 --samples 8 --seed 7 --out out/fig4-eta0.005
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


# The model options: (flags, add_argument keywords); the SimParams field each sets is in _FIELDS.
_MODEL_OPTIONS: tuple[tuple[tuple[str, ...], dict[str, Any]], ...] = (
    (("--size",), dict(type=int, metavar="L", help="box of L x L sites, L >= 16 (default 512)")),
    (("--particles",), dict(type=int, metavar="N", help="particles to inject (default 80000)")),
    (("--inject-every",), dict(type=int, metavar="K", help="one particle every K steps (default 8)")),
    (("--p",), dict(type=float, metavar="P", help="dissipation probability in [0, 1] (default 0.5)")),
    (("--g",), dict(type=float, metavar="G", help="gravity probability in (0, 1] (default 0.5)")),
    (("--eta",), dict(type=float, metavar="E", help="wet sand: blocking probability in [0, 1] (default 0, dry)")),
    (("--s",), dict(type=float, metavar="S", help="free-flight steering of downward movers (default 0.5)")),
    (("--g-up",), dict(type=float, metavar="GU", help="free-flight steering of upward movers (default: G)")),
    (("--side-walls",), dict(choices=("reflect", "open"), help="reflecting (default) or open (removing) side walls")),
    (("--collision-table",), dict(choices=COLLISION_TABLES, help="free-collision table variant (default reconstructed)")),
    (("--redistribution",), dict(choices=REDISTRIBUTION_RULES, help="redistribution target rule (default uniform-free)")),
    (("--wet-blocking",), dict(choices=WET_BLOCKING_RULES,
                               help="when a particle is blocked: on landing with probability ETA (default, docs/model.md "
                                    "rule 10), or also at each event of the rule with probability KAPPA*ETA")),
    (("--wet-kappa",), dict(type=float, metavar="KAPPA",
                            help="event rules: blocking probability per event is KAPPA*ETA (default 1; landing ignores it)")),
    (("--source-drop",), dict(type=int, metavar="ROWS",
                              help="inject this many rows (even) below the top; x keeps the source column as origin (default 0)")),
    (("--no-supported-join",), dict(action="store_true", help="switch off rule 11 (supported free rest particles join the heap)")),
    (("--max-steps",), dict(type=int, metavar="STEPS", help="hard cap on steps per sample (default 2*N*K + 100*L)")),
)
# argparse destination -> SimParams field
_FIELDS = {"size": "L", "particles": "particles", "inject_every": "inject_every", "p": "p", "g": "g", "eta": "eta",
           "s": "s", "g_up": "g_up", "side_walls": "side_walls", "collision_table": "collision_table",
           "redistribution": "redistribution", "wet_blocking": "wet_blocking", "wet_kappa": "wet_kappa",
           "source_drop": "source_drop", "max_steps": "max_steps"}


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
            "Grow 2-D heaps with the lattice-gas automaton of Alonso & Herrmann (1996), as specified in docs/model.md, "
            "and write their x(h) profiles, kink densities, final lattices and run.json. Lengths are lattice units "
            "(nearest-neighbour distance 1); h is measured from the plate (row 0 at h = sqrt(3)/2), x from the source column."
        ),
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    m = p.add_argument_group("model (or --preset)")
    m.add_argument("--preset", choices=PRESET_NAMES, default=None,
                   help="the model of one of the paper's figures: sets L, N, the injection rate, eta, the wet rule and its "
                        "constant as docs/simulator.md argues for them (no other model option may be given with it); "
                        "--samples defaults to the paper's 16")
    for flags, kw in _MODEL_OPTIONS:
        m.add_argument(*flags, default=argparse.SUPPRESS, **kw)  # absent unless given: --preset refuses them
    r = p.add_argument_group("run")
    r.add_argument("--samples", type=COUNT.parse, default=None, metavar="M", help="independent samples (default 1; 16 with --preset)")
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


def _given_model_options(args: argparse.Namespace) -> list[str]:
    """The model options given on the command line, as typed (``--size``, ...)."""
    given = [f"--{dest.replace('_', '-')}" for dest in _FIELDS if hasattr(args, dest)]
    return given + (["--no-supported-join"] if hasattr(args, "no_supported_join") else [])


def params_from_args(args: argparse.Namespace) -> Any:
    """The :class:`sim.params.SimParams` of parsed arguments (validated there).

    Without ``--preset`` every model option not given keeps the ``SimParams`` default; with it
    the preset's model is used and a model option given beside it is an error.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed arguments of ``pileimg simulate``.

    Returns
    -------
    sim.params.SimParams
        The simulation's parameters.

    Raises
    ------
    InputError
        A model option given together with ``--preset``.
    """
    from sim.params import SimParams

    if getattr(args, "preset", None) is not None:
        from sim.presets import get_preset

        given = _given_model_options(args)
        if given:
            raise InputError(f"--preset {args.preset} sets the model; drop {', '.join(given)} (or drop --preset)")
        return get_preset(args.preset).params
    values = {field: getattr(args, dest) for dest, field in _FIELDS.items() if hasattr(args, dest)}
    if hasattr(args, "no_supported_join"):
        values["supported_rest_joins_heap"] = not args.no_supported_join
    return SimParams(**values)


def _samples(args: argparse.Namespace) -> int:
    """``--samples``, or its default: the preset's sample count (the paper's 16), else 1."""
    if args.samples is not None:
        return int(args.samples)
    if getattr(args, "preset", None) is not None:
        from sim.presets import get_preset

        return get_preset(args.preset).samples
    return 1


def _say_ignored_wet_options(args: argparse.Namespace, params: Any) -> None:
    """Warn for wet-rule options that the run cannot use (they would be silently without effect)."""
    given = [f"--wet-blocking {params.wet_blocking}"] if hasattr(args, "wet_blocking") and params.wet_blocking != "landing" else []
    given += [f"--wet-kappa {params.wet_kappa:g}"] if hasattr(args, "wet_kappa") and params.wet_kappa != 1.0 else []
    if params.eta == 0 and given:
        log.warning("%s: no effect with --eta 0 (dry sand, nothing blocks)", " and ".join(given))
    elif params.wet_blocking == "landing" and hasattr(args, "wet_kappa") and params.wet_kappa != 1.0:
        log.warning("--wet-kappa %g: no effect with --wet-blocking landing (it has no event to scale)", params.wet_kappa)


def _run(args: argparse.Namespace) -> int:
    from pileimg.io.outdir import staged_output
    from pileimg.runs.simulation import plan_resources, simulate_to_dir

    params = params_from_args(args)
    samples = _samples(args)
    _say_ignored_wet_options(args, params)
    if args.resume and args.fresh:
        raise InputError("--resume and --fresh exclude each other")
    backend, jobs = plan_resources(params, samples=samples, jobs=args.jobs, backend=args.backend,
                                   snapshots=len(set(args.snapshots)), max_memory=args.max_memory)
    with (progress_bar(args, total=samples * params.particles, unit="particle", desc="simulate", leave=False) as bar,
          staged_output(args.out, command="simulate", force=args.force, resume=args.resume, fresh=args.fresh) as stage,
          dask_client(backend, args.dask_scheduler, n_workers=jobs) as client):
        on_sample, on_progress = _particle_counters(bar, params.particles)
        simulate_to_dir(
            params, stage.path, samples=samples, seed=args.seed, kernel=args.kernel, backend=backend,
            n_jobs=jobs, snapshot_at=args.snapshots, kink_bin=args.kink_bin,
            checkpoint_every=args.checkpoint_every, resume=args.resume, preset=args.preset, client=client,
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
