"""Checks of an output directory's layout shared by the command tests."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from pileimg.io.tables import meta_path, read_table


def assert_plain_csvs_with_sidecars(out: Path, *, expected: set[str]) -> None:
    """Every CSV in *out* reads as a plain CSV (header first) and its metadata is its sidecar's."""
    names = {p.name for p in out.iterdir()}
    assert expected <= names, expected - names
    manifest = json.loads((out / ".pileimg" / "manifest.json").read_text())["outputs"]
    for p in sorted(out.glob("*.csv")):
        df, meta = read_table(p)
        assert list(pd.read_csv(p, nrows=0).columns) == list(df.columns), p.name
        side = meta_path(p)
        assert (json.loads(side.read_text()) if side.exists() else {}) == meta, p.name
        assert p.name in manifest and (not side.exists() or side.name in manifest)
