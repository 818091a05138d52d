"""``pileimg profiles`` / ``pileimg analyze`` end to end on small synthetic inputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pileimg.cli import main
from pileimg.cli.profiles_cmd import parse_frames
from pileimg.errors import InputError
from pileimg.io.frames import write_frames
from pileimg.io.tables import read_profiles, read_table
from pileimg.synthetic import HeapScene, render_sequence
from tests.pileimg.cli.layout import assert_plain_csvs_with_sidecars

SCENE = """[scene]
px_per_cm = 40.0
heap_brightness = "brighter"
base_y_px = 300.0
sides = ["left", "right"]
notes = "cli test"
[material]
grain_size_cm = 0.2
"""


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    hs = HeapScene(width=480, height=340, h_m_cm=5.0, base_y_px=300.0, noise_sigma=2.0, blur_sigma_px=1.0)
    imgs = [img for img, _ in render_sequence(hs, [0.0, 1.5, 3.0, 4.5], seed=1)]
    write_frames(imgs, d / "seq", "f_{index:02d}.png")
    write_frames(imgs[:1], d, "single.png")
    (d / "scene.toml").write_text(SCENE)
    (d / "bad.toml").write_text(SCENE + "colour = 3\n")
    return d


def test_profiles_writes_the_contract_files(inputs, tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["profiles", str(inputs / "seq"), "--scene", str(inputs / "scene.toml"), "--out", str(out), "-q"])
    assert rc == 0
    assert "4 of 4 frame(s) analysed" in capsys.readouterr().out
    surf, _ = read_table(out / "surface.csv")
    assert list(surf.columns) == ["frame", "column", "y_px", "valid"] and len(surf) == 4 * 480
    prof = read_profiles(out / "profiles.csv")
    assert set(prof.data["side"]) == {"left", "right"} and prof.units["h"] == "cm"
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "profiles" and run["parameters"]["notes"] == "cli test"
    assert {s["stage"] for s in run["stages_skipped"]} >= {"deinterlace", "background", "tilt"}
    assert (out / "frame.png").is_file()


def test_analyze_adds_alignment_deviation_and_fit(inputs, tmp_path):
    out = tmp_path / "an"
    rc = main(["analyze", str(inputs / "seq"), "--scene", str(inputs / "scene.toml"), "--out", str(out),
               "--frames", "0:4:1", "--model", "dry", "-q"])
    assert rc == 0
    al, _ = read_table(out / "alignment.csv")
    assert {"frame", "shift_cm", "residual_rms_cm"} <= set(al.columns) and len(al) == 8
    right = al[al["side"] == "right"].sort_values("time")["shift_cm"].to_numpy() * 40.0
    np.testing.assert_allclose(right, [0.0, 1.5, 3.0, 4.5], atol=0.1)
    fit = json.loads((out / "fit.json").read_text())
    assert fit["model"] == "dry" and "gamma" in fit["params"] and fit["units"]["l_e"] == "cm"
    dev, _ = read_table(out / "deviation.csv")
    assert list(dev.columns) == ["side", "h", "mean", "std", "count"]
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "analyze"
    assert {"fit", "average", "align:left", "align:right"} <= {s["stage"] for s in run["stages_run"]}
    tables = ("surface", "profiles", "frames", "alignment", "profiles_aligned", "deviation", "residuals")
    assert_plain_csvs_with_sidecars(out, expected={f"{t}{s}" for t in tables for s in (".csv", ".meta.json")})
    assert json.loads((out / "profiles.meta.json").read_text())["units"] == {"h": "cm", "x": "cm", "time": "frame"}


def test_frame_selection(inputs, tmp_path):
    out = tmp_path / "sel"
    assert main(["profiles", str(inputs / "seq"), "--scene", str(inputs / "scene.toml"), "--out", str(out),
                 "--frames", "1::2", "-q"]) == 0
    frames, _ = read_table(out / "frames.csv")
    assert frames["frame"].tolist() == [1, 3]


def test_batch_with_jobs(inputs, tmp_path, capsys):
    out = tmp_path / "batch"
    rc = main(["profiles", str(inputs / "seq"), str(inputs / "single.png"), "--scene", str(inputs / "scene.toml"),
               "--out", str(out), "--jobs", "2", "-q"])
    assert rc == 0
    assert (out / "seq" / "profiles.csv").is_file() and (out / "single" / "profiles.csv").is_file()
    run = json.loads((out / "run.json").read_text())
    assert [r["ok"] for r in run["results"]] == [True, True]


@pytest.mark.parametrize(
    "args, words",
    [
        (["--scene", "{d}/bad.toml"], ["colour"]),
        (["--scene", "{d}/missing.toml"], ["no such file"]),
        (["--scene", "{d}/scene.toml", "--frames", "a:b"], ["--frames"]),
        (["--scene", "{d}/scene.toml", "--jobs", "0"], ["--jobs"]),
    ],
)
def test_bad_input_is_one_line_and_exit_2(inputs, tmp_path, capsys, args, words):
    argv = ["profiles", str(inputs / "seq"), "--out", str(tmp_path / "x")] + [a.format(d=inputs) for a in args]
    try:
        code = main(argv)
    except SystemExit as exc:  # an option refused by its argparse type
        code = int(exc.code or 0)
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    for w in words:
        assert w in err


def test_missing_input_and_no_heap(inputs, tmp_path, capsys):
    assert main(["profiles", str(tmp_path / "nope.avi"), "--scene", str(inputs / "scene.toml"),
                 "--out", str(tmp_path / "x")]) == 2
    assert "no such file" in capsys.readouterr().err
    write_frames([np.full((340, 480), 50, np.uint8)], tmp_path / "blank", "b.png")
    assert main(["profiles", str(tmp_path / "blank"), "--scene", str(inputs / "scene.toml"),
                 "--out", str(tmp_path / "y"), "-q"]) == 2
    assert "no heap" in capsys.readouterr().err


def test_help_has_examples(capsys):
    for cmd in ("profiles", "analyze"):
        with pytest.raises(SystemExit) as info:
            main([cmd, "--help"])
        assert info.value.code == 0
        text = capsys.readouterr().out
        assert "examples:" in text and "--scene" in text and "--frames" in text


def test_parse_frames():
    assert parse_frames(None) == (0, None, 1)
    assert parse_frames("10:100:5") == (10, 100, 5)
    assert parse_frames("::3") == (0, None, 3)
    assert parse_frames("7") == (7, 8, 1)
    for bad in ("1:2:3:4", "5:2", "0:10:0", "x"):
        with pytest.raises(InputError):
            parse_frames(bad)


def test_sample_data_analyze(tmp_path):
    sample = Path(__file__).resolve().parents[3] / "data_samples"
    assert (sample / "heap.avi").is_file(), "data_samples/ is part of the repository"
    out = tmp_path / "lead"
    assert main(["analyze", str(sample / "heap.avi"), "--scene", str(sample / "scene.toml"), "--out", str(out),
                 "--frames", "0:40:8", "-q"]) == 0
    fit = json.loads((out / "fit.json").read_text())
    assert fit["params"]["gamma"]["value"] == pytest.approx(0.98, rel=0.01)
