"""The collision tables compiled to arrays: conservation, probabilities, the rules of docs/model.md rule 5."""

from __future__ import annotations

import numpy as np
import pytest

from sim.lattice import popcount7
from sim.rules import COLLISION_TABLES, MAX_OUTCOMES, compile_table

PS = (0.0, 0.2, 0.5, 0.9, 1.0)


def _bits(*dirs: int, rest: bool = False) -> int:
    return sum(1 << k for k in dirs) | (64 if rest else 0)


def _outcome_probabilities(t, cell: int) -> dict[tuple[int, int], float]:
    """Probabilities of (out_cell, out_extra) measured by sweeping u over a fine grid."""
    u = (np.arange(200_000) + 0.5) / 200_000
    j = (u[:, None] >= t.cum[cell][None, :]).sum(axis=1)
    out: dict[tuple[int, int], float] = {}
    for jj, count in zip(*np.unique(j, return_counts=True)):
        key = (int(t.out_cell[cell, jj]), int(t.out_extra[cell, jj]))
        out[key] = out.get(key, 0.0) + count / u.size
    return out


@pytest.mark.parametrize("name", sorted(COLLISION_TABLES))
@pytest.mark.parametrize("p", PS)
def test_every_outcome_conserves_particles_and_probabilities_sum_to_one(name, p):
    t = compile_table(name, p)
    for cell in range(128):
        n = int(t.n_out[cell])
        assert 1 <= n <= MAX_OUTCOMES
        for j in range(n):
            assert popcount7[t.out_cell[cell, j]] + t.out_extra[cell, j] == popcount7[cell]
        assert t.cum[cell, n - 1] == np.inf
        probs = np.diff(np.concatenate([[0.0], t.cum[cell, : n - 1], [1.0]]))
        assert np.all(probs >= -1e-12) and abs(probs.sum() - 1.0) < 1e-12
        if cell & 63 == 0:  # no moving particle: nothing may happen (the fast kernel relies on it)
            assert n == 1 and t.out_cell[cell, 0] == cell


@pytest.mark.parametrize("p", (0.2, 0.7))
def test_head_on_pair_stops_with_p_else_rotates(p):
    t = compile_table("reconstructed", p)
    got = _outcome_probabilities(t, _bits(1, 4))
    want = {(_bits(rest=True), 1): p, (_bits(2, 5), 0): (1 - p) / 2, (_bits(0, 3), 0): (1 - p) / 2}
    assert got.keys() == want.keys()
    for key, prob in want.items():
        assert abs(got[key] - prob) < 1e-4


@pytest.mark.parametrize("p", (0.2, 0.7))
def test_triple_rotates_with_one_minus_p(p):
    t = compile_table("reconstructed", p)
    got = _outcome_probabilities(t, _bits(0, 2, 4))
    assert abs(got[(_bits(1, 3, 5), 0)] - (1 - p)) < 1e-4
    assert abs(got[(_bits(0, 2, 4), 0)] - p) < 1e-4


@pytest.mark.parametrize("k", range(6))
def test_mover_and_rest_stop_with_p(k):
    p = 0.3
    t = compile_table("reconstructed", p)
    got = _outcome_probabilities(t, _bits(k, rest=True))
    assert abs(got[(_bits(rest=True), 1)] - p) < 1e-4
    assert abs(got[(_bits(k, rest=True), 0)] - (1 - p)) < 1e-4
    # the variant without this rule lets the mover pass
    assert compile_table("no-rest-stop", p).n_out[_bits(k, rest=True)] == 1


def test_other_configurations_pass_unchanged():
    t = compile_table("reconstructed", 0.5)
    listed = {_bits(0, 3), _bits(1, 4), _bits(2, 5), _bits(0, 2, 4), _bits(1, 3, 5)}
    listed |= {_bits(k, rest=True) for k in range(6)}
    for cell in range(128):
        if cell not in listed:
            assert t.n_out[cell] == 1 and t.out_cell[cell, 0] == cell and t.out_extra[cell, 0] == 0
    assert np.all(compile_table("none", 0.5).n_out == 1)
