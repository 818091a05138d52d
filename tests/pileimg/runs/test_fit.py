"""``pileimg fit``'s run layer: typed options, the document, the same numbers as the command line."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pileimg.errors import InputError
from pileimg.io.tables import write_profiles
from pileimg.models import DryTail
from pileimg.profiles import ProfileTable, make_profile_table
from pileimg.runs.fit import FitOptions, FitRun, run_fit


@pytest.fixture
def dry_csv(tmp_path):
    rng = np.random.default_rng(3)
    parts = []
    for t, h_m in ((0.0, 4.0), (1.0, 4.2)):
        model = DryTail(0.98, 0.15, h_m)
        h = np.geomspace(0.05, h_m, 150)
        x = model.x_of_h(h) + rng.normal(0, 0.002, h.size)
        parts.append(make_profile_table(h, x, side="right", sample="a", time=t, units="cm").data)
    table = ProfileTable(pd.concat(parts, ignore_index=True), {"units": {"h": "cm", "x": "cm", "time": "s"}})
    return write_profiles(table, tmp_path / "p.csv")


@pytest.mark.parametrize("kw, word", [
    ({"model": "moist"}, "model"), ({"method": "lsq"}, "method"), ({"by": "frame"}, "by"),
    ({"bootstrap": -1}, "bootstrap"), ({"seed": -3}, "seed"), ({"grain_size": 0.0}, "grain_size"),
    ({"gamma": -1.0}, "gamma"), ({"hmin": float("nan")}, "hmin"),
    ({"model": "auto", "method": "odr"}, "model 'auto'"), ({"model": "auto", "bootstrap": 10}, "model 'auto'"),
])
def test_options_are_checked_when_made_and_name_the_parameter(kw, word):
    with pytest.raises(InputError, match=word) as exc:
        FitOptions(**kw)
    assert "--" not in str(exc.value)  # the library names parameters, not command-line flags


def test_run_fit_writes_the_document_it_returns(dry_csv, tmp_path):
    out = tmp_path / "fit.json"
    run = run_fit(dry_csv, FitOptions(model="dry", grain_size=0.05), json_out=out)
    assert isinstance(run, FitRun)
    doc = json.loads(out.read_text())
    assert doc == json.loads(json.dumps(run.summary()))
    assert doc["params"]["gamma"]["value"] == pytest.approx(0.98, abs=0.01)
    prov = doc["provenance"]
    assert prov["command"] == "fit" and prov["parameters"]["model"] == "dry"
    assert [s["stage"] for s in prov["stages_run"]] == ["read", "fit"]
    assert "gamma" in run.report()


def test_run_fit_by_side_and_auto(dry_csv):
    by = run_fit(dry_csv, FitOptions(by="time"))
    assert set(by.summary()["fits"]) == {"0", "1"} and "== time = 0" in by.report()
    auto = run_fit(dry_csv, FitOptions(model="auto", grain_size=0.05))
    assert auto.summary()["selection"]["chosen"] in ("dry", "wet")


def test_the_command_line_gives_the_same_numbers(dry_csv, tmp_path):
    from pileimg.cli import main

    assert main(["fit", str(dry_csv), "--model", "wet", "--grain-size", "0.05", "--json", str(tmp_path / "c.json"),
                 "-q"]) == 0
    cli = json.loads((tmp_path / "c.json").read_text())
    lib = run_fit(dry_csv, FitOptions(model="wet", grain_size=0.05)).summary()
    assert cli["params"] == json.loads(json.dumps(lib["params"]))
