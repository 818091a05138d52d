"""Strict TOML loading into frozen dataclasses."""

from __future__ import annotations

from dataclasses import FrozenInstanceError, dataclass

import pytest

from pileimg.config import from_mapping, read_toml
from pileimg.errors import ConfigError


@dataclass(frozen=True)
class Demo:
    px_per_cm: float
    name: str = "x"
    roi: tuple[int, ...] | None = None
    flag: bool = False


def test_builds_frozen_dataclass_with_coercion():
    cfg = from_mapping(Demo, {"px_per_cm": 40, "roi": [1, 2, 3, 4]}, where="[scene]")
    assert cfg == Demo(px_per_cm=40.0, roi=(1, 2, 3, 4))
    with pytest.raises(FrozenInstanceError):
        cfg.px_per_cm = 3.0  # type: ignore[misc]


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"\[scene\]: unknown key 'px_per_inch'"):
        from_mapping(Demo, {"px_per_cm": 40.0, "px_per_inch": 3}, where="[scene]")


def test_missing_required_key_is_named():
    with pytest.raises(ConfigError, match="missing required key 'px_per_cm'"):
        from_mapping(Demo, {}, where="[scene]")


@pytest.mark.parametrize("values", [{"px_per_cm": "forty"}, {"px_per_cm": 1.0, "flag": 1}, {"px_per_cm": True}])
def test_wrong_types_are_refused(values):
    with pytest.raises(ConfigError, match="expected"):
        from_mapping(Demo, values, where="[scene]")


def test_read_toml_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[scene\npx = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_toml(bad)
    with pytest.raises(ConfigError, match="no such file"):
        read_toml(tmp_path / "none.toml")
