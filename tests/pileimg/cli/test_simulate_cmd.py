"""``pileimg simulate``: output files, run.json, errors as one line + exit 2, kill and --resume."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pileimg.cli import main
from pileimg.io.outdir import stage_dir
from pileimg.io.tables import read_profiles, read_table
from sim.ensembles import run_ensemble
from sim.lattice import SimState
from sim.params import SimParams
from tests.pileimg.cli.layout import assert_plain_csvs_with_sidecars

ARGS = ["--size", "32", "--particles", "200", "--inject-every", "4", "--eta", "0.1", "--samples", "2", "--seed", "5"]
PARAMS = SimParams(L=32, particles=200, inject_every=4, eta=0.1)


def test_help_has_examples(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "examples:" in out and "--checkpoint-every" in out and "--resume" in out


def test_outputs_and_run_json(tmp_path: Path) -> None:
    out = tmp_path / "run"
    rc = main(["simulate", *ARGS, "--jobs", "1", "--snapshots", "50,100", "--out", str(out), "-q"])
    assert rc == 0
    for name in ("profiles.csv", "profiles.parquet", "kinks.csv", "counters.csv", "run.json", "lattice_0.npz", "lattice_1.npz"):
        assert (out / name).is_file(), name
    ref = run_ensemble(PARAMS, n_samples=2, seed=5, backend="sequential", snapshot_at=(50, 100))
    for s in ref.samples:
        st = SimState.from_npz(out / f"lattice_{s.index}.npz")
        np.testing.assert_array_equal(st.cells, s.cells)
        np.testing.assert_array_equal(st.flags, s.flags)
        assert st.counters_dict() == s.counters
        assert st.n_particles() == s.counters["injected"] - s.counters["removed"]
        with np.load(out / f"lattice_{s.index}.npz") as z:
            assert int(z["seed"]) == s.seed
            assert list(z["snap_n"]) == [50, 100]
            assert json.loads(str(z["params_json"]))["eta"] == 0.1
    csv, pq = read_profiles(out / "profiles.csv"), read_profiles(out / "profiles.parquet")
    assert csv.units["h"] == "lattice" and pq.units["time"] == "steps"
    assert csv.n_profiles == 2 * 3 * 2  # samples x (2 snapshots + final) x sides
    np.testing.assert_allclose(csv.data["x"].to_numpy(), ref.profiles()["x"].to_numpy())
    assert pq.data.equals(csv.data)
    kinks, _ = read_table(out / "kinks.csv")
    assert {"h", "rho", "rho0"} <= set(kinks.columns)
    assert_plain_csvs_with_sidecars(out, expected={"profiles.meta.json", "kinks.meta.json"})
    rec = json.loads((out / "run.json").read_text())
    assert rec["command"] == "simulate" and rec["seed"] == 5
    assert rec["parameters"]["L"] == 32 and rec["parameters"]["eta"] == 0.1 and rec["parameters"]["samples"] == 2
    assert rec["numba_version"] == rec["versions"]["numba"]
    assert rec["git_sha"] and rec["version"]
    total = rec["counters"]["total"]
    assert total["injected"] == 400
    for key in ("injection_waits", "removed", "hops", "steps"):
        assert total[key] == sum(s.counters[key] for s in ref.samples)
    assert {"simulate", "measure", "write"} <= set(rec["timings_s"])
    assert rec["sample_seeds"] == [str(s.seed) for s in ref.samples]


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--p", "1.5"], "p must be in"),
        (["--size", "8"], "L must be"),
        (["--snapshots", "0"], "particle counts of the snapshots"),
        (["--samples", "0"], "--samples"),
        (["--particles", "100000"], "do not fit"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str) -> None:
    try:
        rc = main(["simulate", *ARGS, "--jobs", "1", *extra, "--out", str(tmp_path / "x")])
    except SystemExit as exc:  # a bad option value stops in argparse (its type), with the same one line
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2
    assert message in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_killed_run_resumes_bit_identically(tmp_path: Path) -> None:
    """A subprocess is SIGKILLed after its first checkpoint; --resume then finishes the same heap."""
    args = ["--size", "40", "--particles", "400", "--inject-every", "4", "--eta", "0.05", "--seed", "9", "--kernel", "dense",
            "--jobs", "1", "--snapshots", "100,300", "--checkpoint-every", "300", "-q"]
    out = tmp_path / "killed"
    ckpt = stage_dir(out) / "checkpoints" / "checkpoint_0.npz"  # staged until the run succeeds
    cmd = [sys.executable, "-c", "import sys; from pileimg.cli import main; sys.exit(main(sys.argv[1:]))", "simulate", *args, "--out", str(out)]
    env = {**os.environ, "PYTHONWARNINGS": "error"}
    log = tmp_path / "stderr.txt"
    with open(log, "wb") as err, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err, env=env) as proc:
        try:
            deadline = time.monotonic() + 120
            while not ckpt.exists():
                assert proc.poll() is None, log.read_text()
                assert time.monotonic() < deadline, "no checkpoint within 120 s"
                time.sleep(0.02)
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "run.json").exists()  # killed before the end
    from sim.checkpoint import load_checkpoint

    killed_at = load_checkpoint(ckpt).state.step
    assert main(["simulate", *args, "--out", str(out)]) == 2  # neither --resume nor --fresh: refused, kept
    assert ckpt.is_file()
    rc = main(["simulate", *args, "--out", str(out), "--resume"])
    assert rc == 0
    rec = json.loads((out / "run.json").read_text())
    assert rec["resumed_from_step"] == [killed_at]  # the last checkpoint the killed process wrote
    assert 0 < killed_at < rec["counters"]["total"]["steps"]  # killed mid-run
    assert rec["completed"] == [True]
    # an uninterrupted run (fast kernel, no checkpoints) gives the same heap and profiles
    fresh = tmp_path / "fresh"
    assert main(["simulate", *[a if a != "dense" else "fast" for a in args if a not in ("--checkpoint-every", "300")], "--out", str(fresh)]) == 0
    a, b = SimState.from_npz(out / "lattice_0.npz"), SimState.from_npz(fresh / "lattice_0.npz")
    np.testing.assert_array_equal(a.cells, b.cells)
    np.testing.assert_array_equal(a.flags, b.flags)
    assert a.counters_dict() == b.counters_dict()
    assert read_profiles(out / "profiles.csv").data.equals(read_profiles(fresh / "profiles.csv").data)


def test_progress_bar_when_wanted(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    import pileimg.cli._progress as progress

    monkeypatch.setattr(progress, "show_progress", lambda args: True)
    assert main(["simulate", *ARGS, "--jobs", "1", "--out", str(tmp_path / "bar")]) == 0
    err = capsys.readouterr().err
    assert "simulate" in err and "particle" in err  # the tqdm bar, on stderr


def test_resume_with_other_parameters_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ck"
    base = ["simulate", *ARGS, "--jobs", "1", "--checkpoint-every", "200", "--out", str(out), "-q"]
    assert main(base) == 0
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["checkpoint_0.npz", "checkpoint_1.npz"]
    capsys.readouterr()
    rc = main([*base, "--resume", "--p", "0.7"])
    err = capsys.readouterr().err
    assert rc == 2 and "checkpoint was written with p = 0.5" in err and len(err.strip().splitlines()) == 1
    # resuming a finished run with the same parameters reproduces it
    before = (out / "lattice_1.npz").read_bytes()
    assert main([*base, "--resume"]) == 0
    a, b = SimState.from_npz(out / "lattice_1.npz"), SimState.from_arrays(dict(np.load(io.BytesIO(before))))
    np.testing.assert_array_equal(a.cells, b.cells)
    assert json.loads((out / "run.json").read_text())["resumed_from_step"][1] == a.step


def test_wet_event_rule_options_reach_the_simulator(tmp_path: Path) -> None:
    out = tmp_path / "hop"
    argv = ["--size", "32", "--particles", "200", "--inject-every", "4", "--eta", "0.05", "--samples", "1",
            "--seed", "5", "--wet-blocking", "hop", "--wet-kappa", "2.5"]
    assert main(["simulate", *argv, "--jobs", "1", "--out", str(out), "-q"]) == 0
    params = json.loads((out / "run.json").read_text())["parameters"]
    flat = json.dumps(params)
    assert '"wet_blocking": "hop"' in flat and '"wet_kappa": 2.5' in flat
    ref = run_ensemble(SimParams(L=32, particles=200, inject_every=4, eta=0.05, wet_blocking="hop", wet_kappa=2.5),
                       n_samples=1, seed=5, backend="sequential")
    np.testing.assert_array_equal(SimState.from_npz(out / "lattice_0.npz").cells, ref.samples[0].cells)


@pytest.mark.parametrize("bad", [["--wet-kappa", "-1"], ["--source-drop", "3"]])
def test_bad_wet_event_options_are_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                    bad: list[str]) -> None:
    rc = main(["simulate", *ARGS, *bad, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err


def test_preset_sets_the_model_and_run_json_records_it(tmp_path: Path) -> None:
    from sim.presets import get_preset

    out = tmp_path / "fig4"
    assert main(["simulate", "--preset", "fig4-eta0.005", "--samples", "1", "--seed", "3", "--jobs", "1", "--out", str(out), "-q"]) == 0
    rec = json.loads((out / "run.json").read_text())
    preset = get_preset("fig4-eta0.005")
    assert rec["parameters"]["preset"] == "fig4-eta0.005" and rec["parameters"]["samples"] == 1 and rec["seed"] == 3
    assert rec["parameters"]["preset_definition"] == json.loads(json.dumps(preset.to_dict()))
    assert SimParams.from_dict({k: rec["parameters"][k] for k in preset.params.to_dict()}) == preset.params
    assert any("preset fig4-eta0.005" in s["why"] for s in rec["stages_run"])
    assert (out / "fit_wet.json").is_file()


def test_preset_defaults_to_the_papers_16_samples(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: dict = {}

    def fake(params: object, out: Path, **kw: object) -> None:
        seen.update(kw, params=params)

    monkeypatch.setattr("pileimg.runs.simulation.simulate_to_dir", fake)
    assert main(["simulate", "--preset", "fig3", "--jobs", "1", "--out", str(tmp_path / "a"), "-q"]) == 0
    assert seen["samples"] == 16 and seen["preset"] == "fig3" and seen["params"].particles == 80_000
    assert main(["simulate", *ARGS, "--jobs", "1", "--out", str(tmp_path / "b"), "-q"]) == 0
    assert seen["samples"] == 2 and seen["preset"] is None


@pytest.mark.parametrize("extra", [["--size", "64"], ["--eta", "0.01"], ["--no-supported-join"]])
def test_preset_with_a_model_option_is_one_line_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                        extra: list[str]) -> None:
    rc = main(["simulate", "--preset", "fig3", *extra, "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and extra[0] in err and "--preset fig3" in err, err
    assert not (tmp_path / "x").exists()
