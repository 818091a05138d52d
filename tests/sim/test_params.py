"""SimParams: defaults, validation messages that name the parameter, JSON round trip."""

from __future__ import annotations

import json

import pytest

from sim.errors import ConfigError, InputError
from sim.params import SimParams


def test_defaults_are_the_paper_configuration():
    p = SimParams()
    assert (p.L, p.particles, p.inject_every) == (512, 80_000, 8)
    assert p.g_up_value == p.g
    assert p.max_steps_value == 2 * 80_000 * 8 + 100 * 512


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"L": 15}, "L"),
        ({"L": 32.0}, "L"),
        ({"particles": 0}, "particles"),
        ({"L": 16, "particles": 16 * 16 // 2 + 1}, "particles"),
        ({"inject_every": 0}, "inject_every"),
        ({"p": -0.1}, "p"),
        ({"p": 1.5}, "p"),
        ({"p": float("nan")}, "p"),
        ({"g": 0.0}, "g"),
        ({"g": 1.01}, "g"),
        ({"eta": 2.0}, "eta"),
        ({"s": -1.0}, "s"),
        ({"g_up": 1.2}, "g_up"),
        ({"side_walls": "sticky"}, "side_walls"),
        ({"collision_table": "fig2"}, "collision_table"),
        ({"redistribution": "nearest"}, "redistribution"),
        ({"wet_blocking": "sticky"}, "wet_blocking"),
        ({"supported_rest_joins_heap": 1}, "supported_rest_joins_heap"),
        ({"max_hops": 0}, "max_hops"),
        ({"max_steps": 0}, "max_steps"),
    ],
)
def test_invalid_values_raise_input_error_naming_the_parameter(kwargs, name):
    base = {"L": 32, "particles": 10}
    base.update(kwargs)
    with pytest.raises(InputError) as info:
        SimParams(**base)
    message = str(info.value)
    assert message.startswith((name + " ", f"{name} must")) or f"{name} =" in message
    assert "\n" not in message


def test_boundary_values_are_accepted():
    SimParams(L=16, particles=128, p=0.0, g=1.0, eta=1.0, s=0.0, g_up=0.0)
    SimParams(L=16, particles=1, p=1.0, g=1e-9, eta=0.0, s=1.0, g_up=1.0, side_walls="open")


def test_g_up_none_follows_g_and_explicit_value_wins():
    assert SimParams(L=16, particles=1, g=0.3).g_up_value == 0.3
    assert SimParams(L=16, particles=1, g=0.3, g_up=0.0).g_up_value == 0.0


def test_json_round_trip():
    p = SimParams(L=40, particles=300, eta=0.004, g_up=0.25, side_walls="open", max_steps=1234)
    back = SimParams.from_dict(json.loads(json.dumps(p.to_dict())))
    assert back == p


def test_unknown_key_is_a_config_error_naming_it():
    with pytest.raises(ConfigError, match="gravity"):
        SimParams.from_dict({"L": 32, "particles": 10, "gravity": 0.5})


def test_source_drop_must_be_even_and_inside_the_upper_half():
    from sim.engine import prepare

    assert prepare(SimParams(L=32, particles=10, source_drop=4)).source == (31 - 4) * 32 + 16
    for bad in (3, -2, 16):
        with pytest.raises(InputError, match="source_drop"):
            SimParams(L=32, particles=10, source_drop=bad)
