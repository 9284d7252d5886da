"""The CLI contract: every command that produces results has --json with a clean stdout,
and the exit codes are the documented ones (0 ok, 1 failed, 2 usage, 130 interrupted)."""

from __future__ import annotations

import json
import sys
import xml.etree.ElementTree as ET

import pytest

from conftest import SAMPLE
from conftest import run_captured as run
from rtls_eval.cli import main


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    d = tmp_path_factory.mktemp("fit")
    try:
        main(["fit", str(SAMPLE / "campaign.toml"), "--out", str(d / "r"), "-q",
              "--no-figures", "--bootstrap", "0", "--no-compare"])
    except SystemExit:
        pass
    return d / "r" / "results.json"


def _json(args, capsys, want=0):
    code, out, err = run([*args, "--json"], capsys)
    assert code == want, err
    return json.loads(out)  # stdout holds the JSON document and nothing else


def test_every_result_command_prints_json(tmp_path, capsys, fitted):
    man = str(SAMPLE / "campaign.toml")
    doc = _json(["fit", man, "--out", str(tmp_path / "f"), "--no-figures", "--bootstrap",
                 "0", "--no-compare"], capsys)
    assert doc["schema"] == "rtls-eval/results/1"
    doc = _json(["cameras", man, "-o", str(tmp_path / "cams")], capsys)
    assert set(doc["fused_m"]) >= {"mean", "median"} and doc["points"]
    doc = _json(["cameras", "calibrate", man, "-o", str(tmp_path / "cal.json")], capsys)
    assert doc["points"] == 11
    doc = _json(["regress", str(fitted), "-r", "sample-campaign"], capsys)
    assert doc["passed"] and doc["counts"]["pass"] == len(doc["cells"])
    doc = _json(["convert", str(SAMPLE / "uwb_mobile.jsonl.gz"), "-o",
                 str(tmp_path / "p.parquet")], capsys)
    assert doc["positions"] == 2017 and doc["reads"][0]["skipped"] == {"not_success": 18}
    doc = _json(["ingest", man, "--store", str(tmp_path / "store")], capsys)
    assert doc["rows"]["uwb_human"] == 19_900
    assert run(["lgv", "simulate", "--rounds", "5", "-o", str(tmp_path / "r.csv")],
               capsys)[0] == 0
    doc = _json(["lgv", "locate", str(tmp_path / "r.csv"), "-o", str(tmp_path / "e.csv")],
                capsys)
    assert doc["rounds"] == 66 * 5 and 0 < doc["located"] <= doc["rounds"]
    doc = _json(["lgv", "evaluate", str(tmp_path / "r.csv"), "-o", str(tmp_path / "lgv"),
                 "--no-figures"], capsys)
    assert doc["positions"] == 66


def test_regress_exit_codes_json_and_junit(tmp_path, capsys, fitted):
    ok = tmp_path / "ok.xml"
    assert run(["regress", str(fitted), "-r", "sample-campaign", "--junit", str(ok)],
               capsys)[0] == 0
    suite = ET.parse(ok).getroot().find("testsuite")
    assert suite is not None and int(suite.get("failures")) == 0
    assert len(suite.findall("testcase")) == 166
    bad = json.loads(fitted.read_text())
    bad["configurations"][0]["n"] += 1
    worse = tmp_path / "bad.json"
    worse.write_text(json.dumps(bad))
    doc = _json(["regress", str(worse), "-r", "sample-campaign", "--junit",
                 str(tmp_path / "bad.xml")], capsys, want=1)
    assert not doc["passed"] and doc["counts"]["FAIL"] == 1
    failures = ET.parse(tmp_path / "bad.xml").getroot().iter("failure")
    assert len(list(failures)) == 1
    assert run(["regress", str(tmp_path / "missing.json"), "-r", "sample-campaign"],
               capsys)[0] == 2  # unreadable input
    assert run(["regress", str(fitted), "-r", "no-such-reference"], capsys)[0] == 2


def test_help_keeps_units_and_completion_is_on(capsys):
    code, out, _ = run(["simulate", "--help"], capsys)
    assert code == 0 and "[s]" in out
    code, out, _ = run(["--help"], capsys)
    assert "--install-completion" in out


COMMANDS = [["fit"], ["report"], ["simulate"], ["record", "-t", "a", "-o", "c.jsonl"],
            ["replay", "c.jsonl"], ["convert", "c.jsonl", "-o", "p.csv"],
            ["monitor", "--margins", "r.json"], ["ingest", "m.toml", "--store", "s"],
            ["cameras", "m.toml"], ["cameras", "calibrate", "m.toml"],
            ["lgv", "simulate"], ["lgv", "evaluate"], ["lgv", "locate", "r.csv"],
            ["reproduce"], ["regress", "r.json", "-r", "sample-campaign"],
            ["schema", "results"]]


@pytest.mark.parametrize("cmd", COMMANDS, ids=lambda c: " ".join(c[:2]))
def test_every_command_exits_2_on_a_usage_error(cmd, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, out, err = run([*cmd, "--no-such-option"], capsys)
    assert code == 2 and "No such option" in err and out == ""


MISSING = [["fit", "missing.toml", "-q"], ["report", "missing.toml", "-q"],
           ["replay", "missing.jsonl", "--broker", "127.0.0.1:1"],
           ["convert", "missing.jsonl", "-o", "p.csv"],
           ["monitor", "--margins", "missing.json", "--duration", "1", "-q"],
           ["ingest", "missing.toml", "--store", "s"], ["cameras", "missing.toml"],
           ["cameras", "calibrate", "missing.toml"], ["lgv", "evaluate", "missing.csv"],
           ["lgv", "locate", "missing.csv"]]


@pytest.mark.parametrize("cmd", MISSING, ids=lambda c: " ".join(c[:2]))
def test_every_command_exits_1_naming_a_missing_input(cmd, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(cmd, capsys)
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 1 and len(lines) == 1 and "missing" in lines[0], err
    assert not (tmp_path / "p.csv").exists() and not (tmp_path / "s").exists()


def test_import_and_version_stay_light():
    """``import rtls_eval`` loads neither matplotlib, dask, scipy nor pandas (names load on
    first use), and ``rtls-eval --version`` answers before the commands load."""
    import subprocess
    import sys

    code = ("import sys, rtls_eval; heavy = [m for m in ('matplotlib', 'dask', 'scipy', "
            "'pandas', 'pyarrow') if m in sys.modules]; print(','.join(heavy)); "
            "rtls_eval.fit_gamma; print('scipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["True"]  # nothing heavy on import; fit_gamma loads scipy on use
    code = ("import sys; from rtls_eval.cli import main; main(['--version']); "
            "print('typer' in sys.modules, 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0].startswith("rtls-eval ") and out[1] == "False False"


def test_the_engine_imports_no_optimiser_nor_sparse_graphs():
    """The evaluation engine loads scipy.optimize (0.25-0.5 s) and scipy.sparse (0.15 s)
    only where they are used: a censored or a compared fit, a clock offset, a
    multilateration, an assignment past the budget solved by hand
    (:mod:`rtls_eval.assignment`: not the two people here); the detection evaluation's
    components. Nor
    scipy.special and scipy.fft (0.17 s, with numpy's testing and f2py modules they pull
    in): the models reach them through ``scipy.special`` / ``scipy.fft`` when they run."""
    import subprocess
    import sys

    code = ("import sys, rtls_eval.engine, rtls_eval.multilateration, rtls_eval.safety\n"
            "print(','.join(m for m in ('scipy.optimize', 'scipy.sparse', 'scipy.stats', "
            "'scipy.signal', 'scipy.special', 'scipy.fft') if m in sys.modules) or '-')\n"
            "from rtls_eval.association import match\n"
            "match([[0.0, 0.0], [1.0, 0.0]], [[0.1, 0.0], [1.1, 0.0]], 0.5)\n"
            "print('scipy.optimize' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["-", "False"]


def test_a_fit_without_models_loads_neither_scipy_stats_nor_signal(tmp_path):
    """``fit --no-models --no-figures`` (Table 3) never imports scipy.stats, scipy.signal
    or matplotlib (0.6 s of imports it does not use); the check sees what a run with
    figures loads, so it can tell them apart."""
    import subprocess
    import sys

    def loaded(*flags: str) -> list[str]:
        code = ("import sys\nfrom rtls_eval.cli import main\n"
                f"try:\n    main(['fit', {str(SAMPLE / 'campaign.toml')!r}, '--out', "
                f"{str(tmp_path / 'r')!r}, '-q', *{list(flags)!r}])\n"
                "except SystemExit as e:\n    assert e.code in (0, None), e.code\n"
                "print('LOADED', ','.join(m for m in ('scipy.stats', 'scipy.signal', "
                "'matplotlib') if m in sys.modules) or '-')\n")
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             check=True)
        return res.stdout.splitlines()[-1].split()[1].split(",")

    assert loaded("--no-models", "--no-figures") == ["-"]
    assert "matplotlib" in loaded("--no-models")


HELP = [[], ["fit"], ["report"], ["export"], ["cameras"], ["cameras", "calibrate"], ["lgv"],
        ["lgv", "evaluate"], ["lgv", "locate"], ["record"], ["replay"], ["convert"],
        ["monitor"], ["reproduce"], ["regress"], ["schema"], ["locate"], ["simulate"],
        ["ingest"]]


def test_help_of_every_command_loads_no_scientific_stack():
    """``--help`` of the root and of every command is built from typer and the command
    modules alone: numpy, pandas, scipy, matplotlib, pyarrow, dask and paho stay unloaded
    (each command imports the library when it runs), and the text is the command's own."""
    import subprocess
    import sys

    code = (f"import sys\nfrom rtls_eval.cli import main\nHELP = {HELP!r}\n"
            "for cmd in HELP:\n"
            "    try:\n        main([*cmd, '--help'])\n    except SystemExit as e:\n"
            "        assert e.code in (0, None), (cmd, e.code)\n"
            "heavy = sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'pandas', "
            "'scipy', 'matplotlib', 'pyarrow', 'dask', 'paho'})\n"
            "print('HEAVY', ','.join(heavy) or '-')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert res.stdout.splitlines()[-1] == "HEAVY -"
    for cmd in HELP[1:]:
        assert f"rtls-eval {' '.join(cmd)} [OPTIONS]" in " ".join(res.stdout.split())


def test_the_cli_chooses_arrows_allocator_unless_the_user_did():
    """The CLI's process uses ARROW_POOL (fewer fresh pages than Arrow's default on large
    tables); an ARROW_DEFAULT_MEMORY_POOL of the user's is kept."""
    import os
    import subprocess
    import sys

    from rtls_eval.cli import ARROW_POOL

    code = ("from rtls_eval.cli import main\ntry:\n    main(['schema', 'results'])\n"
            "except SystemExit:\n    pass\n"
            "import pyarrow as pa\nprint()\nprint(pa.default_memory_pool().backend_name)")
    env = {k: v for k, v in os.environ.items() if k != "ARROW_DEFAULT_MEMORY_POOL"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout.splitlines()
    assert out[-1] == ARROW_POOL
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**env, "ARROW_DEFAULT_MEMORY_POOL": "mimalloc"}
                         ).stdout.splitlines()
    assert out[-1] == "mimalloc"


ARENAS = """
import ctypes, os, sys, tempfile, threading
import numpy as np
from rtls_eval.cli import main
try:
    main(["schema", "results"])
except SystemExit:
    pass
def work():
    blocks = [np.ones(20_000) for _ in range(50)]  # 160 kB each, from this thread
threads = [threading.Thread(target=work) for _ in range(2)]
for t in threads:
    t.start()
for t in threads:
    t.join()
libc = ctypes.CDLL(None)
libc.fopen.restype = ctypes.c_void_p
libc.fopen.argtypes = (ctypes.c_char_p, ctypes.c_char_p)
libc.malloc_info.argtypes = (ctypes.c_int, ctypes.c_void_p)
libc.fclose.argtypes = (ctypes.c_void_p,)
handle, path = tempfile.mkstemp(suffix=".xml")
os.close(handle)
fp = libc.fopen(path.encode(), b"w")
libc.malloc_info(0, fp)
libc.fclose(fp)
with open(path) as fh:
    text = fh.read()
os.unlink(path)
print()
print(text.count("<heap nr="))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_the_cli_keeps_one_malloc_arena_unless_the_user_did():
    """The CLI's threads share glibc's one arena (the GOF threads' own arenas kept 0.22 GB
    at the full fit's peak, benchmarks/README.md); a MALLOC_ARENA_MAX of the user's is
    kept (here 4: the threads get arenas of their own)."""
    import os
    import subprocess

    env = {k: v for k, v in os.environ.items() if k != "MALLOC_ARENA_MAX"}

    def heaps(**extra: str) -> int:
        res = subprocess.run([sys.executable, "-c", ARENAS], capture_output=True, text=True,
                             check=True, env={**env, **extra})
        return int(res.stdout.splitlines()[-1])

    assert heaps() == 1
    assert heaps(MALLOC_ARENA_MAX="4") > 1


def test_the_cli_turns_numpys_hugepage_advice_off_unless_the_user_did():
    """The CLI's process starts numpy without its transparent-hugepage advice (direct
    compaction stalls, benchmarks/README.md); a NUMPY_MADVISE_HUGEPAGE of the user's is
    kept. numpy's setter returns the setting it replaces."""
    import os
    import subprocess
    import sys

    code = ("from rtls_eval.cli import main\ntry:\n    main(['schema', 'results'])\n"
            "except SystemExit:\n    pass\n"
            "import numpy as np\nprint()\n"
            "print(np._core.multiarray._set_madvise_hugepage(True))")
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env=env).stdout.splitlines()
    assert out[-1] == "False"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, env={**env, "NUMPY_MADVISE_HUGEPAGE": "1"}
                         ).stdout.splitlines()
    assert out[-1] == "True"

