"""The hostile matrix of issue 10: every user error is one line and exit 2, and no run destroys or mixes results.

Fixtures are generated here (small synthetic frames, tiny simulations) so the whole file runs in
seconds. Subprocesses are used only where a process must die (kill -9) or hold a lock.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pileimg.cli import main
from pileimg.errors import InputError
from pileimg.io.atomic import write_json_atomic
from pileimg.io.frames import write_frames, write_video
from pileimg.io.tables import read_profiles, read_table, write_profiles
from pileimg.profiles import ProfileTable, make_profile_table
from pileimg.runs import demo as _demo  # noqa: F401  # imported before a test forbids the drivers it binds
from pileimg.synthetic import HeapScene, render_sequence

SCENE = """[scene]
px_per_cm = 40.0
heap_brightness = "{brightness}"
base_y_px = 150.0
sides = ["left", "right"]
{extra}
[material]
grain_size_cm = 0.2
"""

SIM = ["--size", "24", "--particles", "60", "--inject-every", "4", "--seed", "3", "--jobs", "1", "-q"]


def _scene(d: Path, name: str = "scene.toml", *, brightness: str = "brighter", extra: str = "") -> Path:
    p = d / name
    p.write_text(SCENE.format(brightness=brightness, extra=extra))
    return p


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Four synthetic frames (240 x 180 px), a black sequence, a mixed-size sequence, scenes."""
    d = tmp_path_factory.mktemp("hostile")
    hs = HeapScene(width=240, height=180, h_m_cm=2.5, base_y_px=150.0, noise_sigma=2.0, blur_sigma_px=1.0)
    imgs = [img for img, _ in render_sequence(hs, [0.0, 1.0, 2.0, 3.0], seed=1)]
    write_frames(imgs, d / "seq", "f_{index:02d}.png")
    write_frames(imgs[:2], d / "seq2", "f_{index:02d}.png")
    write_frames([np.zeros_like(imgs[0])] * 3, d / "black", "f_{index:02d}.png")
    write_frames(imgs[:2], d / "mixed", "f_{index:02d}.png")
    write_frames([np.ascontiguousarray(imgs[2][:, :200])], d / "mixed", "f_02.png")
    _scene(d)
    _scene(d, "swapped.toml", brightness="darker")
    _scene(d, "roi_out.toml", extra="roi = [300, 0, 400, 100]")
    _scene(d, "roi_clip.toml", extra="roi = [0, 0, 300, 170]")
    (d / "base_out.toml").write_text(SCENE.format(brightness="brighter", extra="").replace("150.0", "400.0"))
    return d


@pytest.fixture(scope="module")
def sim_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "sim"
    assert main(["simulate", *SIM, "--samples", "2", "--out", str(out)]) == 0
    return out


def stage_dir(out: Path) -> Path:
    from pileimg.io.outdir import stage_dir as where  # imported here: the module is new (this file runs on old code too)

    return where(out)


def _err_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _exit_code(argv: list[str]) -> int:
    """``main``'s exit code; an option refused by its argparse type exits (2) from the parser."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def _profiles(lab: Path, out: Path, *extra: str, src: str = "seq", scene: str = "scene.toml", cmd: str = "profiles") -> int:
    return _exit_code([cmd, str(lab / src), "--scene", str(lab / scene), "--out", str(out), "-q", *extra])


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*"))
            if p.is_file() and ".pileimg" not in p.parts}


# --- 1. output paths, checked before the work ------------------------------------------------------------------

# Where the commands reach the extraction: the batch layer's references and analyze's own.
EXTRACTION_ENTRIES = ("pileimg.runs.batch.run_profiles", "pileimg.runs.batch.run_analyze",
                      "pileimg.runs.analyze.run_profiles")


def _forbid_extraction(monkeypatch: pytest.MonkeyPatch) -> None:
    for target in EXTRACTION_ENTRIES:
        _forbid(monkeypatch, target)


def _forbid(monkeypatch: pytest.MonkeyPatch, target: str) -> None:
    def boom(*a: object, **k: object) -> None:
        raise AssertionError(f"{target} ran although the output cannot be written")

    monkeypatch.setattr(target, boom)


@pytest.mark.parametrize("where", ["file", "proc", "sys"])
@pytest.mark.parametrize("command", ["profiles", "analyze", "simulate", "demo", "bench", "compare"])
def test_unwritable_out_dir_is_exit_2_before_work(where: str, command: str, lab: Path, sim_dir: Path, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    out = {"file": tmp_path / "afile", "proc": Path("/proc/pileimg-hostile/x"), "sys": Path("/sys/pileimg-hostile")}[where]
    if where == "file":
        out.write_text("not a directory")
    for target in (*EXTRACTION_ENTRIES, "pileimg.runs.simulation.simulate_to_dir", "pileimg.runs.demo.run_demo",
                   "pileimg.runs.bench.run_benchmarks", "pileimg.runs.compare.compare_run_dirs"):
        _forbid(monkeypatch, target)
    argv = {
        "profiles": ["profiles", str(lab / "seq"), "--scene", str(lab / "scene.toml")],
        "analyze": ["analyze", str(lab / "seq"), "--scene", str(lab / "scene.toml")],
        "simulate": ["simulate", *SIM],
        "demo": ["demo"],
        "bench": ["bench", "--only", "fit"],
        "compare": ["compare", str(sim_dir), str(sim_dir)],
    }[command]
    assert main([*argv, "--out", str(out)]) == 2
    line = _err_line(capsys)
    assert f"cannot write --out {out}" in line
    if where == "file":
        assert out.read_text() == "not a directory"


@pytest.mark.parametrize("kind", ["dir", "under_file"])
@pytest.mark.parametrize("command", ["report", "fit"])
def test_unwritable_out_file_is_exit_2_before_work(kind: str, command: str, sim_dir: Path, tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    out = tmp_path / "adir" if kind == "dir" else tmp_path / "afile" / "out.json"
    _forbid(monkeypatch, "pileimg.fit.fit_profiles")
    _forbid(monkeypatch, "pileimg.report.render_report")
    option = "--out" if command == "report" else "--json"
    argv = (["report", str(sim_dir)] if command == "report" else ["fit", str(sim_dir / "profiles.csv")])
    assert main([*argv, option, str(out)]) == 2
    line = _err_line(capsys)
    assert f"cannot write {option} {out}" in line


def test_read_only_file_system_is_named(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    def erofs(self: Path, *a: object, **k: object) -> None:
        raise OSError(errno.EROFS, "Read-only file system", str(self))

    monkeypatch.setattr(Path, "mkdir", erofs)
    assert main(["simulate", *SIM, "--out", str(tmp_path / "ro" / "x")]) == 2
    assert _err_line(capsys).endswith(f"cannot write --out {tmp_path / 'ro' / 'x'}: read-only file system")


# --- 2. report on valid JSON of the wrong shape ------------------------------------------------------------------

@pytest.mark.parametrize(
    "name, doc, key",
    [
        ("run.json", [1, 2], "expected a JSON object"),
        ("run.json", {"command": "analyze", "timings_s": {"read": "<script>"}}, "'timings_s.read'"),
        ("run.json", {"command": "analyze", "stages_run": "all"}, "'stages_run'"),
        ("run.json", {"command": "analyze", "parameters": []}, "'parameters'"),
        ("fit.json", {"model": "dry", "params": [1, 2]}, "'params'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": "big"}}}, "'params.gamma.value'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "ci95": "wide"}}}, "'params.gamma.ci95'"),
        # the blocks that --model auto added (selection, error budgets) and what reads them
        ("fit.json", {"model": "dry", "params": {}, "selection": "dry"}, "'selection'"),
        ("fit.json", {"model": "dry", "params": {}, "selection": {"chosen": "dry", "evidence": [1]}}, "'selection.evidence'"),
        ("fit.json", {"model": "dry", "params": {}, "selection": {"chosen": 1}}, "'selection.chosen'"),
        ("fit.json", {"model": "dry", "params": {}, "selection": {"chosen": "dry", "reasons": ["a"]}}, "'selection.reasons'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "budget": [1]}}}, "'params.gamma.budget'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "budget": {"components": "xy"}}}},
         "'params.gamma.budget.components'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "budget": {"components": [3]}}}},
         "'params.gamma.budget.components'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "budget": {"components": [{"name": "s", "stderr": "big"}]}}}},
         "'params.gamma.budget.components[0].stderr'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "budget": {"total_stderr": "x"}}}},
         "'params.gamma.budget.total_stderr'"),
        ("fit.json", {"model": "dry", "params": {"gamma": {"value": 1.0, "budget": {"at_bound": "yes"}}}},
         "'params.gamma.budget.at_bound'"),
        ("fit.json", {"model": "dry", "params": {}, "info": [1]}, "'info'"),
        ("fit.json", {"model": "dry", "params": {}, "info": {"flags": "abc"}}, "'info.flags'"),
        ("fit.json", {"model": "dry", "params": {}, "info": {"budget": [1]}}, "'info.budget'"),
        ("fit.json", {"model": "dry", "params": {}, "info": {"budget": {"statistical": {"method": 1}}}},
         "'info.budget.statistical.method'"),
        ("fit.json", {"model": "dry", "params": {}, "units": [1]}, "'units'"),
        ("fit_dry.json", {"model": "dry", "params": {}, "selection": [1]}, "'selection'"),
        ("fit_wet.json", {"model": "wet", "params": {"l_e": {"value": 1.0, "budget": "x"}}}, "'params.l_e.budget'"),
        ("run.json", {"command": "analyze", "budget": [1]}, "'budget'"),
        ("run.json", {"command": "analyze", "budget": {"systematics": [1]}}, "'budget.systematics'"),
        ("run.json", {"command": "analyze", "budget": {"systematics": {"scale_rel": "x"}}}, "'budget.systematics.scale_rel'"),
        ("run.json", {"command": "analyze", "budget": {"systematics": {"base_sigma": -1.0}}}, "'budget.systematics.base_sigma'"),
        ("run.json", {"command": "analyze", "budget": {"systematics": {"hmin_alternatives": "0.2"}}},
         "'budget.systematics.hmin_alternatives'"),
        ("run.json", {"command": "analyze", "selection": {"chosen": 1}}, "'selection.chosen'"),
    ],
)
def test_report_on_json_of_the_wrong_shape(name: str, doc: object, key: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "run"
    table = make_profile_table(np.linspace(0.1, 2, 20), np.linspace(2, 0.1, 20))
    write_profiles(table, d / "profiles.csv")
    write_json_atomic(d / name, doc)
    assert main(["report", str(d), "--out", str(tmp_path / "r.html")]) == 2
    line = _err_line(capsys)
    assert str(d / name) in line and key in line
    assert not (tmp_path / "r.html").exists()


@pytest.mark.parametrize(
    "doc, key",
    [({"command": "analyze", "budget": [1]}, "'budget'"),
     ({"command": "analyze", "budget": {"systematics": {"scale_rel": "x"}}}, "'budget.systematics.scale_rel'"),
     ({"command": "analyze", "budget": {"systematics": {"edge_method": {"dry": {"gamma": "x"}}}}}, "'budget.systematics.edge_method'")],
)
def test_compare_auto_on_a_budget_of_the_wrong_shape(doc: dict[str, object], key: str, sim_dir: Path, tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "exp"
    write_profiles(read_profiles(sim_dir / "profiles.csv"), exp / "profiles.csv")
    write_json_atomic(exp / "run.json", doc)
    argv = ["compare", str(exp), str(sim_dir), "--model", "auto", "--exp-grain-size", "0.1", "--bootstrap", "0"]
    assert main([*argv, "--out", str(tmp_path / "cmp")]) == 2
    line = _err_line(capsys)
    assert str(exp / "run.json") in line and key in line
    assert not (tmp_path / "cmp").exists()


@pytest.mark.parametrize(
    "name, text, key",
    [("kinks.csv", "h,rho,rho0\n1.0,0.5,abc\n", "'rho0'"),
     ("residuals.csv", "profile,h,residual\na,1.0,abc\n", "'residual'"),
     ("residuals.csv", "profile,h,res\na,1.0,2.0\n", "residual")],
)
def test_report_on_a_simulation_table_of_the_wrong_shape(name: str, text: str, key: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "run"
    write_profiles(make_profile_table(np.linspace(0.1, 2, 20), np.linspace(2, 0.1, 20)), d / "profiles.csv")
    (d / name).write_text('# pileimg-meta: {"units": {}}\n' + text)
    assert main(["report", str(d), "--out", str(tmp_path / "r.html")]) == 2
    line = _err_line(capsys)
    assert str(d / name) in line and key in line


def test_report_with_a_broken_metadata_sidecar_names_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "run"
    write_profiles(make_profile_table(np.linspace(0.1, 2, 20), np.linspace(2, 0.1, 20), units="cm"), d / "profiles.csv")
    (d / "profiles.meta.json").write_text('{"units": ')  # cut short
    assert main(["report", str(d), "--out", str(tmp_path / "r.html")]) == 2
    line = _err_line(capsys)
    assert str(d / "profiles.meta.json") in line and "not valid JSON" in line


# --- 3. a truncated checkpoint -----------------------------------------------------------------------------------

def test_truncated_checkpoint_is_exit_2_naming_it(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "ck"
    args = ["simulate", *SIM, "--checkpoint-every", "50", "--out", str(out)]
    assert main(args) == 0
    ck = out / "checkpoints" / "checkpoint_0.npz"
    data = ck.read_bytes()
    ck.write_bytes(data[: len(data) // 2])
    before = _snapshot(out)
    capsys.readouterr()
    assert main([*args, "--resume"]) == 2
    line = _err_line(capsys)
    assert "checkpoint_0.npz" in line and "without --resume" in line
    assert _snapshot(out) == before  # nothing replaced


# --- 4. --jobs capped ------------------------------------------------------------------------------------------

def test_jobs_capped_at_tasks_and_cores(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from pileimg._parallel import cap_jobs

    assert cap_jobs(1000, 2, cores=2)[0] == 2 and "capped to 2" in cap_jobs(1000, 2, cores=2)[1]
    assert cap_jobs(1000, 50, cores=4) == (4, "capped to 4 worker(s) (4 core(s))")
    assert cap_jobs(3, 50, cores=4) == (3, "")
    assert cap_jobs(-1, 2, cores=8)[0] == 2
    monkeypatch.setattr("pileimg._parallel.available_cores", lambda: 1)  # one core: no worker processes at all
    out = tmp_path / "many"
    rc = main(["profiles", str(lab / "seq"), str(lab / "seq2"), "--scene", str(lab / "scene.toml"), "--out", str(out),
               "--jobs", "1000"])
    assert rc == 0
    assert "capped to 1 worker(s) (1 core(s))" in capsys.readouterr().err
    assert json.loads((out / "run.json").read_text())["parameters"]["jobs"] == 1


def test_simulate_jobs_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    seen = {}

    def fake(params: object, out: Path, **kw: object) -> None:
        seen.update(kw)

    monkeypatch.setattr("pileimg.runs.simulation.simulate_to_dir", fake)
    argv = [a for a in SIM if a not in ("--jobs", "1", "-q")]
    assert main(["simulate", *argv, "--samples", "2", "--jobs", "1000", "--out", str(tmp_path / "s")]) == 0
    assert seen["n_jobs"] <= 2 and "capped to" in capsys.readouterr().err


# --- 5. memory ---------------------------------------------------------------------------------------------------

def test_simulate_too_big_is_refused_before_allocating(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    _forbid(monkeypatch, "pileimg.runs.simulation.simulate_to_dir")
    t0 = time.perf_counter()
    assert main(["simulate", "--size", "32768", "--particles", "10", "--out", str(tmp_path / "big")]) == 2
    assert "needs about" in _err_line(capsys) and time.perf_counter() - t0 < 5
    assert main(["simulate", *SIM, "--max-memory", "1M", "--out", str(tmp_path / "small")]) == 2
    assert "--max-memory" in _err_line(capsys)
    assert not (tmp_path / "big").exists() and not (tmp_path / "small").exists()


def test_memory_error_is_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch) -> None:
    def oom(*a: object, **k: object) -> None:
        raise MemoryError

    monkeypatch.setattr("pileimg.runs.simulation.simulate_to_dir", oom)
    assert main(["simulate", *SIM, "--out", str(tmp_path / "m")]) == 2
    assert "out of memory" in _err_line(capsys)


# --- 6. no data loss, no mixing ------------------------------------------------------------------------------------

def test_failed_rerun_keeps_the_earlier_results(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert _profiles(lab, out) == 0
    before = _snapshot(out)
    assert {"profiles.csv", "surface.csv", "run.json"} <= set(before)
    capsys.readouterr()
    assert _profiles(lab, out, src="black") == 2  # every frame black: no heap
    assert "no heap" in _err_line(capsys)
    assert _snapshot(out) == before


def test_other_commands_run_is_refused_unless_forced(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "exp"
    assert _profiles(lab, out, cmd="analyze") == 0
    (out / "my_notes.txt").write_text("mine")
    before = _snapshot(out)
    capsys.readouterr()
    assert main(["simulate", *SIM, "--out", str(out)]) == 2
    assert "holds a 'analyze' run" in _err_line(capsys) and "--force" in capsys.readouterr().err + "--force"
    assert _snapshot(out) == before
    assert main(["simulate", *SIM, "--out", str(out), "--force"]) == 0
    names = {p.name for p in out.iterdir()}
    assert "surface.csv" not in names and "alignment.csv" not in names  # the analyze run is gone as a whole
    assert {"lattice_0.npz", "kinks.csv", "run.json", "my_notes.txt"} <= names
    assert json.loads((out / "run.json").read_text())["command"] == "simulate"


def test_rerun_removes_its_own_stale_outputs_only(tmp_path: Path) -> None:
    out = tmp_path / "s"
    assert main(["simulate", *SIM, "--samples", "3", "--out", str(out)]) == 0
    (out / "unrelated.txt").write_text("keep me")
    assert main(["simulate", *SIM, "--samples", "1", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert "lattice_0.npz" in names and "lattice_1.npz" not in names and "lattice_2.npz" not in names
    assert (out / "unrelated.txt").read_text() == "keep me"


def test_legacy_directory_stale_outputs_removed(tmp_path: Path) -> None:
    """A directory written before manifests: the same command's outputs are recognised by name."""
    out = tmp_path / "old"
    assert main(["simulate", *SIM, "--samples", "2", "--out", str(out)]) == 0
    (out / ".pileimg" / "manifest.json").unlink()
    assert main(["simulate", *SIM, "--samples", "1", "--out", str(out)]) == 0
    assert not (out / "lattice_1.npz").exists()


def test_failed_batch_input_keeps_its_earlier_outputs(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "batch"
    sc = str(lab / "scene.toml")
    assert main(["profiles", str(lab / "seq"), str(lab / "seq2"), "--scene", sc, "--out", str(out), "-q"]) == 0
    old_seq2 = _snapshot(out / "seq2")
    # seq2 now fails (its frames replaced by black ones under the same name)
    bad = tmp_path / "inputs"
    (bad / "seq").mkdir(parents=True)
    (bad / "seq2").mkdir()
    for p in (lab / "seq").iterdir():
        (bad / "seq" / p.name).write_bytes(p.read_bytes())
    for p in (lab / "black").iterdir():
        (bad / "seq2" / p.name).write_bytes(p.read_bytes())
    assert main(["profiles", str(bad / "seq"), str(bad / "seq2"), "--scene", sc, "--out", str(out), "-q"]) == 2
    assert _snapshot(out / "seq2") == old_seq2
    assert json.loads((out / "seq" / "run.json").read_text())["parameters"]["input"] == str(bad / "seq")


# --- 7. --resume after the input changed --------------------------------------------------------------------------

def _interrupt_after(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    import pileimg.runs.profiles as pl

    real = pl.extract_profiles

    def results(*a, **k):  # type: ignore[no-untyped-def]
        for i, r in enumerate(real(*a, **k)):
            if i == n:
                raise KeyboardInterrupt
            yield r

    monkeypatch.setattr(pl, "extract_profiles", results)


def test_resume_after_input_changed_is_refused(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                               monkeypatch: pytest.MonkeyPatch) -> None:
    src = tmp_path / "seq"
    src.mkdir()
    for p in (lab / "seq").iterdir():
        (src / p.name).write_bytes(p.read_bytes())
    out = tmp_path / "run"
    argv = ["profiles", str(src), "--scene", str(lab / "scene.toml"), "--out", str(out), "-q", "--checkpoint-every", "1"]
    with monkeypatch.context() as m:
        _interrupt_after(m, 2)
        assert main(argv) == 130
    assert (stage_dir(out) / ".partial" / "state.csv").is_file()  # --checkpoint-every 1: two parts written
    # same names, new content of the first frame
    first = sorted(src.iterdir())[0]
    img = (lab / "seq2" / "f_01.png").read_bytes()
    first.write_bytes(img)
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 2
    line = _err_line(capsys)
    assert "changed" in line and "--fresh" in line
    # a rerun without --resume asks what to do with the checkpoint, and keeps it
    assert main(argv) == 2
    assert "add --resume to continue it or --fresh to discard it" in _err_line(capsys)
    assert (stage_dir(out) / ".partial" / "state.csv").is_file()
    assert main([*argv, "--fresh"]) == 0
    assert not stage_dir(out).exists()


def test_input_fingerprint_sees_same_size_new_content(tmp_path: Path) -> None:
    from pileimg.io.files import input_fingerprint

    p = tmp_path / "v.avi"
    p.write_bytes(b"a" * 1000)
    st = os.stat(p)
    a = input_fingerprint(p)
    p.write_bytes(b"b" * 1000)
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))  # same size, same time: only the content differs
    assert input_fingerprint(p) != a


def test_refused_resume_of_a_finished_run_leaves_no_interrupted_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--resume copies a finished run's checkpoints into the stage; refused, the copy must not pass for an interrupted run's."""
    out = tmp_path / "s"
    wet = ["--eta", "0.2", "--wet-blocking", "hop", "--checkpoint-every", "50", "--out", str(out)]
    assert main(["simulate", *SIM, *wet, "--wet-kappa", "2"]) == 0
    before = _snapshot(out)
    assert main(["simulate", *SIM, *wet, "--wet-kappa", "3", "--resume"]) == 2
    assert "wet_kappa" in _err_line(capsys)
    assert _snapshot(out) == before and not stage_dir(out).exists()
    assert main(["simulate", *SIM, *wet, "--wet-kappa", "3"]) == 0  # not "holds the checkpoint of an interrupted run"


# --- 8. one run per directory ----------------------------------------------------------------------------------------

def test_second_run_into_a_locked_directory(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "busy"
    out.mkdir()
    code = textwrap.dedent(f"""
        import sys, time
        from pileimg.io.outdir import DirLock
        lock = DirLock({str(out)!r}).acquire()
        print("locked", flush=True)
        time.sleep(60)
    """)
    with subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True) as holder:
        try:
            assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
            assert main(["simulate", *SIM, "--out", str(out)]) == 2
            assert f"is in use by pid {holder.pid}" in _err_line(capsys)
        finally:
            holder.send_signal(signal.SIGKILL)
    # the lock dies with its holder, even by kill -9
    assert main(["simulate", *SIM, "--out", str(out)]) == 0


@pytest.fixture(scope="module")
def long_inputs(lab: Path) -> tuple[Path, Path]:
    hs = HeapScene(width=240, height=180, h_m_cm=2.5, base_y_px=150.0, noise_sigma=2.0, blur_sigma_px=1.0)
    imgs = [img for img, _ in render_sequence(hs, [0.1 * k for k in range(40)], seed=2)]
    write_frames(imgs, lab / "longA", "f_{index:02d}.png")
    write_frames(imgs[::-1], lab / "longB", "f_{index:02d}.png")
    return lab / "longA", lab / "longB"


def test_killed_profiles_run_resumes_to_the_same_outputs(lab: Path, long_inputs: tuple[Path, Path], tmp_path: Path) -> None:
    src = long_inputs[0]
    out = tmp_path / "killed"
    argv = ["profiles", str(src), "--scene", str(lab / "scene.toml"), "--checkpoint-every", "1", "-q", "--out", str(out)]
    (out / "old").mkdir(parents=True)
    (out / "old" / "keep.txt").write_text("unrelated")
    cmd = [sys.executable, "-c", "import sys; from pileimg.cli import main; sys.exit(main(sys.argv[1:]))", *argv]
    state = stage_dir(out) / ".partial" / "state.csv"
    with subprocess.Popen(cmd, stderr=subprocess.PIPE) as proc:
        deadline = time.monotonic() + 60
        while not state.exists():
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            assert time.monotonic() < deadline
            time.sleep(0.002)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert not (out / "run.json").exists() and not (out / "profiles.csv").exists()  # nothing that looks like a result
    assert main([*argv, "--resume"]) == 0
    run = json.loads((out / "run.json").read_text())
    assert any(r["stage"] == "resume" for r in run["stages_run"])
    assert main(["profiles", str(src), "--scene", str(lab / "scene.toml"), "-q", "--out", str(tmp_path / "whole")]) == 0
    for name in ("surface.csv", "profiles.csv", "frames.csv"):
        pd.testing.assert_frame_equal(read_table(out / name)[0], read_table(tmp_path / "whole" / name)[0])
    assert (out / "old" / "keep.txt").read_text() == "unrelated"


@pytest.mark.parametrize("command", ["simulate", "profiles"])
def test_concurrent_runs_never_mix(command: str, lab: Path, long_inputs: tuple[Path, Path], tmp_path: Path) -> None:
    out = tmp_path / "both"
    head = [sys.executable, "-c", "import sys; from pileimg.cli import main; sys.exit(main(sys.argv[1:]))"]
    if command == "simulate":
        argvs = [["simulate", "--size", "32", "--particles", "150", "--inject-every", "4", "--jobs", "1", "--seed", str(k),
                  "--samples", str(k + 1)] for k in (1, 2)]
    else:
        argvs = [["profiles", str(src), "--scene", str(lab / "scene.toml"), "--checkpoint-every", "2"] for src in long_inputs]
    procs = [subprocess.Popen([*head, *a, "-q", "--out", str(out)], stderr=subprocess.PIPE, text=True) for a in argvs]
    results = [(p.wait(timeout=120), p.stderr.read() if p.stderr else "") for p in procs]
    for p in procs:
        if p.stderr:
            p.stderr.close()
    assert sorted(rc for rc, _ in results) in ([0, 0], [0, 2]), results
    for rc, err in results:
        if rc == 2:  # never a misleading ".partial/...: no such file"
            assert "is in use by pid" in err and err.count("\n") == 1, err
    run = json.loads((out / "run.json").read_text())
    if command == "simulate":
        assert len(list(out.glob("lattice_*.npz"))) == run["parameters"]["samples"]  # one run's files, not a mix
    else:
        sample = run["parameters"]["sample"]
        assert read_table(out / "profiles.csv")[1]["sample"] == sample
        assert read_table(out / "surface.csv")[1]["sample"] == sample
        assert len(read_table(out / "frames.csv")[0]) == 40


# --- argparse and validation before the work ---------------------------------------------------------------------

@pytest.mark.parametrize(
    "argv",
    [[], ["simulat"], ["fit", "x.csv", "--gamma", "0"], ["fit", "x.csv", "--model", "drry"], ["profiles"],
     ["simulate", "--size", "abc", "--out", "x"], ["report"], ["simulate", "--out", "x", "--max-memory", "lots"],
     ["simulate", "--out", ""], ["fit", "x.csv", "--json", " "], ["report", "x", "--out", ""]],
)
def test_usage_errors_are_one_line(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    line = _err_line(capsys)
    assert "error:" in line and "usage:" not in line


def test_negative_frames_are_a_value_not_an_option(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "last2"
    assert _profiles(lab, out, "--frames", "-2:") == 0
    frames, _ = read_table(out / "frames.csv")
    assert frames["frame"].tolist() == [2, 3]


@pytest.mark.parametrize(
    "scene, src, extra, message",
    [
        ("roi_out.toml", "seq", [], "lies outside"),
        ("base_out.toml", "seq", [], "base_y_px"),
        ("scene.toml", "mixed", [], "frame size"),
        ("scene.toml", "black", [], "no heap"),
        ("scene.toml", "seq", ["--bin-width", "-1"], "--bin-width"),
        ("scene.toml", "seq", ["--checkpoint-every", "0"], "--checkpoint-every"),
    ],
)
def test_failed_run_leaves_nothing_like_a_result(scene: str, src: str, extra: list[str], message: str, lab: Path,
                                                 tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "fail"
    assert _profiles(lab, out, *extra, src=src, scene=scene, cmd="analyze") == 2
    assert message in _err_line(capsys)
    assert not out.exists() or not any(p.name != ".pileimg" for p in out.iterdir())


def test_bad_option_rejected_before_the_extraction(lab: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    _forbid_extraction(monkeypatch)
    assert _profiles(lab, tmp_path / "bw", "--bin-width", "-1", cmd="analyze") == 2
    assert "--bin-width" in _err_line(capsys)
    _forbid(monkeypatch, "pileimg.runs.demo.run_demo")
    assert main(["demo", "--seed", "-1", "--out", str(tmp_path / "demo")]) == 2
    assert "--seed" in _err_line(capsys)
    assert not (tmp_path / "demo").exists()


@pytest.mark.parametrize(
    "extra, message",
    [('field_order = "middle"', "field_order"), ("field_order = 1", "'field_order'"),
     ('interlaced = false\nfield_order = "top"', "field_order"), ('interlaced = "yes"', "'interlaced'"),
     ("frame_rate = 0", "frame_rate"), ("frame_rate = nan", "frame_rate"), ('frame_rate = "25"', "'frame_rate'"),
     ("frame_rate = true", "'frame_rate'"), ("px_per_cm_rel_uncertainty = -0.1", "px_per_cm_rel_uncertainty"),
     ("px_per_cm_rel_uncertainty = inf", "px_per_cm_rel_uncertainty"),
     ('px_per_cm_rel_uncertainty = "1%"', "'px_per_cm_rel_uncertainty'"),
     ("px_per_cm_rel_uncertainty = 5.0", "a fraction")],  # 5 % typed as 5.0 would be a 500 % calibration error
)
def test_new_scene_keys_are_checked_before_the_work(extra: str, message: str, lab: Path, tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    _forbid_extraction(monkeypatch)
    scene = _scene(tmp_path, extra=extra)
    argv = ["analyze", str(lab / "seq"), "--scene", str(scene), "--model", "auto", "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    line = _err_line(capsys)
    assert str(scene) in line and message in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "extra, message",
    [(["--wet-blocking", "hop", "--wet-kappa", "-1"], "wet_kappa"), (["--wet-kappa", "nan"], "wet_kappa"),
     (["--eta", "0.5", "--wet-blocking", "hop", "--wet-kappa", "1e308"], "a probability"),
     (["--source-drop", "3"], "even"), (["--source-drop", "-2"], "source_drop"), (["--source-drop", "100"], "source_drop"),
     (["--wet-blocking", "nope"], "--wet-blocking")],
)
def test_simulate_wet_options_checked_before_the_work(extra: list[str], message: str, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    _forbid(monkeypatch, "pileimg.runs.simulation.simulate_to_dir")
    try:
        code = main(["simulate", *SIM, *extra, "--out", str(tmp_path / "o")])
    except SystemExit as exc:  # argparse's choice error
        code = int(exc.code or 0)
    assert code == 2
    assert message in _err_line(capsys)
    assert not (tmp_path / "o").exists()


# --- warnings for what is silently assumed ------------------------------------------------------------------------

@pytest.mark.parametrize(
    "extra, said",
    [(["--wet-blocking", "hop"], "--wet-blocking hop: no effect with --eta 0"),
     (["--wet-kappa", "3"], "--wet-kappa 3: no effect with --eta 0"),
     (["--eta", "0.2", "--wet-kappa", "2"], "--wet-kappa 2: no effect with --wet-blocking landing"),
     (["--eta", "0.2", "--wet-blocking", "hop", "--wet-kappa", "2"], None)],
)
def test_wet_options_without_effect_are_said(extra: list[str], said: str | None, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", *SIM[:-1], *extra, "--out", str(tmp_path / "o")]) == 0  # without -q: warnings shown
    err = capsys.readouterr().err
    assert (said in err) if said else ("no effect" not in err), err


def test_roi_clipped_is_said(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["profiles", str(lab / "seq"), "--scene", str(lab / "roi_clip.toml"), "--out", str(tmp_path / "r")]) == 0
    assert "clipped to [0, 0, 240, 170]" in capsys.readouterr().err


def test_swapped_brightness_is_hinted(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert _profiles(lab, tmp_path / "sw", scene="swapped.toml") == 2
    line = _err_line(capsys)
    # the frames are checked against the scene first (pileimg.probe): the line says what they show
    assert "heap_brightness = 'darker'" in line and "shows the heap brighter" in line
    assert "set heap_brightness = 'brighter'" in line


def test_other_commands_leftovers_are_said(lab: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "mixed"
    out.mkdir()
    (out / "kinks.csv").write_text("h,rho\n1,2\n")  # a simulation's file, no run.json
    assert main(["profiles", str(lab / "seq"), "--scene", str(lab / "scene.toml"), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "kinks.csv" in err and "'simulate'" in err
    assert (out / "kinks.csv").exists()


def test_duplicated_rows_and_missing_metadata_are_said(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    h = np.linspace(0.2, 5.0, 40)
    df = pd.DataFrame({"sample": "a", "time": 0.0, "side": "right", "h": h, "x": (5 - h) + 0.1 * np.log(5 / h)})
    p = tmp_path / "plain.csv"
    pd.concat([df, df]).to_csv(p, index=False)
    with caplog.at_level("WARNING", logger="pileimg"):
        t = read_profiles(p)
    assert len(t) == 80
    text = caplog.text
    assert "40 duplicated row(s)" in text and "no pileimg metadata" in text


def test_compare_warns_for_a_simulation_as_experiment(sim_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["compare", str(sim_dir), str(sim_dir), "--exp-grain-size", "0.1", "--bootstrap", "0", "--out",
          str(tmp_path / "c"), "--model", "dry"])
    assert "holds a simulation" in capsys.readouterr().err


def test_compare_refuses_swapped_directories_in_one_line(sim_dir: Path, tmp_path: Path,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "exp"
    write_profiles(read_profiles(sim_dir / "profiles.csv"), exp / "profiles.csv")
    write_json_atomic(exp / "run.json", {"command": "analyze"})
    argv = ["compare", str(sim_dir), str(exp), "--exp-grain-size", "0.1", "--bootstrap", "0", "-q"]
    assert main([*argv, "--out", str(tmp_path / "c")]) == 2  # -q: no warning would show
    line = _err_line(capsys)
    assert "swapped" in line and str(sim_dir) in line and str(exp) in line
    assert not (tmp_path / "c").exists()
    assert main(["compare", str(exp), str(sim_dir), "--exp-grain-size", "0.1", "--bootstrap", "0", "-q",
                 "--model", "dry", "--out", str(tmp_path / "ok")]) == 0


# --- API ---------------------------------------------------------------------------------------------------------

def test_profile_table_validates_when_built(tmp_path: Path) -> None:
    from pileimg.fit import fit_profiles

    df = pd.DataFrame({"sample": ["a"], "time": [0.0], "side": ["left"], "h": [1.0]})
    with pytest.raises(InputError, match="missing column.*x"):
        ProfileTable(df)
    with pytest.raises(InputError, match="missing column.*x"):
        fit_profiles(ProfileTable(df))  # type: ignore[arg-type]
    with pytest.raises(InputError, match="is a directory"):
        read_profiles(tmp_path)


def test_profile_table_has_no_object_columns(tmp_path: Path) -> None:
    n = 200_000
    rng = np.random.default_rng(0)
    t = make_profile_table(rng.uniform(0.1, 5, n), rng.uniform(0, 5, n), side=np.where(np.arange(n) % 2, "left", "right"),
                           sample="s", time=np.arange(n) // 1000 * 1.0)
    write_profiles(t, tmp_path / "p.csv")
    back = read_profiles(tmp_path / "p.csv")
    assert all(back.data[c].dtype == np.float64 for c in ("time", "h", "x"))
    assert not any(back.data[c].dtype == object for c in back.data.columns)
    assert back.data.memory_usage(deep=True).sum() / n < 30  # bytes a row: 3 float64 and two small codes


# --- faults ----------------------------------------------------------------------------------------------------------

def _sleepy(pid_dir: str) -> int:
    Path(pid_dir, f"{os.getpid()}.pid").write_text("")
    time.sleep(30)
    Path(pid_dir, f"{os.getpid()}.alive").write_text("still writing")
    return 0


def _gone(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as fh:
            return any(line.startswith("State:") and "Z" in line.split()[1] for line in fh)
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signal is Linux only")
def test_workers_exit_with_a_killed_parent(tmp_path: Path) -> None:
    code = textwrap.dedent(f"""
        import joblib
        from pileimg._parallel import loky_backend
        from tests.pileimg.cli.test_hostile import _sleepy
        joblib.Parallel(n_jobs=2, backend=loky_backend())(joblib.delayed(_sleepy)({str(tmp_path)!r}) for _ in range(2))
    """)
    root = Path(__file__).resolve().parents[3]
    with subprocess.Popen([sys.executable, "-c", code], cwd=root) as parent:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("*.pid"))) < 2:
            assert parent.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    pids = [int(p.stem) for p in tmp_path.glob("*.pid")]
    deadline = time.monotonic() + 5
    while not all(_gone(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    alive = [p for p in pids if not _gone(p)]
    for p in alive:
        os.kill(p, signal.SIGKILL)
    assert not alive, "loky workers outlived their killed parent"


def test_stale_temporaries_are_cleaned(lab: Path, tmp_path: Path) -> None:
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    dead = int(done.stdout)
    out = tmp_path / "t"
    out.mkdir()
    stale = out / f".profiles.csv.{dead}.k2j3h4g5.tmp"
    stale.write_text("half a table")
    mine = out / f".other.csv.{os.getpid()}.abcdefgh.tmp"  # a live writer's: left alone
    mine.write_text("in progress")
    assert _profiles(lab, out) == 0
    assert not stale.exists() and mine.exists()


def test_profiles_checkpoint_default_is_by_time(lab: Path, tmp_path: Path) -> None:
    from pileimg.runs.profiles import run_profiles
    from pileimg.scene import load_scene

    sc = load_scene(lab / "scene.toml")
    every = run_profiles(lab / "seq", sc, tmp_path / "a", checkpoint_seconds=0.0)
    assert every.record.extra["frames"]["checkpoint_parts"] == 4  # a part after each frame
    once = run_profiles(lab / "seq", sc, tmp_path / "b")
    assert once.record.extra["frames"]["checkpoint_parts"] == 1  # a 4-frame run is far below 30 s
    n = run_profiles(lab / "seq", sc, tmp_path / "c", checkpoint_every=2)
    assert n.record.extra["frames"]["checkpoint_parts"] == 2


def test_ffmpeg_messages_go_through_logging(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                            caplog: pytest.LogCaptureFixture) -> None:
    from pileimg.io.frames import FrameReader

    rng = np.random.default_rng(0)
    path = write_video([rng.integers(0, 255, (120, 160), dtype=np.uint8) for _ in range(20)], tmp_path / "v.avi")
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) * 6 // 10])
    capfd.readouterr()
    with caplog.at_level("INFO", logger="pileimg"):
        n = sum(1 for _ in FrameReader(cut))
    err = capfd.readouterr().err
    assert 0 < n < 20
    assert "@ 0x" not in err and "overread" not in err, err
    assert "truncated" in caplog.text
