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
