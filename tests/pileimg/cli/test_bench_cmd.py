"""``pileimg bench``: the benchmark scripts' tables as CSV and plots."""

from __future__ import annotations

import json

import pytest

from pileimg.runs.bench import BENCHMARKS, benchmarks_dir, load_benchmark
from pileimg.cli import main
from pileimg.io.tables import read_table


def test_every_benchmark_script_has_a_quick_run():
    for name in BENCHMARKS:
        assert callable(load_benchmark(name).run)
    assert benchmarks_dir().is_dir()


def test_bench_fit_writes_tables_plots_and_run_json(tmp_path, capsys):
    out = tmp_path / "bench"
    assert main(["bench", "--out", str(out), "--only", "fit", "-q"]) == 0
    table, _ = read_table(out / "bench_fit_work_precision.csv")
    assert {"method", "time_s", "rms_rel_err_l_e"} <= set(table.columns)
    methods = set(table["method"])
    assert {"pileimg linear (default)", "scipy curve_fit"} <= methods
    assert (table["time_s"] > 0).all()
    assert (out / "bench_fit_work_precision.png").read_bytes()[:4] == b"\x89PNG"
    record = json.loads((out / "run.json").read_text())
    assert record["command"] == "bench" and record["stages_run"][0]["stage"] == "fit"


def test_unknown_benchmark_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["bench", "--out", str(tmp_path), "--only", "gpu"])
    assert "invalid choice" in capsys.readouterr().err


def test_interval_benchmark_gives_cost_and_coverage_of_each_method():
    res = load_benchmark("intervals").run(n=1)  # one scene of the calibration study's draw
    table = res["intervals"]
    assert list(dict.fromkeys(table["method"])) == ["covariance", "bootstrap", "budget"]
    assert {"coverage", "coverage_lo", "coverage_hi", "time_s", "cost_vs_covariance"} <= set(table.columns)
    assert ((table["coverage_lo"] <= table["coverage"]) & (table["coverage"] <= table["coverage_hi"])).all()
    assert (table["time_s"] > 0).all()
    assert (table.loc[table["method"] == "covariance", "cost_vs_covariance"] == 1.0).all()
    assert table.attrs["error_column"] in table.columns
