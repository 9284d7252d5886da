"""Faults and operations, third round (issue 41): outputs others can read, symlinked and
working-folder targets, SIGTERM like Ctrl-C, captures from Windows tools, and errors that
name the right thing. The CLI runs as a real child process where the cause is the process
(umask, signals, the working folder)."""

from __future__ import annotations

import gzip
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import SAMPLE, run_captured

QUICK = ["--no-figures", "--no-compare", "--bootstrap", "0", "-q"]
CLI = [sys.executable, "-m", "rtls_eval"]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    from test_features_together import small_campaign

    return small_campaign(tmp_path_factory.mktemp("ops") / "camp")


def _cli(args, *, cwd=None, umask=None, timeout=300):
    def child():
        if umask is not None:
            os.umask(umask)

    return subprocess.run([*CLI, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=child)


def _left_behind(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".partial" in p.name or
                  p.name.endswith(".old"))


@pytest.mark.parametrize(("mask", "folder", "file"), [(0o022, 0o755, 0o644),
                                                      (0o077, 0o700, 0o600)])
def test_outputs_get_the_modes_the_umask_allows(small, tmp_path, mask, folder, file):
    out = tmp_path / "res"
    done = _cli(["fit", str(small / "campaign.toml"), "--out", str(out), *QUICK], umask=mask)
    assert done.returncode == 0, done.stderr
    assert stat.S_IMODE(out.stat().st_mode) == folder
    assert stat.S_IMODE((out / "results.json").stat().st_mode) == file
    assert stat.S_IMODE((out / "tables").stat().st_mode) == folder
    report = tmp_path / "report.html"
    done = _cli(["report", str(out), "-o", str(report)], umask=mask)
    assert done.returncode == 0, done.stderr
    assert stat.S_IMODE(report.stat().st_mode) == file


def test_a_symlinked_and_the_working_folder_are_written_where_they_point(small, tmp_path):
    target = tmp_path / "res4"
    target.mkdir()
    (tmp_path / "reslink").symlink_to(target)
    done = _cli(["fit", str(small / "campaign.toml"), "--out", "reslink", *QUICK],
                cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "reslink").is_symlink() and (target / "results.json").is_file()
    here = tmp_path / "here"
    here.mkdir()
    for _ in range(2):  # empty, then holding the previous run
        done = _cli(["fit", str(small / "campaign.toml"), "--out", ".", *QUICK], cwd=here)
        assert done.returncode == 0, done.stderr
        assert (here / "results.json").is_file() and _left_behind(here) == []
    assert _left_behind(tmp_path) == []


def test_sigterm_is_handled_like_ctrl_c(tmp_path):
    """A fit killed by SIGTERM (what timeout, systemd and CI runners send) exits 143 with
    one line; the previous output stays and no partial folder is left."""
    out = tmp_path / "res"
    done = _cli(["fit", str(SAMPLE / "campaign.toml"), "--out", str(out), *QUICK])
    assert done.returncode == 0, done.stderr
    before = (out / "results.json").read_bytes()
    proc = subprocess.Popen([*CLI, "fit", str(SAMPLE / "campaign.toml"), "--out", str(out),
                             "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)  # reading and fitting (a full fit takes longer)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert "terminated" in err and "Traceback" not in err
    assert (out / "results.json").read_bytes() == before
    assert _left_behind(tmp_path) == []


SWALLOWED_SIGNAL = """
import signal, sys, weakref
from rtls_eval.cli import _handle_signals
from rtls_eval.exceptions import Terminated

_handle_signals()
class Lock:
    pass

def callback(_):  # as the import system's module locks have: Python cannot raise here
    signal.raise_signal(getattr(signal, sys.argv[1]))
    sum(range(1000))  # the handler runs (and raises) in this frame

lock = Lock()
ref = weakref.ref(lock, callback)
try:
    del lock
    for _ in range(10 ** 6):  # where the signal delivered again lands
        pass
    print("went on")
except Terminated:
    print("Terminated")
except KeyboardInterrupt:
    print("KeyboardInterrupt")
"""


@pytest.mark.parametrize(("signal_name", "raised"), [("SIGTERM", "Terminated"),
                                                     ("SIGINT", "KeyboardInterrupt")])
def test_a_signal_that_lands_in_a_weakref_callback_still_stops_the_run(signal_name, raised):
    """The handlers' exception raised inside a weakref callback (CI's SIGTERM during an
    import: "Exception ignored in: <function _get_module_lock.<locals>.cb>", and the fit
    went on to exit 0) is delivered again to the main thread. (In a child process.)"""
    done = subprocess.run([sys.executable, "-c", SWALLOWED_SIGNAL, signal_name],
                          capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == raised, done.stderr
    assert "Exception ignored" not in done.stderr


INTERRUPTED_READ = """
import signal, sys
import pandas as pd
from rtls_eval import exceptions
from rtls_eval.io import tabular

def interrupted_read(*args, **kwargs):
    exceptions.note_interrupt(getattr(signal, sys.argv[2]))
    raise pd.errors.ParserError("Error tokenizing data. C error: Calling read(nbytes) "
                                "on source failed")

tabular.read_csv_table = interrupted_read
try:
    tabular.read_table(sys.argv[1])
except BaseException as exc:
    print(type(exc).__name__)
"""


@pytest.mark.parametrize(("signal_name", "raised"), [("SIGINT", "KeyboardInterrupt"),
                                                     ("SIGTERM", "Terminated")])
def test_an_interrupt_during_a_csv_read_is_an_interrupt(tmp_path, signal_name, raised):
    """pandas' C reader turns Ctrl-C into a ParserError; the reader re-raises the interrupt
    (SIGTERM's as Terminated) instead of blaming a good file. (In a child process: pytest
    itself stops on a KeyboardInterrupt.)"""
    path = tmp_path / "p.csv"
    path.write_text("t_s,x_m,y_m\n1,2,3\n")
    done = subprocess.run([sys.executable, "-c", INTERRUPTED_READ, str(path), signal_name],
                          capture_output=True, text=True, timeout=60)
    assert done.stdout.strip() == raised, done.stderr


def _capture_lines(n=40):
    from rtls_eval.data import sample_dir

    with gzip.open(sample_dir() / "uwb_mobile.jsonl.gz", "rb") as fh:
        return [next(fh).rstrip(b"\r\n") for _ in range(n)]


@settings(max_examples=30, deadline=None)
@given(bom=st.booleans(), crlf=st.booleans(), zipped=st.booleans(),
       latin1=st.one_of(st.none(), st.integers(1, 38)))
def test_a_capture_reads_the_same_with_a_bom_and_crlf(tmp_path_factory, bom, crlf, zipped,
                                                       latin1):
    """A UTF-8 byte-order mark (PowerShell 5, Notepad) and CRLF line ends change nothing:
    the same container, the same positions, nothing skipped as malformed; a line in
    another encoding (latin-1 bytes) costs that line only, counted."""
    from rtls_eval.io import read_positions
    from rtls_eval.io.captures import detect_container

    lines = _capture_lines()
    plain = tmp_path_factory.mktemp("cap") / "plain.jsonl"
    plain.write_bytes(b"\n".join(lines) + b"\n")
    mixed = list(lines)
    if latin1 is not None:  # a tag id written by a latin-1 tool: not UTF-8
        mixed.insert(latin1, b'{"t_rx":1.0,"topic":"tags/caf\xe9","qos":0,"retain":false,'
                             b'"payload":{"x":1}}')
    data = (b"\xef\xbb\xbf" if bom else b"") + (b"\r\n" if crlf else b"\n").join(mixed) + (
        b"\r\n" if crlf else b"\n")
    other = plain.with_name("other.jsonl.gz" if zipped else "other.jsonl")
    other.write_bytes(gzip.compress(data) if zipped else data)
    assert detect_container(other) == detect_container(plain) == "jsonl"
    want, want_meta = read_positions("pozyx-mqtt", str(plain))
    got, got_meta = read_positions("pozyx-mqtt", str(other))
    extra = {k: v - want_meta.skipped.get(k, 0) for k, v in got_meta.skipped.items()
             if v != want_meta.skipped.get(k, 0)}
    assert sum(extra.values()) == (0 if latin1 is None else 1), extra
    assert len(got) == len(want)
    assert got["x_m"].tolist() == want["x_m"].tolist()


def test_regress_refuses_what_is_not_results(small, tmp_path, capsys):
    out = tmp_path / "res"
    assert run_captured(["fit", str(small / "campaign.toml"), "--out", str(out), *QUICK],
                        capsys)[0] == 0
    for doc, named in ((out / "models.json", "models.json"), ("[1, 2]", "a list"),
                       ('{"schema": "rtls-eval/results/1"}', "without configurations")):
        path = doc if isinstance(doc, Path) else tmp_path / "x.json"
        if not isinstance(doc, Path):
            path.write_text(doc)
        code, _, err = run_captured(["regress", str(path), "-r", "sample-campaign"], capsys)
        assert code == 2 and named in err and "outside tolerance" not in err, err


def test_an_output_where_no_file_can_be_made_names_the_target(tmp_path, capsys):
    from rtls_eval.exceptions import OutputError
    from rtls_eval.fileio import atomic_write

    with pytest.raises(OutputError) as info:
        atomic_write("/proc/p.csv", "x")
    text = str(info.value)
    assert text.startswith("/proc/p.csv: cannot create files here (") and ".partial" not in text


def test_closed_choices_are_checked_when_parsed(tmp_path, capsys):
    code, _, err = run_captured(["locate", "r.csv", "--anchors", "a.csv", "-o", "p.csv",
                                 "--time-unit", "fortnight"], capsys)
    assert code == 2 and "fortnight" in err
    code, _, err = run_captured(["twin", "check", "--format", "xml"], capsys)
    assert code == 2 and "xml" in err


def test_a_non_finite_manifest_number_is_refused(small, tmp_path, capsys):
    import shutil

    d = tmp_path / "c"
    shutil.copytree(small, d)
    m = d / "campaign.toml"
    text = m.read_text()
    at = text.index("[sources.uwb_walk]")
    end = text.index("\n\n", at)
    m.write_text(text[:end] + "\noffset_s = nan" + text[end:])
    code, _, err = run_captured(["fit", str(m), "--out", str(tmp_path / "o"), *QUICK], capsys)
    assert code == 1 and "sources.uwb_walk.offset_s" in err and "finite" in err


def test_export_takes_a_fit_folder(small, tmp_path, capsys):
    out = tmp_path / "res"
    assert run_captured(["fit", str(small / "campaign.toml"), "--out", str(out), *QUICK],
                        capsys)[0] == 0
    code, _, err = run_captured(["export", str(out), "--csv", str(tmp_path / "x"), "-q"],
                                capsys)
    assert code == 0, err
    assert len(list((tmp_path / "x").glob("*.csv"))) >= 9


def test_the_warnings_that_explain_a_failure_are_shown(small, tmp_path):
    """Naive local ISO 8601 times without timezone, two hours off the route: the run fails
    (every sample outside the route), and the warning that says why (read as UTC, set
    timezone) is shown with the error instead of being dropped."""
    import shutil

    import pandas as pd

    d = tmp_path / "c"
    shutil.copytree(small, d)
    walk = pd.read_csv(d / "uwb_mobile.csv")
    walk["timestamp"] = pd.to_datetime(walk["timestamp"] + 7200, unit="s").dt.strftime(
        "%Y-%m-%dT%H:%M:%S.%f")
    walk.to_csv(d / "uwb_mobile.csv", index=False)
    m = d / "campaign.toml"
    done = _cli(["fit", str(m), "--out", str(tmp_path / "o"), *QUICK])
    assert done.returncode == 1
    assert "read as UTC" in done.stderr and "timezone" in done.stderr
    assert done.stderr.strip().splitlines()[-1].startswith("error: ")


def test_locate_reads_the_layout_its_help_names(tmp_path, capsys):
    """``t, tag, anchor, range`` (what ``rtls-eval locate --help`` shows) is read as such,
    without a column map."""
    from rtls_eval.simulate import range_log_campaign

    range_log_campaign(tmp_path, seconds=5.0)
    code, out, err = run_captured(["locate", str(tmp_path / "ranges.csv"), "--anchors",
                                   str(tmp_path / "anchors.csv"), "-o",
                                   str(tmp_path / "p.csv"), "--window-s", "0.001"], capsys)
    assert code == 0, err
    assert "positions from" in out and (tmp_path / "p.csv").is_file()


@pytest.mark.parametrize(("name", "want"), [(".hidden", "hidden"), ("..", "configuration"),
                                            ("UWB (tripod)", "UWB_tripod"), ("._a", "_a")])
def test_no_configuration_name_makes_a_hidden_or_special_file(name, want):
    from rtls_eval.output.writers import slug

    assert slug(name) == want and not slug(name).startswith(".")


def test_the_site_extent_warning_names_the_deltas_built_from_it(small, tmp_path):
    """Millimetres declared as metres: the warning names the configuration and the delta
    whose differences carry the same positions."""
    import shutil
    import warnings

    import rtls_eval

    d = tmp_path / "c"
    shutil.copytree(small, d)
    m = d / "campaign.toml"
    text = m.read_text()
    at = text.index("[sources.uwb_human]")
    m.write_text(text[:at] + text[at:].replace('length_unit = "mm"', 'length_unit = "m"', 1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            rtls_eval.evaluate(m, models=False)
        except rtls_eval.exceptions.RtlsEvalError:
            pass  # the delta of such positions may not be computable: the warning came first
    text = next(str(w.message) for w in caught if "site's extent" in str(w.message))
    assert "'UWB (human)'" in text and "'static case'" in text


def test_a_first_ingest_that_fails_leaves_no_half_store(small, tmp_path, capsys):
    """A truncated input in a first ingest: no store folder is left (no data/ without a
    campaign.toml)."""
    import gzip
    import shutil

    d = tmp_path / "c"
    shutil.copytree(small, d)
    data = gzip.compress((d / "cv_mobile.csv").read_bytes())
    (d / "cv_mobile.csv").unlink()
    (d / "cv_mobile.csv.gz").write_bytes(data[:-100])
    m = d / "campaign.toml"
    m.write_text(m.read_text().replace('path = "cv_mobile.csv"', 'path = "cv_mobile.csv.gz"'))
    store = tmp_path / "store"
    code, _, err = run_captured(["ingest", str(m), "--store", str(store)], capsys)
    assert code == 1 and "cv_mobile.csv.gz" in err
    assert not store.exists()


def test_an_unwritable_junit_file_is_no_regression(small, tmp_path, capsys):
    """regress --junit where no file can be made: exit 2 (the run could not report), not 1
    (a regression), naming the target."""
    out = tmp_path / "res"
    assert run_captured(["fit", str(small / "campaign.toml"), "--out", str(out), *QUICK],
                        capsys)[0] == 0
    code, _, err = run_captured(["regress", str(out / "results.json"), "--write-reference",
                                 str(tmp_path / "ref.json")], capsys)
    assert code == 0, err
    code, _, err = run_captured(["regress", str(out / "results.json"), "-r",
                                 str(tmp_path / "ref.json"), "--junit", "/proc/j.xml"], capsys)
    assert code == 2 and "/proc/j.xml: cannot create files here" in err


def test_error_paths_read_as_the_user_gave_them(small, tmp_path):
    """Run in a folder with relative paths: the manifest and the files it names are shown
    relative to it in errors, not as resolved absolute paths."""
    import shutil

    shutil.copytree(small, tmp_path / "camp")
    m = tmp_path / "camp" / "campaign.toml"
    m.write_text(m.read_text().replace('path = "uwb_mobile.csv"', 'path = "missing.csv"'))
    done = _cli(["fit", "camp/campaign.toml", "--out", "o", *QUICK], cwd=tmp_path)
    assert done.returncode == 1
    line = done.stderr.strip().splitlines()[-1]
    assert line.startswith("error: camp/campaign.toml, field 'sources.uwb_walk.path'")
    assert "file not found: camp/missing.csv" in line and str(tmp_path) not in line
