"""``pileimg fit``: the JSON contract and bad input (one line on stderr, exit 2, no traceback)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from pileimg import make_profile_table
from pileimg.cli import main
from pileimg.io import write_profiles
from pileimg.models import DryTail, WetTail
from pileimg.profiles import ProfileTable

SQRT3 = math.sqrt(3.0)


def _table(model, *, noise=0.0, seed=0, units="lattice"):
    rng = np.random.default_rng(seed)
    parts = []
    for side, shift in (("left", 0.0), ("right", 4.0)):
        h = np.geomspace(1.0, model.h_m, 120)
        x = model.x_of_h(h) + shift + rng.normal(0.0, noise, h.size) if noise else model.x_of_h(h) + shift
        parts.append(make_profile_table(h, x, side=side, sample="run1", time=100.0, units=units, time_unit="steps").data)
    return ProfileTable(pd.concat(parts, ignore_index=True), {"units": {"h": units, "x": units, "time": "steps"}})


@pytest.fixture
def dry_csv(tmp_path):
    return write_profiles(_table(DryTail(SQRT3, 3.0, 100.0), noise=0.1), tmp_path / "dry.csv")


def test_dry_contract(dry_csv, tmp_path, capsys):
    out = tmp_path / "fit.json"
    assert main(["fit", str(dry_csv), "--model", "dry", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["model"] == "dry" and doc["method"] == "linear"
    assert doc["n_points"] == 240 and doc["runtime_s"] > 0
    for name in ("gamma", "l_e", "theta_deg", "r"):
        p = doc["params"][name]
        assert set(p) == {"value", "stderr", "ci95"}
        assert p["ci95"][0] < p["value"] < p["ci95"][1]
    assert doc["params"]["gamma"]["ci95"][0] < SQRT3 < doc["params"]["gamma"]["ci95"][1]
    assert doc["units"]["l_e"] == "lattice"
    assert "c" not in doc["params"] and "c_prime" not in doc["params"]
    assert doc["provenance"]["command"] == "fit"
    assert "gamma" in capsys.readouterr().out


def test_wet_contract_with_eta_and_fixed_gamma(tmp_path):
    eta = 0.002
    c = SQRT3 * 1.0 * 0.39 * eta / 2
    src = write_profiles(_table(WetTail(SQRT3, 1 / 0.35, 150.0, c)), tmp_path / "wet.parquet")
    out = tmp_path / "wet.json"
    rc = main(["fit", str(src), "--model", "wet", "--gamma", repr(SQRT3), "--eta", str(eta), "--grain-size", "1",
               "--hmin", "2", "--json", str(out), "-q"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["params"]["gamma"]["stderr"] == 0.0 and doc["params"]["gamma"]["value"] == SQRT3
    assert doc["params"]["c_prime"]["value"] == pytest.approx(0.39, rel=1e-8)
    assert doc["params"]["r"]["value"] == pytest.approx(0.35, rel=1e-8)
    assert doc["params"]["c"]["value"] == pytest.approx(c, rel=1e-8)
    assert doc["n_points"] == int(2 * np.count_nonzero(np.geomspace(1.0, 150.0, 120) >= 2))


def test_by_side(dry_csv, tmp_path):
    out = tmp_path / "by.json"
    assert main(["fit", str(dry_csv), "--by", "side", "--json", str(out), "-q"]) == 0
    doc = json.loads(out.read_text())
    assert doc["by"] == "side" and set(doc["fits"]) == {"left", "right"}
    assert doc["fits"]["right"]["params"]["h_m"]["value"] > doc["fits"]["left"]["params"]["h_m"]["value"]


def test_bootstrap_and_other_methods(dry_csv, tmp_path):
    for extra in (["--bootstrap", "50", "--seed", "3"], ["--method", "odr"], ["--method", "nls"], ["--fit-h0"]):
        out = tmp_path / "m.json"
        assert main(["fit", str(dry_csv), "--json", str(out), "-q", *extra]) == 0
        doc = json.loads(out.read_text())
        assert math.isfinite(doc["params"]["l_e"]["stderr"])
    a = tmp_path / "a.json"
    b = tmp_path / "b.json"
    main(["fit", str(dry_csv), "--bootstrap", "30", "--seed", "9", "--json", str(a), "-q"])
    main(["fit", str(dry_csv), "--bootstrap", "30", "--seed", "9", "--json", str(b), "-q"])
    assert json.loads(a.read_text())["params"] == json.loads(b.read_text())["params"]


def test_stdout_without_json(dry_csv, capsys):
    assert main(["fit", str(dry_csv)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["model"] == "dry"


def _write_bad(tmp_path, kind):
    good = _table(DryTail(1.0, 1.0, 10.0)).data
    p = tmp_path / f"{kind}.csv"
    if kind == "few":
        good.iloc[:2].assign(side="left").to_csv(p, index=False)
    elif kind == "equal_h":
        good.assign(h=5.0).to_csv(p, index=False)
    elif kind == "h_le_0":
        good.assign(h=good["h"] - 1.0).to_csv(p, index=False)
    elif kind == "nan":
        d = good.copy()
        d.loc[5, "x"] = np.nan
        d.to_csv(p, index=False)
    elif kind == "inf":
        d = good.copy()
        d["h"] = d["h"].astype(object)
        d.loc[5, "h"] = "inf"
        d.to_csv(p, index=False)
    elif kind == "missing":
        good.drop(columns=["h"]).to_csv(p, index=False)
    elif kind == "not_a_table":
        p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00")
    elif kind == "parquet_junk":
        p = tmp_path / "junk.parquet"
        p.write_text("this is not parquet")
    elif kind == "no_file":
        p = tmp_path / "absent.csv"
    return p


BAD = {
    "few": "need at least",
    "equal_h": "all heights are equal",
    "h_le_0": "h must be > 0",
    "nan": "NaN or infinite",
    "inf": "NaN or infinite",
    "missing": "missing column",
    "not_a_table": "",
    "parquet_junk": "not a readable",
    "no_file": "no such file",
}


@pytest.mark.parametrize("kind", sorted(BAD))
def test_bad_input_one_line_exit_2(kind, tmp_path, capsys):
    path = _write_bad(tmp_path, kind)
    rc = main(["fit", str(path), "--json", str(tmp_path / "o.json")])
    err = capsys.readouterr().err
    assert rc == 2
    # warnings (a plain CSV has no metadata: "pileimg: ... units unknown") may precede the one error line
    lines = [ln for ln in err.strip().splitlines() if not (ln.startswith("pileimg: ") and "no pileimg metadata" in ln)]
    assert len(lines) == 1 and lines[0].startswith("pileimg fit: error: ")
    assert BAD[kind] in lines[0]
    assert "Traceback" not in err
    assert not (tmp_path / "o.json").exists()


def test_eta_with_dry_model_is_bad_input(dry_csv, capsys):
    assert main(["fit", str(dry_csv), "--eta", "0.01"]) == 2
    assert "wet model" in capsys.readouterr().err


def test_subprocess_exit_code_and_no_traceback(tmp_path):
    path = _write_bad(tmp_path, "h_le_0")
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from pileimg.cli import main; sys.exit(main(sys.argv[1:]))",
         "fit", str(path), "--model", "dry", "--json", str(tmp_path / "o.json")],
        capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    errors = [ln for ln in proc.stderr.splitlines() if "no pileimg metadata" not in ln]  # a plain CSV: a warning too
    assert len(errors) == 1 and "Traceback" not in proc.stderr
    assert proc.stdout == ""


@pytest.mark.parametrize(("model", "chosen"), [(DryTail(SQRT3, 3.0, 100.0), "dry"), (WetTail(SQRT3, 3.0, 100.0, 2e-3), "wet")])
def test_model_auto_writes_selection_and_total_budget(model, chosen, tmp_path, capsys):
    src = write_profiles(_table(model, noise=0.1, seed=5), tmp_path / "p.csv")
    out = tmp_path / "fit.json"
    assert main(["fit", str(src), "--model", "auto", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["selection"]["chosen"] == chosen and doc["model"] == chosen
    le = doc["params"]["l_e"]
    assert le["stderr"] == pytest.approx(le["budget"]["total_stderr"])
    assert le["stderr"] >= le["budget"]["covariance_stderr"]
    assert "[[Error budget]]" in capsys.readouterr().out


def test_model_auto_refuses_options_it_cannot_budget(dry_csv, capsys):
    assert main(["fit", str(dry_csv), "--model", "auto", "--method", "odr"]) == 2
    assert "model 'auto' works with the linear method" in capsys.readouterr().err
