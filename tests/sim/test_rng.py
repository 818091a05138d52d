"""Counter-based RNG: the three twins agree bit for bit; the numbers look uniform and independent."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from sim.errors import InputError
from sim import kernels, lattice, rng

U64 = st.integers(min_value=0, max_value=2**64 - 1)
SMALL = st.integers(min_value=0, max_value=2**40)


@settings(max_examples=60, deadline=None)
@given(seed=U64, step=SMALL, site=st.integers(0, 2**30), purpose=st.integers(0, 2**40))
def test_plain_numpy_and_numba_twins_agree(seed, step, site, purpose):
    a = rng.uniform(seed, step, site, purpose)
    b = rng.uniform_array(seed, step, np.array([site]), purpose)[0]
    c = kernels.rng_uniform(np.uint64(seed), step, site, purpose)
    assert a == b == c
    assert 0.0 <= a < 1.0


def test_mix64_is_the_splitmix64_finaliser():
    # first two outputs of the reference SplitMix64 generator seeded with 0 (Vigna's splitmix64.c)
    golden = 0x9E3779B97F4A7C15
    assert rng.mix64(golden) == 0xE220A8397B1DCDAF
    assert rng.mix64((2 * golden) & rng.MASK64) == 0x6E789E6AA1B965F4


def test_uniformity_and_independence():
    sites = np.arange(200_000)
    u = rng.uniform_array(12345, 7, sites, rng.P_GRAVITY)
    assert stats.kstest(u, "uniform").pvalue > 1e-3
    v = rng.uniform_array(12345, 7, sites, rng.P_COLLIDE)
    w = rng.uniform_array(12345, 8, sites, rng.P_GRAVITY)
    x = rng.uniform_array(12346, 7, sites, rng.P_GRAVITY)
    for other in (v, w, x, np.roll(u, 1)):
        assert abs(np.corrcoef(u, other)[0, 1]) < 0.01  # 4.5 sigma for n = 2e5
    # 53 random bits: no repeats among 2e5 draws
    assert np.unique(u).size == u.size


def test_purposes_of_redistribution_do_not_collide():
    codes = {rng.redistribution_purpose(e, h) for e in range(16) for h in range(200)}
    codes |= {rng.block_purpose(e) for e in range(16)}
    codes |= {rng.P_GRAVITY, rng.P_COLLIDE, rng.P_PLATE, rng.P_PLATE + 1} | {rng.P_STEER + k for k in range(6)}
    assert len(codes) == 16 * 200 + 16 + 4 + 6


def test_kernel_constants_come_from_one_module():
    from sim import _bits, reference, rules

    assert (kernels._REST, kernels._HEAP, kernels._BLOCKED, kernels._BOTTOM) == (
        lattice.REST, lattice.HEAP, lattice.BLOCKED, lattice.BOTTOM,
    ) == (_bits.REST, _bits.HEAP, _bits.BLOCKED, _bits.BOTTOM)
    assert (kernels._P_GRAVITY, kernels._P_STEER, kernels._P_COLLIDE, kernels._P_PLATE, kernels._P_REDIST,
            kernels._P_BLOCK) == (rng.P_GRAVITY, rng.P_STEER, rng.P_COLLIDE, rng.P_PLATE, rng.P_REDIST, rng.P_BLOCK)
    assert (kernels._C_INJECTED, kernels._C_REMOVED, kernels._C_WAITS, kernels._C_HOPS, kernels._C_HEAPCOLL,
            kernels._C_FREESTOP, kernels._C_PLATESTOP, kernels._C_BLOCKED, kernels._C_GRAVITY) == tuple(
        lattice.COUNTERS.index(n) for n in lattice.COUNTERS)
    assert rules.P_STICK is _bits.P_STICK and reference.P_EVENT is _bits.P_EVENT
    # the bit layout module imports nothing (numba freezes these values into the kernels)
    from pathlib import Path

    src = Path(_bits.__file__).read_text()
    assert [ln for ln in src.splitlines() if ln.startswith(("import ", "from "))] == ["from __future__ import annotations"]


@pytest.mark.parametrize("bad", [-1, 2**64, 1.5, "7", True, None])
def test_bad_seeds_are_refused(bad):
    with pytest.raises(InputError, match="seed"):
        rng.check_seed(bad)


def test_seed_from_sequence_gives_distinct_64_bit_seeds():
    seeds = [rng.seed_from_sequence(s) for s in np.random.SeedSequence(2026).spawn(16)]
    assert len(set(seeds)) == 16
    assert all(0 <= s < 2**64 and isinstance(s, int) for s in seeds)
    assert rng.check_seed(np.uint64(seeds[0])) == seeds[0]
