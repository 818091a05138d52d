"""Profile table: construction, validation and CSV/Parquet round trips."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg.errors import InputError
from pileimg.io.tables import read_profiles, read_table, write_profiles
from pileimg.profiles import COLUMNS, ProfileTable, make_profile_table, validate_profile_frame


def _table(n: int = 50) -> ProfileTable:
    h = np.linspace(0.1, 5.0, n)
    return make_profile_table(
        np.concatenate([h, h]),
        np.concatenate([10 - h, 10 - h]),
        side=np.array(["left"] * n + ["right"] * n),
        sample="s1",
        time=3.5,
        units="cm",
        meta={"source": "test"},
    )


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_keeps_values_and_metadata(tmp_path, suffix):
    table = _table()
    path = write_profiles(table, tmp_path / f"p{suffix}")
    back = read_profiles(path)
    pd.testing.assert_frame_equal(back.data, table.data)
    assert back.meta == table.meta
    assert back.units == {"h": "cm", "x": "cm", "time": "s"}
    assert back.n_profiles == 2


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(min_value=-1e12, max_value=1e12, allow_nan=False), min_size=1, max_size=30))
def test_csv_round_trip_is_exact_for_any_float(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("t") / "p.csv"
    x = np.array(values)
    table = make_profile_table(np.abs(x) + 1.0, x, units="lattice")
    back = read_profiles(write_profiles(table, path))
    np.testing.assert_array_equal(back.data["x"].to_numpy(), x)


def test_groups_and_select():
    table = _table(10)
    keys = [k for k, _ in table.groups()]
    assert keys == [("s1", 3.5, "left"), ("s1", 3.5, "right")]
    assert len(table.select(side="right")) == 10
    with pytest.raises(InputError, match="unknown profile column"):
        table.select(colour="red")


def test_missing_column_is_named():
    df = pd.DataFrame({"sample": ["a"], "time": [0.0], "side": ["left"], "h": [1.0]})
    with pytest.raises(InputError, match="missing column.*x"):
        validate_profile_frame(df)


@pytest.mark.parametrize("bad", [np.nan, np.inf, "abc"])
def test_non_finite_values_are_refused(bad):
    df = pd.DataFrame({"sample": ["a", "a"], "time": [0.0, 0.0], "side": ["left"] * 2, "h": [1.0, bad], "x": [1.0, 2.0]})
    with pytest.raises(InputError, match="column 'h'"):
        validate_profile_frame(df)


def test_bad_side_is_refused():
    df = pd.DataFrame({"sample": ["a"], "time": [0.0], "side": ["top"], "h": [1.0], "x": [1.0]})
    with pytest.raises(InputError, match="side must be"):
        validate_profile_frame(df)


def test_not_a_table_file(tmp_path):
    binary = tmp_path / "p.parquet"
    binary.write_bytes(b"\x00\x01garbage")
    with pytest.raises(InputError, match="not a readable PARQUET table"):
        read_table(binary)
    sheet = tmp_path / "p.xlsx"
    sheet.write_text("x")
    with pytest.raises(InputError, match="unknown table format"):
        read_table(sheet)
    text = tmp_path / "p.csv"
    text.write_bytes(b"\xff\xfe\x00binary")
    with pytest.raises(InputError, match="not a readable CSV table"):
        read_table(text)
    with pytest.raises(InputError, match="no such file"):
        read_table(tmp_path / "missing.csv")


def test_columns_constant():
    assert COLUMNS == ("sample", "time", "side", "h", "x")


def test_profile_labels_are_exact_for_large_step_counts():
    from pileimg.profiles import profile_labels

    table = make_profile_table(np.ones(3), np.ones(3), time=np.array([1234567.0, 1234568.0, 0.25]), sample="s")
    assert list(profile_labels(table.data)) == ["s/1234567/right", "s/1234568/right", "s/0.25/right"]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["a", "b"]), st.sampled_from([0.0, 1.5]), st.sampled_from(["left", "right"]),
                          st.sampled_from([0.5, 1.0, -0.0, 0.0]), st.sampled_from([2.0, 3.0])), min_size=0, max_size=30))
def test_duplicate_count_equals_pandas(rows):
    """The hashed count of repeated rows is the exact count (collisions are checked)."""
    from pileimg.io.tables import count_duplicate_rows

    df = validate_profile_frame(pd.DataFrame(rows, columns=list(COLUMNS)))
    assert count_duplicate_rows(df) == int(df.duplicated().sum())


def test_typed_csv_read_falls_back_to_name_the_bad_column(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text("sample,time,side,h,x,extra\na,0,left,1.0,2.0,z\na,0,left,oops,2.0,z\n")
    with pytest.raises(InputError, match="column 'h' has 1 non-numeric"):
        read_profiles(p)
    df, _ = read_table(p, columns=["h", "x"])
    assert list(df.columns) == ["h", "x"]  # only the columns asked for


# --- plain CSV with a metadata sidecar (and the older form with a "# pileimg-meta:" first line) -------------------

def test_written_csv_is_plain_with_its_metadata_in_a_sidecar(tmp_path):
    import json

    from pileimg.io.tables import meta_path

    table = _table(5)
    path = write_profiles(table, tmp_path / "profiles.csv")
    plain = pd.read_csv(path)  # what any tool does: the first line is the header
    assert list(plain.columns) == list(COLUMNS) and len(plain) == 10
    np.testing.assert_array_equal(plain["x"].to_numpy(), table.data["x"].to_numpy())
    assert meta_path(path) == tmp_path / "profiles.meta.json"
    assert json.loads(meta_path(path).read_text()) == table.meta
    assert not path.read_text().startswith("#")


def test_old_form_with_a_comment_line_still_loads(tmp_path):
    p = tmp_path / "old.csv"
    p.write_text('# pileimg-meta: {"sample": "s1", "units": {"h": "cm", "x": "cm"}}\n'
                 "sample,time,side,h,x\ns1,0,left,1.0,2.0\ns1,0,left,2.0,1.0\n")
    back = read_profiles(p)
    assert back.meta == {"sample": "s1", "units": {"h": "cm", "x": "cm"}}
    assert back.data["h"].tolist() == [1.0, 2.0] and len(back) == 2
    df, meta = read_table(p)
    assert list(df.columns) == list(COLUMNS) and meta["sample"] == "s1"


def test_old_form_line_wins_over_a_sidecar(tmp_path):
    # the comment line is inside the file, so it cannot be stale; a sidecar beside it can
    p = tmp_path / "t.csv"
    p.write_text('# pileimg-meta: {"k": "line"}\na\n1\n')
    (tmp_path / "t.meta.json").write_text('{"k": "sidecar"}')
    assert read_table(p)[1] == {"k": "line"}


def test_plain_csv_without_sidecar_warns_units_unknown(tmp_path, caplog):
    p = tmp_path / "bare.csv"
    p.write_text("sample,time,side,h,x\ns,0,right,1.0,2.0\n")
    with caplog.at_level("WARNING", logger="pileimg"):
        back = read_profiles(p)
    assert back.meta == {} and "no pileimg metadata (units unknown)" in caplog.text


def test_sidecar_round_trip_and_no_warning(tmp_path, caplog):
    table = make_profile_table(np.array([1.0, 2.0]), np.array([3.0, 4.0]), units="lattice",
                               meta={"nested": {"a": [1, 2.5, None]}, "text": "é"})
    p = write_profiles(table, tmp_path / "p.csv")
    with caplog.at_level("WARNING", logger="pileimg"):
        back = read_profiles(p)
    assert back.meta == table.meta and "no pileimg metadata" not in caplog.text


@pytest.mark.parametrize("text, match", [("{not json", "not valid JSON"), ("[1, 2]", "must be a JSON object")])
def test_bad_sidecar_is_one_error_naming_it(tmp_path, text, match):
    p = tmp_path / "p.csv"
    p.write_text("sample,time,side,h,x\ns,0,right,1.0,2.0\n")
    (tmp_path / "p.meta.json").write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_profiles(p)
    assert str(tmp_path / "p.meta.json") in str(info.value)


def test_table_without_metadata_gets_no_sidecar_and_drops_a_stale_one(tmp_path):
    from pileimg.io.tables import write_table

    p = write_table(pd.DataFrame({"a": [1]}), tmp_path / "t.csv", meta={"k": 1})
    assert (tmp_path / "t.meta.json").is_file()
    write_table(pd.DataFrame({"a": [2]}), p)  # the same name, now without metadata
    assert sorted(q.name for q in tmp_path.iterdir()) == ["t.csv"]
    assert read_table(p)[1] == {}


def test_chunked_writer_writes_plain_csv_and_sidecar_atomically(tmp_path):
    from pileimg.io.tables import CsvTableWriter

    with CsvTableWriter(tmp_path / "a.csv", columns=["frame", "y"], meta={"units": {"y": "px"}}) as w:
        w.write(pd.DataFrame({"y": [1.5, 2.0], "frame": [0, 1]}))
    assert (tmp_path / "a.csv").read_text().splitlines()[0] == "frame,y"
    assert read_table(tmp_path / "a.csv")[1] == {"units": {"y": "px"}}
    with pytest.raises(RuntimeError):
        with CsvTableWriter(tmp_path / "a.csv", columns=["frame", "y"], meta={"units": {"y": "cm"}}) as w:
            w.write(pd.DataFrame({"y": [9.0], "frame": [9]}))
            raise RuntimeError("crash")
    assert read_table(tmp_path / "a.csv")[1] == {"units": {"y": "px"}}  # neither file replaced
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.csv", "a.meta.json"]  # no temporaries


# --- the fast CSV formatter and the resumable writer ---------------------------------------------------------------

def test_csv_rows_write_what_pandas_writes():
    from pileimg.io.tables import csv_rows

    rng = np.random.default_rng(0)
    n = 500
    df = pd.DataFrame({
        "frame": np.repeat(np.arange(5), 100), "y": np.where(rng.random(n) < 0.2, np.nan, rng.normal(300, 50, n)),
        "whole": np.repeat(np.arange(5.0), 100), "neg": -np.repeat(np.arange(5.0), 100), "ok": rng.random(n) < 0.5,
        "side": pd.Categorical(rng.choice(["left", "right"], n)), "status": rng.choice(["ok", "skipped"], n),
        "valid": rng.integers(0, 2, n).astype(np.int8),
    })
    assert csv_rows(df).decode() == df.to_csv(index=False, header=False, lineterminator="\n")
    # strings that need quotes, NaN in text columns: pandas writes those
    odd = pd.DataFrame({"reason": ["no heap (a, b)", 'say "x"', np.nan], "v": [1.5, 2.0, 3.25]})
    assert csv_rows(odd).decode() == odd.to_csv(index=False, header=False, lineterminator="\n")
    assert csv_rows(df.iloc[:0]) == b""


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=False, width=64),
                          st.integers(-10**6, 10**6).map(float)), min_size=1, max_size=40))
def test_csv_rows_read_back_to_the_same_floats(values):
    import io

    from pileimg.io.tables import csv_rows

    x = np.array(values, dtype=np.float64)
    df = pd.DataFrame({"k": np.arange(x.size), "x": x})
    back = pd.read_csv(io.BytesIO(b"k,x\n" + csv_rows(df)))
    assert back["x"].dtype == np.float64  # whole numbers keep their ".0": no integer column
    np.testing.assert_array_equal(back["x"].to_numpy(), x)


def test_append_writer_resumes_at_the_recorded_size_and_commits(tmp_path):
    from pileimg.io.tables import CsvAppendWriter, meta_path

    work = tmp_path / ".partial" / "t.csv"
    work.parent.mkdir()
    w = CsvAppendWriter(work, columns=["frame", "y"])
    w.write(pd.DataFrame({"frame": [0, 1], "y": [0.5, 1.5]}))
    size = w.size()
    w.write(pd.DataFrame({"frame": [2], "y": [2.5]}))  # after the checkpoint: to be dropped
    w.close()
    w = CsvAppendWriter(work, columns=["frame", "y"], resume_size=size)
    w.write(pd.DataFrame({"frame": [2], "y": [9.5]}))
    path = w.commit(tmp_path / "t.csv", meta={"units": {"y": "px"}})
    df, meta = read_table(path)
    assert df["frame"].tolist() == [0, 1, 2] and df["y"].tolist() == [0.5, 1.5, 9.5]
    assert meta == {"units": {"y": "px"}} and meta_path(path).is_file() and not work.exists()
    with pytest.raises(InputError, match="missing"):
        CsvAppendWriter(work, columns=["frame", "y"], resume_size=5)
    other = tmp_path / "o.csv"
    other.write_text("a,b\n1,2\n")
    with pytest.raises(InputError, match="damaged"):
        CsvAppendWriter(other, columns=["frame", "y"], resume_size=8)
    with pytest.raises(InputError, match="damaged"):
        CsvAppendWriter(other, columns=["a", "b"], resume_size=100)  # shorter than the checkpoint says
