"""Nothing lost, nothing silent (issue 20): faults give one-line errors and leave either the
previous complete output or the new one."""

from __future__ import annotations

import errno
import gzip
import json
import shutil
from pathlib import Path

import pytest

from conftest import run_captured as run
from rtls_eval.cli import main

F = ["--no-figures", "--no-compare", "--bootstrap", "0", "-q"]


@pytest.fixture(scope="module")
def csv_campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("csv") / "camp"
    try:
        main(["simulate", "--out", str(d), "--format", "csv", "-q"])
    except SystemExit:
        pass
    return d


@pytest.fixture
def camp(csv_campaign, tmp_path):
    d = tmp_path / "camp"
    shutil.copytree(csv_campaign, d)
    return d


def one_line_error(err: str) -> str:
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_configurations_whose_names_slug_alike_get_their_own_files(camp, tmp_path, capsys):
    m = camp / "campaign.toml"
    m.write_text(m.read_text().replace('name = "UWB (tripod)"', 'name = "UWB human"'))
    code, _, err = run(["fit", str(m), "--out", str(tmp_path / "o"), *F], capsys)
    assert code == 0, err
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    files = {c["name"]: c["errors_file"] for c in doc["configurations"]}
    assert files["UWB human"] != files["UWB (human)"]
    assert len(set(files.values())) == len(files)
    assert all((tmp_path / "o" / f).is_file() for f in files.values())


def _fit(camp, out, capsys, *extra):
    return run(["fit", str(camp / "campaign.toml"), "--out", str(out), *F, *extra], capsys)


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("fault", [OSError(errno.ENOSPC, "No space left on device"),
                                   KeyboardInterrupt()])
def test_a_failed_write_leaves_the_previous_complete_folder(camp, tmp_path, capsys,
                                                             monkeypatch, fault):
    out = tmp_path / "o"
    assert _fit(camp, out, capsys)[0] == 0
    before = _snapshot(out)
    import rtls_eval.output.writers as w

    real = w.write_results

    def failing(result, d, **kw):
        real(result, d, **kw)  # everything written, then the disk fills / Ctrl-C
        raise fault

    monkeypatch.setattr(w, "write_results", failing)
    code, _, err = _fit(camp, out, capsys)
    if isinstance(fault, KeyboardInterrupt):
        assert code == 130 and "interrupted" in err
    else:
        assert code == 1 and "No space left on device" in one_line_error(err)
    assert _snapshot(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["camp", "o"]  # no partial sibling


@pytest.mark.parametrize("row_group", [None, 50])
def test_an_errors_file_failing_while_the_figures_are_drawn_fails_the_run(
        camp, tmp_path, capsys, monkeypatch, row_group):
    """With figures, the errors files are written by a thread while the figures are drawn:
    a failed write still fails the run with one line, and the previous folder stays. With
    row groups of 50 rows, the write fails in a file's second row group: a file half
    written."""
    out = tmp_path / "o"
    assert run(["fit", str(camp / "campaign.toml"), "--out", str(out), "--no-models",
                "--no-figures", "-q"], capsys)[0] == 0  # the previous folder (no figures)
    before = _snapshot(out)
    import threading

    import pyarrow.parquet as pq

    from rtls_eval.output import writers

    if row_group is not None:
        monkeypatch.setattr(writers, "ERRORS_ROW_GROUP_ROWS", row_group)
    real = pq.ParquetWriter.write_table
    threads = set()
    groups: dict[str, int] = {}

    def failing(self, table, *a, **k):
        threads.add(threading.current_thread().name)
        where = str(self.where)
        groups[where] = groups.get(where, 0) + 1
        if "errors" in where and groups[where] == (1 if row_group is None else 2):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, table, *a, **k)

    monkeypatch.setattr(pq.ParquetWriter, "write_table", failing)
    code, _, err = run(["fit", str(camp / "campaign.toml"), "--out", str(out), "--no-models",
                        "-q"], capsys)
    assert code == 1 and "No space left on device" in one_line_error(err)
    assert threads and threading.current_thread().name not in threads  # written aside
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camp", "o"]


def test_output_folder_problems_are_one_line_errors(camp, tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    code, _, err = _fit(camp, f, capsys)
    assert code == 1 and "is a file" in one_line_error(err)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code, _, err = _fit(camp, mine, capsys)
    assert code == 1 and "notes.txt" in one_line_error(err)
    assert (mine / "notes.txt").read_text() == "keep me"
    code, _, err = run(["report", str(camp / "campaign.toml"), "-o",
                        str(f / "sub" / "r.html"), "--bootstrap", "0", "-q"], capsys)
    assert code == 1 and "afile" in one_line_error(err)


def test_a_truncated_gzip_names_the_file(camp, tmp_path, capsys):
    src = camp / "uwb_mobile.csv"
    data = gzip.compress(src.read_bytes())
    (camp / "uwb_mobile.csv.gz").write_bytes(data[: len(data) // 2])
    m = camp / "campaign.toml"
    m.write_text(m.read_text().replace('path = "uwb_mobile.csv"', 'path = "uwb_mobile.csv.gz"'))
    code, _, err = _fit(camp, tmp_path / "o", capsys)
    line = one_line_error(err)
    assert code == 1 and "uwb_mobile.csv.gz" in line and "ends early" in line
    assert not (tmp_path / "o").exists()


def test_a_truncated_capture_names_the_file_for_convert_and_replay(tmp_path, capsys):
    from conftest import SAMPLE

    data = (SAMPLE / "uwb_mobile.jsonl.gz").read_bytes()
    cut = tmp_path / "cut.jsonl.gz"
    cut.write_bytes(data[: len(data) // 2])
    code, _, err = run(["convert", str(cut), "-o", str(tmp_path / "p.csv")], capsys)
    line = one_line_error(err)
    assert code == 1 and "cut.jsonl.gz" in line and "ends early" in line
    assert not (tmp_path / "p.csv").exists()


def test_a_failed_ingest_leaves_the_store_as_it_was(camp, tmp_path, capsys):
    store = tmp_path / "store"
    assert run(["ingest", str(camp / "campaign.toml"), "--store", str(store)], capsys)[0] == 0
    before = _snapshot(store)
    (camp / "uwb_mobile.csv").write_text((camp / "uwb_mobile.csv").read_text() + "1,2\n")
    data = gzip.compress((camp / "cv_mobile.csv").read_bytes())
    (camp / "cv_mobile.csv").unlink()
    (camp / "cv_mobile.csv.gz").write_bytes(data[:-100])
    m = camp / "campaign.toml"
    m.write_text(m.read_text().replace('path = "cv_mobile.csv"', 'path = "cv_mobile.csv.gz"'))
    code, _, err = run(["ingest", str(m), "--store", str(store)], capsys)
    assert code == 1 and "cv_mobile.csv.gz" in one_line_error(err)
    assert _snapshot(store) == before


def test_an_absolute_glob_reads_the_files(camp, tmp_path, capsys):
    m = camp / "campaign.toml"
    m.write_text(m.read_text().replace('path = "uwb_mobile.csv"',
                                       f'path = "{camp}/uwb_mob*.csv"'))
    code, _, err = _fit(camp, tmp_path / "o", capsys)
    assert code == 0, err
    m.write_text(m.read_text().replace(f'{camp}/uwb_mob*.csv', f'{camp}/nothing*.csv'))
    code, _, err = _fit(camp, tmp_path / "o2", capsys)
    assert code == 1 and "no file matches" in one_line_error(err)


@pytest.mark.parametrize("cells, msg", [
    ([], "no cells"),
    ([{"id": "a", "value": None, "path": ["n"], "tolerance": {"abs": 0}}], "neither a number"),
    ([{"id": "a", "value": {"x": 1}, "path": ["n"], "tolerance": {"abs": 0}}], "neither"),
])
def test_unusable_references_are_refused(tmp_path, cells, msg, capsys):
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"schema": "rtls-eval/reference/1", "title": "t",
                               "cells": cells}))
    res = tmp_path / "r.json"
    res.write_text(json.dumps({"schema": "rtls-eval/results/1", "configurations": [],
                               "n": 3}))
    code, _, err = run(["regress", str(res), "-r", str(ref)], capsys)
    assert code == 2 and msg in err and "ref.json" in err  # unreadable input: 2, as linters


def test_a_text_reference_against_a_number_fails_without_a_traceback(tmp_path, capsys):
    ref = tmp_path / "ref.json"
    ref.write_text(json.dumps({"schema": "rtls-eval/reference/1", "title": "t", "cells": [
        {"id": "a", "value": "x", "path": ["n"], "tolerance": {"abs": 0}}]}))
    res = tmp_path / "r.json"
    res.write_text(json.dumps({"schema": "rtls-eval/results/1", "configurations": [],
                               "n": 3}))
    code, out, err = run(["regress", str(res), "-r", str(ref)], capsys)
    assert code == 1 and "FAIL" in out and "Traceback" not in err


@pytest.mark.parametrize("addr", ["notaurl", "http://x:1", "tcp://:8786", "tcp://h:port"])
def test_a_bad_scheduler_address_is_one_line(addr, capsys):
    code, _, err = run(["fit", "--engine", "dask", "--scheduler", addr, "-q"], capsys)
    assert code == 1 and "is not an address" in one_line_error(err)


def test_rows_exported_twice_are_counted_once(camp, tmp_path, capsys):
    f = camp / "uwb_mobile.csv"
    lines = f.read_text().splitlines()
    f.write_text("\n".join([lines[0], *[x for x in lines[1:] for _ in (0, 1)]]) + "\n")
    code, _, err = _fit(camp, tmp_path / "o", capsys)
    assert code == 0
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    walk = next(c for c in doc["configurations"] if c["name"] == "UWB mobile")
    assert walk["n"] == 2017 and walk["excluded"]["duplicate"] == len(lines) - 1
    assert "duplicate" in err  # and the warning says so


def test_convert_of_a_file_that_is_no_capture_fails(camp, tmp_path, capsys):
    code, _, err = run(["convert", str(camp / "uwb_mobile.csv"), "-o",
                        str(tmp_path / "c.csv")], capsys)
    assert code == 1 and "no position" in one_line_error(err)
    assert not (tmp_path / "c.csv").exists()


def test_hints_fit_the_cause(camp, tmp_path, capsys):
    m = camp / "campaign.toml"
    base = m.read_text()
    # an ids filter matching nothing names the ids the source holds
    m.write_text(base.replace('path = "uwb_mobile.csv"', 'path = "uwb_mobile.csv"\nids = ["9"]'))
    code, _, err = _fit(camp, tmp_path / "o", capsys)
    line = one_line_error(err)
    assert code == 1 and "no sample has the ids ['9']" in line and "'27196'" in line
    assert "windows, route" not in line
    # a numeric id column keeps its integer spelling: 27196, not 27196.0
    m.write_text(base.replace('path = "uwb_mobile.csv"', 'path = "uwb_mobile.csv"\n'
                              'ids = ["27196"]'))
    assert _fit(camp, tmp_path / "o", capsys)[0] == 0
    # a delta of a configuration with itself is refused, not "2017 zeros"
    m.write_text(base.replace('a = "CV mobile"', 'a = "UWB mobile"'))
    code, _, err = _fit(camp, tmp_path / "o2", capsys)
    assert code == 1 and "with itself" in one_line_error(err)
    # a source whose every record is unreadable names the file and the reason
    (camp / "uwb_mobile.csv").write_text("timestamp,tag,x,y,z\n" + "a,b,c,d,e\n" * 5)
    m.write_text(base)
    code, _, err = _fit(camp, tmp_path / "o3", capsys)
    assert code == 1 and "uwb_mobile.csv" in one_line_error(err)


@pytest.mark.parametrize("value,skipped", [("5e8", None), ("1e30", "out_of_range_position"),
                                            ("inf", "infinite_position"),
                                            ("-Infinity", "infinite_position")])
def test_an_impossible_position_is_flagged(camp, tmp_path, capsys, value, skipped):
    """A position 500 km away (5e8 mm) is a position, beyond the site's extent: flagged.
    One beyond the validation bound (1e30 mm, whose square overflows) or infinite is no
    position: dropped and counted with its line, the run going on with the rest."""
    f = camp / "uwb_mobile.csv"
    lines = f.read_text().splitlines()
    head = lines[0].split(",")
    row = lines[5].split(",")
    row[head.index("x")] = value  # mm
    lines[5] = ",".join(row)
    f.write_text("\n".join(lines) + "\n")
    code, _, err = _fit(camp, tmp_path / "o", capsys)
    assert code == 0
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    if skipped is None:
        assert "1 error(s) exceed the site's extent" in err and "UWB mobile" in err
        assert any("impossible positions" in w for w in doc["warnings"])
    else:
        assert f"{skipped}=1 (first on line 6)" in err
        assert doc["sources"]["uwb_walk"]["skipped"][skipped] == 1
        assert not any("impossible positions" in w for w in doc["warnings"])


def test_errors_files_are_written_while_the_evaluation_runs(camp, tmp_path):
    """The CLI hands each configuration's errors to RunWriter as the engine makes them: the
    writes start before the evaluation returns, the files equal the result's frames (the
    static ones' ground truth joined back from its values per GT point), and the folder
    holds nothing else of theirs."""
    import pandas as pd

    import rtls_eval
    from rtls_eval.output.writers import ERROR_FILE_COLUMNS, RunWriter

    out = tmp_path / "o"
    handed = {}
    with RunWriter(out) as run_:
        def hook(name, errors):
            handed[name] = errors
            run_.errors(name, errors)

        result = rtls_eval.evaluate(camp / "campaign.toml", models=False, on_errors=hook)
        assert handed  # during the evaluation, before finish
        written = run_.finish(result, figures=False)
        assert not out.exists()  # swapped in when the block ends
    names = [c.name for c in result.configurations if c.errors.frame is not None]
    assert sorted(handed) == sorted(names)
    for c in result.configurations:
        if c.errors.frame is None:
            continue
        assert handed[c.name] is c.errors
        got = pd.read_parquet(written[f"errors:{c.name}"])
        cols = [k for k in ERROR_FILE_COLUMNS if k in c.errors.frame.columns]
        pd.testing.assert_frame_equal(got, c.errors.frame[cols].reset_index(drop=True),
                                      check_categorical=False)
    assert sorted(p.name for p in (out / "errors").iterdir()) == sorted(
        p.name for k, p in written.items() if k.startswith("errors:"))


@pytest.mark.parametrize("n", [0, 1, (1 << 20) + 3])
def test_an_errors_file_written_by_row_groups_is_the_file_of_one_write(tmp_path, n):
    """The errors writer converts a row group at a time (to hold a row group's copy, not
    a frame's): the file is byte for byte that of one ``write_table`` of the whole frame."""
    import numpy as np
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    from rtls_eval.output.writers import (
        ERROR_FILE_COLUMNS,
        ERRORS_ROW_GROUP_ROWS,
        write_errors_file,
    )

    rng = np.random.default_rng(5)
    points = pd.Categorical.from_codes(rng.integers(0, 3, n), categories=["P1", "P2", "P3"])
    frame = pd.DataFrame({"t_s": np.arange(n) * 0.02, "system": "uwb", "id": "7",
                          "x_m": rng.normal(size=n), "y_m": rng.normal(size=n),
                          "z_m": 1.0, "point": points, "x_gt_m": np.asarray(points.codes, float),
                          "y_gt_m": 2.0, "error_m": rng.gamma(2.0, size=n)})
    frame = frame.astype({"system": "category", "id": "category"})
    write_errors_file(frame, tmp_path / "rows.parquet")
    cols = [c for c in ERROR_FILE_COLUMNS if c in frame.columns]
    pq.write_table(pa.Table.from_pandas(frame[cols], preserve_index=False),
                   tmp_path / "one.parquet", compression="lz4",
                   row_group_size=ERRORS_ROW_GROUP_ROWS)
    assert (tmp_path / "rows.parquet").read_bytes() == (tmp_path / "one.parquet").read_bytes()
    f = pq.ParquetFile(tmp_path / "rows.parquet")
    assert f.metadata.num_rows == n and f.schema_arrow.names == cols
    assert f.metadata.num_row_groups == max(1, -(-n // ERRORS_ROW_GROUP_ROWS))


def test_a_handed_frame_the_result_does_not_hold_is_not_written(camp, tmp_path):
    import numpy as np
    import pandas as pd

    import rtls_eval
    from rtls_eval.engine.sample_errors import SampleErrors
    from rtls_eval.output.writers import RunWriter

    result = rtls_eval.evaluate(camp / "campaign.toml", models=False)
    c = result.configurations[0]
    stale = SampleErrors(c.errors.frame.assign(error_m=-1.0))
    with RunWriter(tmp_path / "o") as run_:
        run_.errors(c.name, stale)
        run_.errors("no such configuration", stale)
        written = run_.finish(result, figures=False)
    got = pd.read_parquet(written[f"errors:{c.name}"])
    assert np.array_equal(got["error_m"].to_numpy(), c.errors.frame["error_m"].to_numpy())
    assert not [p for p in (tmp_path / "o" / "errors").iterdir() if p.suffix == ".part"]


@pytest.mark.parametrize("how", ["fault", "no finish"])
def test_a_run_that_fails_after_handing_errors_leaves_the_previous_folder(camp, tmp_path,
                                                                          capsys, how):
    import rtls_eval
    from rtls_eval.output.writers import RunWriter

    out = tmp_path / "o"
    assert _fit(camp, out, capsys)[0] == 0
    before = _snapshot(out)
    with pytest.raises(RuntimeError, match="fault" if how == "fault" else "before finish"):
        with RunWriter(out) as run_:
            rtls_eval.evaluate(camp / "campaign.toml", models=False, on_errors=run_.errors)
            if how == "fault":
                raise RuntimeError("fault after the errors files were handed")
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camp", "o"]
