"""Generic CSV/Parquet reader: column maps, units, bad input."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from rtls_eval.exceptions import InputError, InputWarning
from rtls_eval.io import READERS, get_reader, read_positions
from rtls_eval.io.tabular import read_csv, read_parquet


def _write(tmp_path, text, name="p.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_units_and_column_map(tmp_path):
    p = _write(tmp_path, "ts,tag,xx,yy\n1734501537125000000,A,1500,-250\n"
                         "1734501537145000000,A,1510,-260\n")
    df, meta = read_csv(p, columns={"t_s": "ts", "id": "tag", "x_m": "xx", "y_m": "yy"},
                        time_unit="ns", length_unit="mm", system="uwb")
    assert df["t_s"].tolist() == [1734501537.125, 1734501537.145]
    np.testing.assert_allclose(df["x_m"], [1.5, 1.51])
    np.testing.assert_allclose(df["y_m"], [-0.25, -0.26])
    assert df["id"].tolist() == ["A", "A"] and df["system"].iloc[0] == "uwb"
    assert np.isnan(df["z_m"]).all()
    assert (meta.lines_read, meta.rows, dict(meta.skipped)) == (2, 2, {})


@pytest.mark.parametrize(("unit", "factor"), [("s", 1), ("ms", 1e-3), ("us", 1e-6)])
def test_time_units(tmp_path, unit, factor):
    p = _write(tmp_path, "t_s,x_m,y_m\n1000,1,2\n2000,1,2\n")
    df, _ = read_csv(p, time_unit=unit)
    np.testing.assert_allclose(df["t_s"], np.array([1000, 2000]) * factor)


def test_cm_and_default_id(tmp_path):
    p = _write(tmp_path, "t_s,x_m,y_m\n1,150,20\n", name="rig.csv")
    df, _ = read_csv(p, length_unit="cm")
    assert df["x_m"].iloc[0] == pytest.approx(1.5)
    assert df["id"].iloc[0] == "rig"
    df, _ = read_csv(p, source_name="src")
    assert df["id"].iloc[0] == "src"


def test_parquet_round_trip(tmp_path):
    raw = pd.DataFrame({"t": [2.0, 1.0], "x": [1.0, 2.0], "y": [3.0, 4.0]})
    raw.to_parquet(tmp_path / "p.parquet")
    with pytest.warns(InputWarning, match="not monotonic"):
        df, meta = read_parquet(tmp_path / "p.parquet", columns={"t_s": "t", "x_m": "x",
                                                                  "y_m": "y"})
    assert df["t_s"].tolist() == [1.0, 2.0] and df["x_m"].tolist() == [2.0, 1.0]
    assert meta.format == "parquet" and meta.notes


def test_missing_column_names_it(tmp_path):
    p = _write(tmp_path, "time,x,y\n1,2,3\n")
    with pytest.raises(InputError, match="t_s") as ei:
        read_csv(p, columns={"t_s": "timestamp", "x_m": "x", "y_m": "y"})
    assert ei.value.path == str(p)
    with pytest.raises(InputError, match="no column for t_s"):
        read_csv(p)


def test_unknown_canonical_name_in_map(tmp_path):
    p = _write(tmp_path, "t,x,y\n1,2,3\n")
    with pytest.raises(InputError, match="unknown canonical column 'xx_m'"):
        read_csv(p, columns={"t_s": "t", "xx_m": "x", "y_m": "y"})


def test_non_numeric_names_line_and_field(tmp_path):
    p = _write(tmp_path, "t_s,x_m,y_m\n1,2,3\n2,2,3\n3,abc,3\n")
    with pytest.raises(InputError, match=r"p\.csv:4.*field 'x_m'.*'abc'") as ei:
        read_csv(p)
    assert (ei.value.line, ei.value.field) == (4, "x_m")


def test_nan_positions_counted_not_dropped_silently(tmp_path):
    p = _write(tmp_path, "t_s,x_m,y_m\n1,2,3\n2,,3\n3,1,\n4,1,1\n,1,1\n")
    with pytest.warns(InputWarning, match="first on line 3"):
        df, meta = read_csv(p)
    assert len(df) == 2
    assert dict(meta.skipped) == {"nan_time": 1, "nan_position": 2}
    assert meta.lines_read - meta.rows == sum(meta.skipped.values())


def test_duplicate_rows_dropped_and_counted_same_times_kept(tmp_path):
    p = _write(tmp_path, "t_s,id,x_m,y_m\n1,a,2,3\n1,a,2,3\n1,b,2,3\n1,a,2,4\n2,a,1,1\n")
    with pytest.warns(InputWarning, match="repeating an earlier row exactly"):
        df, meta = read_csv(p)
    assert len(df) == 4 and meta.skipped == {"duplicate": 1}  # the exact repeat only
    assert meta.lines_read - meta.rows == sum(meta.skipped.values())
    assert any("1 duplicate timestamp(s) within one id kept" in n for n in meta.notes)


def test_bad_units_and_formats(tmp_path):
    p = _write(tmp_path, "t_s,x_m,y_m\n1,2,3\n")
    with pytest.raises(InputError, match="unknown length unit 'inch'; allowed: m, cm, mm"):
        read_csv(p, length_unit="inch")
    with pytest.raises(InputError, match="unknown time unit 'min'"):
        read_csv(p, time_unit="min")
    with pytest.raises(InputError, match=r"unknown format 'xml'; allowed: .*csv"):
        get_reader("xml")


def test_missing_and_empty_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_csv(tmp_path / "nope.csv")
    with pytest.raises(InputError, match="empty"):
        read_csv(_write(tmp_path, ""))


def test_registry_dispatch(tmp_path):
    p = _write(tmp_path, "t_s,x_m,y_m\n1,2,3\n")
    assert {"csv", "parquet"} <= set(READERS)
    df, meta = read_positions("csv", str(p), system="cv")
    assert df["system"].iloc[0] == "cv" and meta.format == "csv"


def test_parquet_date_times_become_unix_seconds(tmp_path):
    t = pd.to_datetime([1_700_000_000.25, 1_700_000_001.5], unit="s")
    naive = tmp_path / "naive.parquet"
    pd.DataFrame({"t_s": t, "x_m": [1.0, 2.0], "y_m": [0.0, 0.0]}).to_parquet(naive)
    with pytest.warns(InputWarning, match="without a time zone; read as UTC"):
        df, _ = read_parquet(naive)
    np.testing.assert_allclose(df["t_s"], [1_700_000_000.25, 1_700_000_001.5], rtol=0,
                               atol=1e-6)
    aware = tmp_path / "aware.parquet"
    pd.DataFrame({"t_s": t.tz_localize("UTC").tz_convert("Europe/Copenhagen"),
                  "x_m": [1.0, 2.0], "y_m": [0.0, 0.0]}).to_parquet(aware)
    df, _ = read_parquet(aware)
    np.testing.assert_allclose(df["t_s"], [1_700_000_000.25, 1_700_000_001.5], rtol=0,
                               atol=1e-6)
    with pytest.raises(InputError, match="carries its own unit"):
        read_parquet(aware, time_unit="ms")


@pytest.mark.parametrize("categorical", [True, False])
def test_repeated_rows_and_times_are_pandas_duplicated(categorical):
    """On time-sorted frames, the exact repeats and the repeated (id, time) pairs are
    pandas' ``duplicated`` over the whole frame (categorical ids with unused and missing
    values, and plain ones), though only rows sharing a time (and an id) are examined."""
    from rtls_eval.io.tabular import duplicate_rows, duplicate_times

    rng = np.random.default_rng(int(categorical))
    seen = 0
    for _ in range(150):
        n = int(rng.integers(2, 300))
        ids = rng.choice(["a", "b", "c", None], n)
        df = pd.DataFrame({
            "t_s": np.sort(rng.integers(0, max(1, n // 3), n) * 0.04),
            "id": (pd.Categorical(ids, categories=["zz", "a", "b", "c"]) if categorical
                   else pd.Series(ids, dtype=object)),
            "camera": pd.Categorical(rng.choice(["c1", "c2"], n)),
            "x_m": rng.integers(0, 3, n) * 1.0, "y_m": rng.integers(0, 2, n) * 1.0,
            "z_m": np.nan})
        want = df.duplicated(["id", "camera", "t_s", "x_m", "y_m", "z_m"]).to_numpy()
        assert np.array_equal(duplicate_rows(df), want)
        assert duplicate_times(df) == int(df.duplicated(["id", "t_s"]).sum())
        seen += int(want.sum())
    assert seen > 50


def test_a_consumed_raw_table_gives_the_same_positions_and_loses_its_coordinates(tmp_path):
    """to_positions(consume=True) (what the readers pass for their own raw table) removes
    each raw coordinate column once converted; the positions are the same as without."""
    from rtls_eval.io.tabular import to_positions

    raw = pd.DataFrame({"ts": [0.0, 0.1, 0.2], "tag": ["a", "a", "b"],
                        "x": np.array([1000, 2500, -3], dtype=np.int64),
                        "y": np.array([7, 8, 9], dtype=np.int64),
                        "z": np.array([1, 2, 3], dtype=np.int64), "extra": [1, 2, 3]})
    cols = {"t_s": "ts", "id": "tag", "x_m": "x", "y_m": "y", "z_m": "z"}
    kw = {"path": tmp_path / "p.parquet", "fmt": "parquet", "columns": cols,
          "length_unit": "mm", "system": "uwb"}
    want, meta = to_positions(raw.copy(), **kw)
    handed = raw.copy()
    got, meta2 = to_positions(handed, consume=True, **kw)
    pd.testing.assert_frame_equal(got, want)
    assert meta2 == meta
    assert list(handed.columns) == ["ts", "tag", "extra"]
    np.testing.assert_array_equal(got["x_m"], [1.0, 2.5, -0.003])


def test_parquet_reads_only_the_mapped_columns(tmp_path, monkeypatch):
    """A Parquet export with columns the map does not name: only the mapped ones are read
    from the file (pyarrow is asked for them), and the positions are the same; a mapped
    column the file lacks is still named with the file's columns."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = 50
    rng = np.random.default_rng(0)
    p = tmp_path / "export.parquet"
    pq.write_table(pa.table({"ts": np.arange(n) * 0.02, "tag": ["7"] * n,
                             "x": rng.integers(0, 9000, n), "y": rng.integers(0, 9000, n),
                             "image": [b"\0" * 1000] * n, "note": ["n"] * n}), p)
    asked = []
    real = pq.read_table
    monkeypatch.setattr(pq, "read_table",
                        lambda *a, **k: asked.append(k.get("columns")) or real(*a, **k))
    cols = {"t_s": "ts", "id": "tag", "x_m": "x", "y_m": "y"}
    df, meta = read_parquet(p, columns=cols, length_unit="mm", system="uwb")
    assert asked == [["ts", "tag", "x", "y"]]
    assert meta.rows == n and list(df["id"].astype(str).unique()) == ["7"]
    lean = tmp_path / "lean.parquet"  # the same export without the other columns
    pq.write_table(real(p).select(["ts", "tag", "x", "y"]), lean)
    pd.testing.assert_frame_equal(df, read_parquet(lean, columns=cols, length_unit="mm",
                                                   system="uwb")[0])
    with pytest.raises(InputError, match=r"'depth'.*file columns: ts, tag, x, y, image"):
        read_parquet(p, columns={**cols, "z_m": "depth"})


def _row_group_cases():
    """(name, table, row groups read one at a time?) for the Parquet row-group reader."""
    import pyarrow as pa

    n = 50
    rng = np.random.default_rng(4)
    x = rng.normal(size=n)
    x[[3, 31]] = np.nan
    text = pa.array([None if k % 9 == 4 else f"t{k // 20}" for k in range(n)])
    base = {"t": np.arange(n) * 0.02, "x": pa.array(x, from_pandas=True),
            "mm": rng.integers(-9000, 9000, n), "q": rng.integers(0, 255, n).astype(np.uint8),
            "f32": rng.normal(size=n).astype(np.float32), "tag": text}
    frame = pd.DataFrame({"t": base["t"], "mm": base["mm"], "tag": text.to_pylist()})
    nullable = frame.astype({"mm": "Int64"})
    attributed = frame.copy()
    attributed.attrs["site"] = "lab"
    yield "numbers and text", pa.table(base), True
    yield "from pandas, default index", pa.Table.from_pandas(frame), True
    yield "from pandas, no index", pa.Table.from_pandas(frame, preserve_index=False), True
    with_null = pa.array([None, *base["mm"][1:].tolist()], pa.int64())
    yield "an integer null", pa.table({**base, "mm": with_null}), False
    yield "booleans", pa.table({**base, "ok": rng.random(n) < 0.5}), False
    yield "timestamps", pa.table({**base, "ts": pa.array(
        (np.arange(n) * 10**9).astype("datetime64[ns]"))}), False
    yield "an index from 5", pa.Table.from_pandas(frame.set_axis(range(5, 5 + n))), False
    yield "nullable Int64", pa.Table.from_pandas(nullable, preserve_index=False), False
    yield "attributes", pa.Table.from_pandas(attributed, preserve_index=False), False


@pytest.mark.parametrize("case", list(_row_group_cases()), ids=lambda c: c[0])
@pytest.mark.parametrize("select", [None, ["t", "tag"]])
def test_a_parquet_file_read_by_row_groups_gives_to_pandas_frame(tmp_path, monkeypatch,
                                                                 case, select):
    """Parquet sources of several row groups are read a group at a time into numpy
    columns (Arrow then holds one group, not the table beside its conversion): the frame
    equals pyarrow's to_pandas of the whole table (values, dtypes, categories in pyarrow's
    order of the groups' dictionaries, NaN for float nulls). Files that to_pandas would
    turn into something else (integer nulls, booleans, times, an index or attributes
    pandas restores) are read whole as before."""
    import pyarrow.parquet as pq

    from rtls_eval.io import tabular

    _, table, by_groups = case
    p = tmp_path / "f.parquet"
    pq.write_table(table, p, row_group_size=7)  # 8 groups; the text's dictionaries differ
    calls = []
    real = tabular._read_row_groups
    monkeypatch.setattr(tabular, "_read_row_groups",
                        lambda *a: calls.append(1) or real(*a))
    names = None if select is None else [c for c in select if c in table.column_names]
    got = tabular._read_parquet_table(p, None if select is None else lambda cols: names)
    strings = [f.name for f in table.schema if str(f.type) in ("string", "large_string")
               and (names is None or f.name in names)]
    want = pq.read_table(p, columns=names, read_dictionary=strings or None).to_pandas(
        split_blocks=True)
    pd.testing.assert_frame_equal(got, want, check_exact=True)
    assert list(got.attrs.items()) == list(want.attrs.items())
    # a column that keeps a file whole counts only when it is read
    assert bool(calls) == (by_groups or (select is not None and case[0] in (
        "an integer null", "booleans", "timestamps", "nullable Int64")))
