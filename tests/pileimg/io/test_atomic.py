"""Atomic writes: flushed to disk before the rename, one implementation in the package."""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

import pileimg
from pileimg.io import atomic
from pileimg.io.atomic import atomic_path, is_stale_temp, write_text_atomic


def test_the_file_is_synced_before_the_rename_and_the_directory_after(tmp_path, monkeypatch):
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", "dir" if os.path.isdir(f"/proc/self/fd/{fd}") else "file"))
        real_fsync(fd)

    def replace(src, dst) -> None:
        events.append(("replace", Path(dst).name))
        real_replace(src, dst)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    monkeypatch.setattr(atomic.os, "replace", replace)
    write_text_atomic(tmp_path / "a.txt", "content")
    assert events == [("fsync", "file"), ("replace", "a.txt"), ("fsync", "dir")]
    assert (tmp_path / "a.txt").read_text() == "content"


def test_written_through_any_library_the_data_is_synced(tmp_path, monkeypatch):
    sizes = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        sizes.append(os.fstat(fd).st_size)
        real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    with atomic_path(tmp_path / "x.txt") as tmp:
        np.savetxt(tmp, np.arange(100.0))  # numpy opens and closes the file itself
    assert sizes[0] == (tmp_path / "x.txt").stat().st_size > 800


def test_a_kept_suffix_is_still_a_recognised_temporary(tmp_path):
    with atomic_path(tmp_path / "heap.avi", keep_suffix=True) as tmp:
        assert tmp.name.startswith(".heap.avi.") and tmp.name.endswith(".tmp.avi")
        tmp.write_bytes(b"x")
        dead = tmp.with_name(tmp.name.replace(f".{os.getpid()}.", ".999999999."))
    assert not is_stale_temp(tmp) and is_stale_temp(dead)  # the writer's pid decides
    assert [p.name for p in tmp_path.iterdir()] == ["heap.avi"]


def test_one_atomic_write_implementation_in_the_package():
    # every file output goes through pileimg.io.atomic (fsync, then rename); pileimg.io.outdir
    # only moves whole staged outputs that were written that way, and probes writability
    root = Path(pileimg.__file__).parent
    users = {p.relative_to(root).as_posix() for p in root.rglob("*.py")
             if re.search(r"os\.replace\(|os\.rename\(|\.rename\(|mkstemp\(|NamedTemporaryFile\(", p.read_text())}
    assert users <= {"io/atomic.py", "io/outdir.py"}
