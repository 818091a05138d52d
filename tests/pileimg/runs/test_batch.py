"""Batches of inputs: sequential, joblib processes and a real Dask cluster give the same outputs."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from pileimg.runs.batch import run_batch, unique_out_dirs
from pileimg.errors import InputError
from pileimg.io.frames import write_frames
from pileimg.io.tables import read_table
from pileimg._parallel import dask_cluster
from pileimg.synthetic import HeapScene, render_sequence

SCENE = '[scene]\npx_per_cm = 40.0\nheap_brightness = "brighter"\n'


@pytest.fixture(scope="module")
def images(tmp_path_factory):
    d = tmp_path_factory.mktemp("batch")
    hs = HeapScene(width=400, height=300, h_m_cm=4.0, base_y_px=260.0, noise_sigma=2.0, blur_sigma_px=1.0)
    imgs = [img for img, _ in render_sequence(hs, [0.0, 2.0, 4.0], seed=3)]
    paths = write_frames(imgs, d, "heap_{index}.png")
    (d / "scene.toml").write_text(SCENE)
    (d / "broken.png").write_bytes(b"not a png")
    return d, [str(p) for p in paths]


def _surfaces(out_dirs):
    return [read_table(o / "surface.csv")[0] for o in out_dirs]


def test_backends_agree_and_a_bad_input_does_not_stop_the_batch(images, tmp_path):
    d, paths = images
    inputs = [*paths, str(d / "broken.png")]
    seq = run_batch(inputs, d / "scene.toml", tmp_path / "seq", jobs=1)
    loky = run_batch(inputs, d / "scene.toml", tmp_path / "loky", jobs=2, backend="loky")
    with dask_cluster(n_workers=2) as client:
        dsk = run_batch(inputs, d / "scene.toml", tmp_path / "dask", jobs=2, backend="dask", client=client)
    for results in (seq, loky, dsk):
        assert [r.ok for r in results] == [True, True, True, False]
        assert "broken.png" in str(results[-1].error)
    outs = {k: unique_out_dirs(paths, tmp_path / k) for k in ("seq", "loky", "dask")}
    for a, b, c in zip(*(_surfaces(v) for v in outs.values())):
        pd.testing.assert_frame_equal(a, b)
        pd.testing.assert_frame_equal(a, c)
    record = json.loads((tmp_path / "dask" / "run.json").read_text())
    assert record["parameters"]["backend"] == "dask" and len(record["results"]) == 4


def test_unique_out_dirs():
    assert [p.name for p in unique_out_dirs(["a/x.avi", "b/x.avi", "y"], "o")] == ["x", "x_2", "y"]


def test_dask_backend_needs_a_client(images, tmp_path):
    d, paths = images
    with pytest.raises(InputError, match="needs a dask.distributed client"):
        run_batch(paths, d / "scene.toml", tmp_path, jobs=2, backend="dask")
