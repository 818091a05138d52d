"""Presets of the paper's figures: their definitions, small versions on both kernels, unknown names."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sim.engine import simulate
from sim.errors import InputError
from sim.params import SimParams
from sim.presets import PRESET_NAMES, PRESETS, get_preset


def test_names_and_the_papers_fixed_numbers() -> None:
    assert PRESET_NAMES == ("fig3", "fig4-eta0.002", "fig4-eta0.005")
    fig3 = get_preset("fig3").params
    assert (fig3.L, fig3.particles, fig3.inject_every, fig3.eta) == (512, 80_000, 8, 0.0)
    assert fig3 == SimParams(L=512, particles=80_000, inject_every=8)  # everything else at its default
    for eta in (0.002, 0.005):
        p = get_preset(f"fig4-eta{eta}").params
        assert (p.L, p.inject_every, p.eta) == (512, 8, eta)
    wet = [get_preset(n).params for n in ("fig4-eta0.002", "fig4-eta0.005")]
    # one heap size, rule and constant for both eta (the paper's Fig. 4 shows both in one figure)
    assert {(p.particles, p.wet_blocking, p.wet_kappa) for p in wet} == {(wet[0].particles, wet[0].wet_blocking, wet[0].wet_kappa)}
    assert all(PRESETS[n].samples == 16 for n in PRESET_NAMES)


def test_definition_is_json_ready_and_round_trips() -> None:
    for name in PRESET_NAMES:
        doc = json.loads(json.dumps(get_preset(name).to_dict()))
        assert doc["name"] == name and SimParams.from_dict(doc["params"]) == get_preset(name).params


def test_unknown_name_lists_the_known_ones() -> None:
    with pytest.raises(InputError, match="fig3, fig4-eta0.002, fig4-eta0.005"):
        get_preset("fig5")


@pytest.mark.parametrize("name", PRESET_NAMES)
def test_small_version_is_bit_identical_on_both_kernels(name: str) -> None:
    small = get_preset(name).scaled(L=32, particles=150)
    assert small.eta == get_preset(name).params.eta and small.wet_blocking == get_preset(name).params.wet_blocking
    fast = simulate(small, seed=3, kernel="fast")
    dense = simulate(small, seed=3, kernel="dense")
    assert fast.completed and fast.state.counter("injected") == 150
    assert fast.state.step == dense.state.step
    np.testing.assert_array_equal(fast.state.cells, dense.state.cells)
    np.testing.assert_array_equal(fast.state.flags, dense.state.flags)
    np.testing.assert_array_equal(fast.state.counters, dense.state.counters)
