"""Data as users have it (issue 17): CSV dialects, date-times and time zones, duplicate
timestamps, TUM files. Every expected time is computed independently with datetime and
zoneinfo."""

from __future__ import annotations

import datetime as dt
import warnings
from zoneinfo import ZoneInfo

import numpy as np
import pytest

from rtls_eval.exceptions import InputError, InputWarning
from rtls_eval.io.groundtruth import read_trajectory
from rtls_eval.io.tabular import read_csv
from rtls_eval.io.tum import read_tum, read_tum_table, tum_lines

COLS = {"t_s": "time", "id": "tag", "x_m": "x", "y_m": "y"}


def utc(text: str, zone: str) -> float:
    """UNIX seconds of a naive local time in ``zone`` (the reference computation)."""
    return dt.datetime.fromisoformat(text).replace(tzinfo=ZoneInfo(zone)).timestamp()


def test_semicolon_decimal_comma_bom_and_an_unnamed_index_are_read(tmp_path):
    p = tmp_path / "pozyx_camera.csv"
    p.write_bytes("\ufeff;time;tag;x;y\n0;10,5;a;1,25;2,5\n1;11,0;a;1,5;2,75\n"
                  .encode("utf-8"))
    df, meta = read_csv(p, columns=COLS, decimal=",")
    assert df["t_s"].tolist() == [10.5, 11.0] and df["x_m"].tolist() == [1.25, 1.5]
    assert meta.details["dialect"]["delimiter"] == ";" and meta.details["dialect"]["sniffed"]
    assert any("delimiter ';'" in n for n in meta.notes)


@pytest.mark.parametrize(("text", "delimiter"), [
    ("time\ttag\tx\ty\n1\ta\t0.5\t1\n2\ta\t0.6\t1\n", "tab"),
    ("time   tag  x    y\n1      a    0.5  1\n2      a    0.6  1\n", "whitespace"),
    ("time,tag,x,y\n1,a,0.5,1\n2,a,0.6,1\n", ","),
])
def test_the_delimiter_is_sniffed(tmp_path, text, delimiter):
    p = tmp_path / "d.csv"
    p.write_text(text)
    df, meta = read_csv(p, columns=COLS)
    assert df["x_m"].tolist() == [0.5, 0.6] and meta.details["dialect"]["delimiter"] == delimiter


def test_a_preamble_and_comment_lines_keep_the_files_own_line_numbers(tmp_path):
    p = tmp_path / "export.csv"
    p.write_text("Exported by Tracker 2.1\nsite: hall 3\ntime,tag,x,y\n# calibration A\n"
                 "1,a,0.5,1\n\n# pause\n2,a,oops,1\n")
    with pytest.raises(InputError, match="non-numeric value 'oops'") as ei:
        read_csv(p, columns=COLS, skiprows=2, comment="#")
    assert ei.value.line == 8 and ei.value.field == "x"
    df, _ = read_csv(_fixed(p), columns=COLS, skiprows=2,
                     comment="#")
    assert df["t_s"].tolist() == [1.0, 2.0]


def _fixed(p):
    q = p.with_name("ok.csv")
    q.write_text(p.read_text().replace("oops", "0.7"))
    return q


def test_local_date_times_in_a_named_zone(tmp_path):
    p = tmp_path / "walk.csv"
    p.write_text("time,tag,x,y\n2022-08-15 9:42:22.968,a,0,0\n2022-08-15 09:42:23.018,a,1,0\n")
    df, _ = read_csv(p, columns=COLS, timezone="Europe/Copenhagen")
    want = [utc("2022-08-15 09:42:22.968", "Europe/Copenhagen"),
            utc("2022-08-15 09:42:23.018", "Europe/Copenhagen")]
    np.testing.assert_allclose(df["t_s"], want, rtol=0, atol=1e-6)
    # no zone: UTC, said
    with pytest.warns(InputWarning, match="without a time zone; read as UTC"):
        df, _ = read_csv(p, columns=COLS)
    assert df["t_s"].iloc[1] == pytest.approx(
        dt.datetime(2022, 8, 15, 9, 42, 23, 18000, tzinfo=dt.UTC).timestamp(), abs=1e-6)


def test_dst_transitions(tmp_path):
    # clocks go back at 03:00 CEST on 2024-10-27: 02:00-03:00 happens twice, in row order
    rows = ["2024-10-27 01:50:00", "2024-10-27 02:30:00", "2024-10-27 02:50:00",
            "2024-10-27 02:10:00", "2024-10-27 02:40:00", "2024-10-27 03:10:00"]
    p = tmp_path / "autumn.csv"
    p.write_text("time,tag,x,y\n" + "".join(f"{r},a,{i},0\n" for i, r in enumerate(rows)))
    df, _ = read_csv(p, columns=COLS, timezone="Europe/Copenhagen")
    z = ZoneInfo("Europe/Copenhagen")
    want = [dt.datetime.fromisoformat(r).replace(tzinfo=z, fold=k).timestamp()
            for r, k in zip(rows, [0, 0, 0, 1, 1, 0], strict=True)]
    np.testing.assert_allclose(df["t_s"], want, atol=1e-6)
    assert np.all(np.diff(df["t_s"]) > 0)  # one monotonic walk through the repeated hour
    # clocks go forward at 02:00 on 2024-03-31: 02:30 does not exist
    q = tmp_path / "spring.csv"
    q.write_text("time,tag,x,y\n2024-03-31 01:50:00,a,0,0\n2024-03-31 02:30:00,a,1,0\n")
    with pytest.raises(InputError, match="does not exist in Europe/Copenhagen") as ei:
        read_csv(q, columns=COLS, timezone="Europe/Copenhagen")
    assert ei.value.line == 3


def test_offsets_formats_and_their_refusals(tmp_path):
    p = tmp_path / "iso.csv"
    p.write_text("time,tag,x,y\n2019-05-16T10:24:06.577+02:00,a,0,0\n"
                 "2019-05-16T08:24:07.000Z,a,1,0\n")
    with pytest.raises(InputError, match=r"different UTC offsets .*\+02:00 and Z") as ei:
        read_csv(p, columns=COLS)
    assert ei.value.line == 3
    p.write_text("time,tag,x,y\n2019-05-16T10:24:06.577+02:00,a,0,0\n")
    df, _ = read_csv(p, columns=COLS, timezone="Asia/Tokyo")  # the offset wins
    assert df["t_s"].iloc[0] == pytest.approx(
        dt.datetime(2019, 5, 16, 8, 24, 6, 577000, tzinfo=dt.UTC).timestamp(), abs=1e-6)
    q = tmp_path / "eu.csv"
    q.write_text("time;tag;x;y\n16/05/2019 10:24:06.577;a;0;0\n16/05/2019 10:24:07.100;a;1;0\n"
                 "2019-05-16 10:24:08;a;2;0\n")
    with pytest.raises(InputError, match=r"'2019-05-16 10:24:08' is not a date-time in "
                                         r"time_format '%d/%m/%Y %H:%M:%S.%f'") as ei:
        read_csv(q, columns=COLS, time_format="%d/%m/%Y %H:%M:%S.%f", timezone="UTC")
    assert ei.value.line == 4
    with pytest.raises(InputError, match="unknown timezone 'Europe/Atlantis'"):
        read_csv(q, columns=COLS, timezone="Europe/Atlantis")
    with pytest.raises(InputError, match="a date-time column carries its own unit"):
        read_csv(p, columns=COLS, time_unit="ms")


DUPS = "time,tag,x,y\n1,a,0,0\n2,a,1,0\n2,a,3,0\n2,b,9,9\n3,a,2,0\n"


@pytest.mark.parametrize(("policy", "x_at_2"), [("mean", 2.0), ("first", 1.0), ("last", 3.0)])
def test_duplicate_timestamps_of_positions(tmp_path, policy, x_at_2):
    p = tmp_path / "d.csv"
    p.write_text(DUPS)
    df, meta = read_csv(p, columns=COLS, duplicates=policy)
    a = df[df["id"] == "a"]
    assert a["t_s"].tolist() == [1.0, 2.0, 3.0] and a["x_m"].tolist()[1] == x_at_2
    assert meta.skipped == {"duplicate_time": 1} and meta.lines_read - meta.rows == 1
    assert df[df["id"] == "b"]["x_m"].tolist() == [9.0]  # another id at the same time


def test_duplicate_timestamps_kept_or_refused(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text(DUPS)
    df, meta = read_csv(p, columns=COLS)
    assert len(df) == 5 and any("duplicate timestamp" in n for n in meta.notes)
    with pytest.raises(InputError, match='choose duplicates = "mean"') as ei:
        read_csv(p, columns=COLS, duplicates="error")
    assert ei.value.field == "duplicates"
    with pytest.raises(InputError, match="duplicates must be one of"):
        read_csv(p, columns=COLS, duplicates="average")


def test_a_reference_with_repeated_mocap_timestamps(tmp_path):
    p = tmp_path / "mocap.csv"
    p.write_text("t,x,y\n0.000,0,0\n0.008,1,0\n0.008,1.2,0\n0.017,2,0\n")
    cols = {"t_s": "t", "x_m": "x", "y_m": "y"}
    with pytest.raises(InputError, match=r'lines 3 and 4\).*duplicates = "mean"'):
        read_trajectory(p, columns=cols)
    with pytest.warns(InputWarning, match="1 reference row"):
        from rtls_eval.io.dialect import TableOptions

        tr = read_trajectory(p, columns=cols, options=TableOptions(duplicates="mean"))
    assert tr["x_m"].tolist() == pytest.approx([0.0, 1.1, 2.0])


def test_tum_round_trip_and_errors(tmp_path):
    rng = np.random.default_rng(2)
    t = 1305031102.175304 + np.arange(50) * 0.01
    xyz = rng.normal(size=(50, 3))
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = tmp_path / "mocap.tum"
    p.write_text(tum_lines(t, xyz, q))
    raw = read_tum_table(p)
    np.testing.assert_allclose(raw[["x_m", "y_m", "z_m"]], xyz, atol=5e-7)
    np.testing.assert_allclose(raw[["qx", "qy", "qz", "qw"]], q, atol=5e-7)
    np.testing.assert_allclose(raw["t_s"], t, atol=5e-7)
    df, meta = read_tum(p, system="mocap", source_name="body")
    assert meta.rows == 50 and (df["id"] == "body").all()
    tr = read_trajectory(p, format="tum")
    np.testing.assert_allclose(tr["y_m"], xyz[:, 1], atol=5e-7)
    bad = tmp_path / "bad.tum"
    bad.write_text("# comment\n1.0 0 0 0 0 0 0 1\n2.0 0 0\n")
    with pytest.raises(InputError, match="a TUM line holds 8 numbers") as ei:
        read_tum_table(bad)
    assert ei.value.line == 3
    nan = tmp_path / "nan.tum"
    nan.write_text("# c\n\n1.0 0 0 0 0 0 0 1\n2.0 nan 0 0 0 0 0 1\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(InputWarning, match="first on line 4"):
            read_tum(nan)


def test_a_reference_only_campaign_needs_no_points_file(tmp_path):
    """A UWB walk against a TUM motion-capture reference with repeated timestamps, in a
    semicolon export with local date-times: no [ground_truth] at all."""
    z = ZoneInfo("Europe/Copenhagen")
    t0 = dt.datetime(2022, 8, 15, 9, 42, 0, tzinfo=z).timestamp()
    tr = t0 + np.arange(0, 30, 1 / 120)
    tr = np.round(tr, 3)  # 1 ms clock: 120 Hz repeats some stamps
    xyz = np.c_[tr - t0, np.zeros_like(tr), np.ones_like(tr)]
    (tmp_path / "mocap.tum").write_text(tum_lines(tr, xyz))
    ts = t0 + np.arange(1, 29, 0.1)
    local = [dt.datetime.fromtimestamp(v, z).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] for v in ts]
    rows = [f"{i};{s};tag7;{(v - t0) * 1000:.3f};{50.0:.3f}" for i, (s, v) in
            enumerate(zip(local, ts, strict=True))]
    (tmp_path / "uwb.csv").write_text(";time;id;x;y\n" + "\n".join(rows) + "\n")
    (tmp_path / "campaign.toml").write_text('''
[sources.uwb]
system = "uwb"
format = "csv"
path = "uwb.csv"
columns = { t_s = "time", id = "id", x_m = "x", y_m = "y" }
length_unit = "mm"
timezone = "Europe/Copenhagen"

[[mobile]]
name = "UWB vs mocap"
source = "uwb"
reference = { path = "mocap.tum", format = "tum", duplicates = "mean" }
''')
    import rtls_eval

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", InputWarning)
        res = rtls_eval.evaluate(tmp_path / "campaign.toml", models=False)
    c = res["UWB vs mocap"]
    assert c.n == len(ts) and c.stats.mean == pytest.approx(0.05, abs=1e-6)
    assert c.stats.max == pytest.approx(0.05, abs=1e-6)
    (tmp_path / "c2.toml").write_text((tmp_path / "campaign.toml").read_text().replace(
        'reference = { path = "mocap.tum", format = "tum", duplicates = "mean" }',
        'route = { points = ["A", "B"], t_start_s = 0, t_end_s = 1 }'))
    from rtls_eval.campaign import load_campaign

    with pytest.raises(InputError, match=r"\(a route\) needs the GT points"):
        load_campaign(tmp_path / "c2.toml")
    (tmp_path / "c3.toml").write_text((tmp_path / "campaign.toml").read_text().replace(
        'duplicates = "mean"', 'duplicates = "avg"'))
    with pytest.raises(InputError, match=r"field 'mobile\[0\]\.reference\.duplicates'"):
        load_campaign(tmp_path / "c3.toml")


def test_tum_export_reproduces_the_rmse_by_nearest_time_association(tmp_path):
    """The exported pairs, associated by nearest time as evo does (here in numpy; with evo
    itself when it is installed), give the configuration's RMSE."""
    import shutil
    import subprocess

    import rtls_eval
    from conftest import run_cli

    res = rtls_eval.evaluate(rtls_eval.sample_manifest(), models=False)
    assert run_cli(["fit", "--out", str(tmp_path / "r"), "--no-models", "--no-figures",
                    "-q"]) == 0
    assert run_cli(["export", str(tmp_path / "r" / "results.json"), "--tum",
                    str(tmp_path / "tum")]) == 0
    est = read_tum_table(tmp_path / "tum" / "UWB_mobile.estimate.tum")
    ref = read_tum_table(tmp_path / "tum" / "UWB_mobile.reference.tum")
    k = np.clip(np.searchsorted(ref["t_s"], est["t_s"]), 0, len(ref) - 1)
    k0 = np.clip(k - 1, 0, len(ref) - 1)
    k = np.where(np.abs(ref["t_s"].to_numpy()[k0] - est["t_s"]) <
                 np.abs(ref["t_s"].to_numpy()[k] - est["t_s"]), k0, k)
    d = np.hypot(est["x_m"] - ref["x_m"].to_numpy()[k], est["y_m"] - ref["y_m"].to_numpy()[k])
    ours = res["UWB mobile"].stats.rmse
    assert float(np.sqrt(np.mean(d ** 2))) == pytest.approx(ours, abs=2e-6)
    if shutil.which("evo_ape") is None:
        return  # evo is optional: the numpy association above is the check
    out = subprocess.run(["evo_ape", "tum", str(tmp_path / "tum" / "UWB_mobile.reference.tum"),
                          str(tmp_path / "tum" / "UWB_mobile.estimate.tum")],
                         capture_output=True, text=True, check=True).stdout
    rmse = float(next(ln.split()[-1] for ln in out.splitlines() if "rmse" in ln))
    assert rmse == pytest.approx(ours, abs=2e-6)


DATA = __import__("pathlib").Path(__file__).parent / "data"


def test_hand_written_excerpts():
    """Excerpts as the tools write them (tests/data): a TUM ground-truth file with its
    comment header, a German Excel export (BOM, semicolons, decimal commas, an unnamed index
    column, local date-times in mm), a range log with a comment line."""
    tr = read_trajectory(DATA / "tum_mocap_excerpt.tum", format="tum")
    assert tr["t_s"].tolist() == pytest.approx([1305031098.6659, 1305031098.6758,
                                                1305031098.6858, 1305031098.6958])
    assert tr["x_m"].iloc[0] == 1.3563 and tr["y_m"].iloc[3] == 0.6325
    df, meta = read_csv(DATA / "semicolon_export_excerpt.csv", decimal=",",
                        columns={"t_s": "Zeit", "id": "Tag", "x_m": "X [mm]", "y_m": "Y [mm]"},
                        length_unit="mm", timezone="Europe/Berlin")
    assert df["x_m"].tolist() == pytest.approx([1.5235, 1.530, 1.5365])
    assert df["t_s"].iloc[0] == pytest.approx(utc("2019-05-16 10:24:06.577", "Europe/Berlin"),
                                              abs=1e-6)
    assert meta.details["dialect"] == {"delimiter": ";", "sniffed": True, "decimal": ",",
                                       "index_column_ignored": True}
    from rtls_eval.io.ranges import read_ranges

    pos, meta = read_ranges(DATA / "ranges_excerpt.csv", anchors=DATA / "anchors_excerpt.csv",
                            columns={"t_s": "t", "id": "tag", "anchor": "anchor",
                                     "range_m": "range", "quality": "q"}, comment="#")
    # the first fix: 4 equal ranges of 5 m to the corners of an 8 x 6 m rectangle: (4, 3);
    # the second has 2 ranges: not estimable
    assert len(pos) == 1 and pos["x_m"].iloc[0] == pytest.approx(4.0, abs=1e-9)
    assert pos["y_m"].iloc[0] == pytest.approx(3.0, abs=1e-9)
    assert meta.skipped == {"not_estimable": 2, "combined_into_fix": 3}
