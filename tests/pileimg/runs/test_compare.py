"""``pileimg compare`` as a run: two run directories in, the comparison's directory out."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pileimg.cli import main
from pileimg.compare import compare_tables
from pileimg.errors import InputError
from pileimg.io.rundir import load_run_dir
from pileimg.io.tables import read_table, write_profiles
from pileimg.profiles import ProfileTable
from pileimg.provenance import RunRecord
from pileimg.runs.compare import ETA_KEY, GRAIN_SIZE_KEY, compare_run_dirs, find_parameter
from tests.pileimg.test_compare import EXP, SIM, _profiles

#: The layouts of run.json the two commands write (what compare reads from them).
EXP_PARAMS = {"model": "auto", "scene": {"px_per_cm": 40.0, "grain_size_cm": 0.2}}
SIM_PARAMS = {"L": 512, "particles": 40000, "eta": 0.002}


def _run_dir(path, table, command, params, *, aligned=None):
    path.mkdir()
    write_profiles(table, path / "profiles.csv")
    if aligned is not None:
        write_profiles(aligned, path / "profiles_aligned.csv")
    RunRecord(command, parameters=params).write(path)
    return path


def test_find_parameter_reads_one_explicit_key():
    run = {"parameters": {"scene": {"grain_size_cm": 0.2}, "eta": 0.0}}
    assert find_parameter(run, GRAIN_SIZE_KEY, source="e/run.json") == 0.2
    assert find_parameter(run, ETA_KEY, source="s/run.json") == 0.0
    # a key of that name elsewhere is not the grain size: no search through the document
    elsewhere = {"parameters": {"grain_size_cm": 0.2, "scene": {"material": {"grain_size_cm": 0.3}}}}
    assert find_parameter(elsewhere, GRAIN_SIZE_KEY, source="e/run.json", required=False) is None
    with pytest.raises(InputError, match=r"^e/run.json: no parameters.scene.grain_size_cm$"):
        find_parameter(elsewhere, GRAIN_SIZE_KEY, source="e/run.json")
    with pytest.raises(InputError, match=r"s/run.json: parameters.eta = 'wet' is not a finite number"):
        find_parameter({"parameters": {"eta": "wet"}}, ETA_KEY, source="s/run.json")
    with pytest.raises(InputError, match="not a finite number"):
        find_parameter({"parameters": {"eta": True}}, ETA_KEY, source="s/run.json")


def test_compare_fits_profiles_csv_not_the_aligned_table(tmp_path):
    table = _profiles(EXP, 8.0, units="cm")
    # an aligned table that is plainly not the extracted one: compare must not read it
    wrong = ProfileTable(table.data.assign(x=table.data["x"] * 1.5), table.meta)
    exp = _run_dir(tmp_path / "exp", table, "analyze", EXP_PARAMS, aligned=wrong)
    sim = _run_dir(tmp_path / "sim", _profiles(SIM, 150.0, units="lattice"), "simulate", SIM_PARAMS)
    out = compare_run_dirs(exp, sim, out_dir=tmp_path / "cmp", model="dry", bootstrap=0)
    got, _ = read_table(out / "compare.csv")
    want = compare_tables(table, _profiles(SIM, 150.0, units="lattice"), exp_grain_size=0.2, sim_eta=0.002,
                          models=("dry",), bootstrap=0).table
    np.testing.assert_allclose(got["experiment"].to_numpy(float), want["experiment"].to_numpy(float), rtol=1e-12)
    assert got.set_index("quantity").loc["gamma", "experiment"] == pytest.approx(0.98, rel=1e-6)
    run = json.loads((out / "run.json").read_text())
    assert run["parameters"]["exp_grain_size_cm"] == 0.2 and run["parameters"]["models"] == ["dry"]
    ran = {s["stage"]: s["why"] for s in run["stages_run"]}
    skipped = {s["stage"]: s["why"] for s in run["stages_skipped"]}
    assert "profiles.csv" in ran["fit"] and "outliers:simulation" in skipped
    assert "outliers:experiment" in ran or "outliers:experiment" in skipped


def test_compare_reads_eta_of_a_simulation_and_needs_it(tmp_path):
    exp = _run_dir(tmp_path / "exp", _profiles(EXP, 8.0, units="cm"), "analyze", EXP_PARAMS)
    sim = _run_dir(tmp_path / "sim", _profiles(SIM, 150.0, units="lattice"), "simulate", SIM_PARAMS)
    out = compare_run_dirs(exp, sim, out_dir=tmp_path / "cmp", model="wet", bootstrap=0)
    t, _ = read_table(out / "compare.csv")
    c_prime = t.set_index("quantity").loc["c_prime", "simulation"]
    assert c_prime == pytest.approx(2 * 2e-4 / (math.sqrt(3) * 0.002), rel=1e-5)
    no_eta = _run_dir(tmp_path / "sim2", _profiles(SIM, 150.0, units="lattice"), "simulate", {"L": 512})
    with pytest.raises(InputError, match=r"sim2/run.json: no parameters.eta"):
        compare_run_dirs(exp, no_eta, out_dir=tmp_path / "cmp2", model="wet", bootstrap=0)
    # an experiment compared as the simulation has no eta: no c' for it, no error
    as_sim = _run_dir(tmp_path / "exp2", _profiles(SIM, 150.0, units="lattice"), "analyze", EXP_PARAMS)
    out3 = compare_run_dirs(exp, as_sim, out_dir=tmp_path / "cmp3", model="wet", bootstrap=0)
    t3, _ = read_table(out3 / "compare.csv")
    assert "c_prime" not in set(t3["quantity"]) and "c_times_l" in set(t3["quantity"])


def test_compare_command(tmp_path, capsys):
    exp = _run_dir(tmp_path / "exp", _profiles(EXP, 8.0, units="cm"), "analyze", EXP_PARAMS)
    sim = _run_dir(tmp_path / "sim", _profiles(SIM, 150.0, units="lattice"), "simulate", SIM_PARAMS)
    out = tmp_path / "cmp"
    assert main(["compare", str(exp), str(sim), "--out", str(out), "-q"]) == 0
    loaded = load_run_dir(out)
    assert loaded.kind == "comparison"
    assert {"fit_experiment_dry", "fit_simulation_wet"} <= set(loaded.fits)
    assert main(["report", str(out), "--out", str(tmp_path / "r.html"), "-q"]) == 0
    assert "Experiment against simulation" in (tmp_path / "r.html").read_text()


def test_compare_without_grain_size_is_one_line_error(tmp_path, capsys):
    exp = _run_dir(tmp_path / "exp", _profiles(EXP, 8.0, units="cm"), "analyze", {"scene": {"px_per_cm": 40.0}})
    sim = _run_dir(tmp_path / "sim", _profiles(SIM, 150.0, units="lattice"), "simulate", {"eta": 0.0})
    assert main(["compare", str(exp), str(sim), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert "grain size is unknown" in err and "parameters.scene.grain_size_cm" in err and "run.json" in err
    assert err.count("\n") == 1
