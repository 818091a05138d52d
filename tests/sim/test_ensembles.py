"""Ensembles: SeedSequence seeding, identical results across backends (joblib processes, a real
Dask LocalCluster), conservation, and the measurements on simulated heaps."""

from __future__ import annotations

import numpy as np
import pytest

from sim.errors import ConfigError, InputError
from sim.ensembles import EnsembleResult, run_ensemble, run_sample, sample_seeds
from sim.params import SimParams

SMALL = SimParams(L=24, particles=80, inject_every=4, eta=0.2)
SNAPS = (20, 40)


def _assert_same(a: EnsembleResult, b: EnsembleResult) -> None:
    assert len(a.samples) == len(b.samples)
    for x, y in zip(a.samples, b.samples):
        assert (x.index, x.seed, x.step, x.counters, x.completed) == (y.index, y.seed, y.step, y.counters, y.completed)
        np.testing.assert_array_equal(x.cells, y.cells)
        np.testing.assert_array_equal(x.flags, y.flags)
        assert [(s.n_injected, s.step) for s in x.snapshots] == [(s.n_injected, s.step) for s in y.snapshots]
        for s, t in zip(x.snapshots, y.snapshots):
            np.testing.assert_array_equal(s.cells, t.cells)
    assert a.profiles().equals(b.profiles())


@pytest.fixture(scope="module")
def sequential() -> EnsembleResult:
    return run_ensemble(SMALL, n_samples=3, seed=42, backend="sequential", snapshot_at=SNAPS)


def test_sample_seeds_follow_seedsequence_spawn() -> None:
    seeds = sample_seeds(42, 4)
    children = np.random.SeedSequence(42).spawn(4)
    assert seeds == [int(c.generate_state(1, np.uint64)[0]) for c in children]
    assert len(set(seeds)) == 4
    assert sample_seeds(42, 6)[:4] == seeds  # adding samples keeps the earlier ones
    with pytest.raises(InputError, match="seed"):
        sample_seeds(-1, 2)
    with pytest.raises(InputError, match="samples"):
        sample_seeds(1, 0)


def test_sequential_is_deterministic_and_conserves(sequential: EnsembleResult) -> None:
    again = run_ensemble(SMALL, n_samples=3, seed=42, backend="sequential", snapshot_at=SNAPS)
    _assert_same(sequential, again)
    assert sequential.conservation_errors() == []
    c = sequential.counters()
    assert (c["injected"] == SMALL.particles).all()
    assert (c["on_lattice"] == c["injected"] - c["removed"]).all()
    assert c["completed"].all()
    # samples differ from one another (independent seeds)
    assert not np.array_equal(sequential.samples[0].cells, sequential.samples[1].cells)
    # sample k equals a lone run with its seed
    lone = run_sample(SMALL, index=1, seed=sequential.samples[1].seed, snapshot_at=SNAPS)
    np.testing.assert_array_equal(lone.cells, sequential.samples[1].cells)


def test_loky_processes_match_sequential(sequential: EnsembleResult) -> None:
    par = run_ensemble(SMALL, n_samples=3, seed=42, backend="loky", n_jobs=2, snapshot_at=SNAPS)
    _assert_same(sequential, par)


def test_dask_local_cluster_matches_sequential(sequential: EnsembleResult) -> None:
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        with distributed.Client(cluster) as client:
            res = run_ensemble(SMALL, n_samples=3, seed=42, backend="dask", client=client, snapshot_at=SNAPS)
    _assert_same(sequential, res)


def test_dask_without_client_is_a_clear_error() -> None:
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError, match="Client"):
        run_ensemble(SMALL, n_samples=1, seed=1, backend="dask")


def test_profiles_table_and_time_series(sequential: EnsembleResult) -> None:
    tab = sequential.profiles()
    assert list(tab.columns) == ["sample", "time", "side", "h", "x"]
    assert tab.attrs["units"] == {"h": "lattice", "x": "lattice", "time": "steps"}
    # 3 samples x (2 snapshots + final) x 2 sides
    assert tab.groupby(["sample", "time", "side"]).ngroups == 3 * 3 * 2
    for s in sequential.samples:
        times = sorted(tab.loc[tab["sample"] == str(s.index), "time"].unique())
        assert times == sorted([float(sn.step) for sn in s.snapshots] + [float(s.step)])
        assert tab.attrs["n_injected"][f"{s.index}/{s.snapshots[0].step}"] == SNAPS[0]
    final = sequential.final_profiles()
    assert final.groupby(["sample", "time", "side"]).ngroups == 3 * 2
    # the profile is the outermost heap particle per row, checked against the lattice directly
    s0 = sequential.samples[0]
    heap = ((s0.cells & 64) != 0) & ((s0.flags & 1) != 0)
    right = final[(final["sample"] == "0") & (final["side"] == "right")]
    j = np.rint((right["h"].to_numpy() - np.sqrt(3) / 2) / (np.sqrt(3) / 2)).astype(int)
    for jj, x in zip(j, right["x"]):
        i_max = np.flatnonzero(heap[jj]).max()
        assert x == pytest.approx(i_max + 0.5 * (jj % 2) - (12 + 0.5 * (23 % 2)))
    k = sequential.kinks(bin_width=3.0)
    assert {"h", "rho", "rho0", "rho_net"} <= set(k.columns)
    assert (k["rho"].dropna() >= 0).all() and (k["rho0"] >= 0).all()


def test_bad_options() -> None:
    with pytest.raises(InputError, match="backend"):
        run_ensemble(SMALL, n_samples=1, seed=1, backend="mpi")
    with pytest.raises(InputError, match="kernel"):
        run_ensemble(SMALL, n_samples=1, seed=1, kernel="gpu")


def test_dry_repose_angle_is_60_degrees_from_the_fitter() -> None:
    """docs/model.md: the repose angle is lattice-locked at 60 deg (gamma = sqrt 3).

    The free dry fit (eq. 3, gamma free) of 4 heaps of 20 000 particles gives 59.6-59.8 deg
    (seeds 1-3); smaller heaps give less (58.5-59 deg at 4 000 particles: the log tail and the
    rounded apex weigh more), so this size is the smallest that meets 0.5 deg.
    """
    from pileimg.fit import fit_profiles
    from pileimg.runs.simulation import profile_table

    params = SimParams(L=256, particles=20_000, inject_every=8)
    ens = run_ensemble(params, n_samples=4, seed=1, backend="sequential")
    assert ens.conservation_errors() == []
    final = profile_table(ens.final_profiles())
    fit = fit_profiles(final, model="dry", units="lattice")
    assert abs(fit.params["theta_deg"].value - 60.0) < 0.5
    # with gamma fixed at sqrt 3 the tail length is positive and of grain size (paper: l_e = 3)
    fixed = fit_profiles(final, model="dry", units="lattice", gamma=float(np.sqrt(3.0)))
    assert 1.0 < fixed.params["l_e"].value < 4.0


def test_progress_callback_sequential() -> None:
    seen: list[tuple[int, int]] = []
    run_ensemble(SMALL, n_samples=2, seed=3, backend="sequential", on_progress=lambda k, st: seen.append((k, st.counter("injected"))))
    for k in (0, 1):
        counts = [n for i, n in seen if i == k]
        assert counts and counts == sorted(counts) and counts[-1] == SMALL.particles


def test_run_ensemble_docstring_example() -> None:
    import doctest

    import sim.ensembles

    res = doctest.testmod(sim.ensembles, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert res.attempted >= 5 and res.failed == 0
