"""Speed of the simulator kernels at paper size (sim-core's own measurement script).

    python benchmarks/sim_kernel_speed.py [--particles 80000] [--size 512] [--dense-steps 200]

1. The fast kernel grows a whole paper-size heap (L = 512, 80 000 particles, one every 8 steps):
   CPU time (``time.process_time``, one thread) and wall time, after the JIT is loaded.
2. The dense reference is timed on a prefix of ``--dense-steps`` steps starting from the fast
   run's state half-way through (a grown heap, snapshot at N/2 injected), and its time is
   scaled per step to the whole run. The fast kernel is timed on the same prefix, and both
   prefixes must end in identical states (checked).
3. Memory: peak traced allocations (tracemalloc) of one fast sample and the growth of the
   process's peak RSS during it. Numba's own allocations (NRT) are not traced; RSS sees them.
4. Scaling of the fast kernel's CPU time with N (fixed L) and with L (fixed N).
"""

from __future__ import annotations

import argparse
import resource
import time
import tracemalloc

import numpy as np

from sim.engine import advance, simulate
from sim.lattice import SimState
from sim.params import SimParams


def _cpu(fn):
    w0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.process_time() - c0, time.perf_counter() - w0, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=80_000)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--every", type=int, default=8)
    ap.add_argument("--dense-steps", type=int, default=200)
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--no-scaling", action="store_true")
    args = ap.parse_args()

    simulate(SimParams(L=32, particles=20), seed=0)  # load the JIT cache outside the timings
    params = SimParams(L=args.size, particles=args.particles, inject_every=args.every)

    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracemalloc.start()
    cpu, wall, res = _cpu(lambda: simulate(params, seed=args.seed, snapshot_at=(args.particles // 2,)))
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    steps = res.state.step
    print(f"fast, whole sample: L={args.size} N={args.particles} every={args.every}: {steps} steps, "
          f"CPU {cpu:.2f} s, wall {wall:.2f} s, completed={res.completed}")
    print(f"  counters: {res.counters}")
    print(f"memory: traced peak {peak / 2**20:.1f} MiB, peak RSS growth {(rss1 - rss0) / 1024:.1f} MiB, "
          f"peak RSS {rss1 / 1024:.1f} MiB (process incl. imports)")

    snap = res.snapshots[0]
    # rebuild the exact mid-run state by replay (snapshots hold only the lattice)
    state = SimState.new(args.size)
    advance(state, params, snap.step, seed=args.seed)
    assert np.array_equal(state.cells, snap.cells)
    a, b = state.copy(), state.copy()
    n = args.dense_steps
    cpu_f, _, _ = _cpu(lambda: advance(a, params, n, seed=args.seed, kernel="fast"))
    cpu_d, _, _ = _cpu(lambda: advance(b, params, n, seed=args.seed, kernel="dense"))
    same = np.array_equal(a.cells, b.cells) and np.array_equal(a.flags, b.flags) and np.array_equal(a.counters, b.counters)
    per_d = cpu_d / n
    print(f"prefix of {n} steps from step {snap.step} (N/2 injected): dense {1e3 * per_d:.2f} ms/step, "
          f"fast {1e3 * cpu_f / n:.3f} ms/step (incl. its O(L^2) list build per call); identical={same}")
    print(f"dense scaled per step to the whole run: {per_d * steps:.0f} s CPU -> fast is "
          f"{per_d * steps / cpu:.0f}x faster")

    if args.no_scaling:
        return
    print("scaling of the fast kernel (CPU s), one sample each:")
    for n_part in (10_000, 20_000, 40_000, 80_000):
        c, _, r = _cpu(lambda n_part=n_part: simulate(SimParams(L=512, particles=n_part, inject_every=8), seed=1))
        print(f"  L=512 N={n_part:6d}: {c:6.2f} s  ({r.state.step} steps)")
    for L in (128, 256, 512, 1024):
        c, _, r = _cpu(lambda L=L: simulate(SimParams(L=L, particles=5_000, inject_every=8), seed=1))
        print(f"  N=5000 L={L:5d}: {c:6.2f} s  ({r.state.step} steps)")


if __name__ == "__main__":
    main()
