"""The memory settings in one module (rtls_eval.memory): what the CLI sets once, what it
leaves to the user, and how the process's memory is read."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys

import pytest

from rtls_eval import memory


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_resident_memory_is_what_proc_says():
    rss, peak = memory.resident_memory()
    status = dict(ln.split(":", 1) for ln in open("/proc/self/status").read().splitlines())
    assert peak == int(status["VmHWM"].split()[0]) * 1024
    assert 10 * 2**20 < rss <= peak
    assert abs(rss - int(status["VmRSS"].split()[0]) * 1024) < 64 * 2**20
    assert memory.room_for(0, 0)  # now is never above the peak so far
    assert not memory.room_for(2**50, 2**30)  # a petabyte more is no room
    assert memory.room_for(2**20, rss + 2 * 2**20)  # within a budget above the peak


def test_configure_process_sets_defaults_and_keeps_the_users():
    code = ("import json, rtls_eval.memory as m\n"
            "print(json.dumps(m.configure_process()))")
    env = {k: v for k, v in os.environ.items() if k not in _SETTINGS}
    got = json.loads(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout)
    assert got["ARROW_DEFAULT_MEMORY_POOL"] == memory.ARROW_POOL
    assert got["NUMPY_MADVISE_HUGEPAGE"] == memory.NUMPY_HUGEPAGE
    if sys.platform.startswith("linux"):
        assert got["MALLOC_ARENA_MAX"] == str(memory.MALLOC_ARENAS)
        assert got["MALLOC_MMAP_THRESHOLD_"] == str(memory.MALLOC_MMAP_THRESHOLD)
        assert got["MALLOC_TRIM_THRESHOLD_"] == str(memory.MALLOC_TRIM_THRESHOLD)
    mine = {**env, "ARROW_DEFAULT_MEMORY_POOL": "system", "NUMPY_MADVISE_HUGEPAGE": "1",
            "MALLOC_ARENA_MAX": "4", "MALLOC_MMAP_THRESHOLD_": "1048576",
            "MALLOC_TRIM_THRESHOLD_": "2097152"}
    got = json.loads(subprocess.run([sys.executable, "-c", code], env=mine, check=True,
                                    capture_output=True, text=True).stdout)
    assert got == {"ARROW_DEFAULT_MEMORY_POOL": "system", "NUMPY_MADVISE_HUGEPAGE": "1",
                   "MALLOC_ARENA_MAX": "4", "MALLOC_MMAP_THRESHOLD_": "1048576",
                   "MALLOC_TRIM_THRESHOLD_": "2097152"}


_SETTINGS = ("ARROW_DEFAULT_MEMORY_POOL", "NUMPY_MADVISE_HUGEPAGE", "MALLOC_ARENA_MAX",
             "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")

#: A child that frees a 40 MB array (a 5 x 10^6-sample column: above glibc's own largest
#: mapping threshold, 32 MiB) and makes another, printing the page faults the second one
#: took, then the faults of filling a third after ``release_free_memory``.
_REFAULT = """
import json, resource, sys
import rtls_eval.memory as m
if sys.argv[1] == "configured":
    m.configure_process()
import numpy as np
def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
a = np.ones(5_000_000); del a
before = faults(); b = np.ones(5_000_000); again = faults() - before; del b
released = m.release_free_memory()
before = faults(); c = np.ones(5_000_000); after_release = faults() - before
print(json.dumps([again, released, after_release]))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_the_cli_reuses_freed_columns_and_gives_them_back_between_fits():
    env = {k: v for k, v in os.environ.items() if k not in _SETTINGS}
    pages = 40_000_000 // resource.getpagesize()

    def run(mode: str) -> list:
        # 4 KiB pages in both (numpy's huge-page advice would hide the faults counted)
        return json.loads(subprocess.run([sys.executable, "-c", _REFAULT, mode],
                                         env={**env, "NUMPY_MADVISE_HUGEPAGE": "0"},
                                         check=True, capture_output=True, text=True).stdout)

    again, released, after_release = run("configured")
    assert again < pages / 20  # the freed block reused: no page touched anew
    assert released  # the block went back to the system ...
    assert after_release > pages * 0.9  # ... and the next array faults its pages in
    again, _, _ = run("library")  # a process that imports the library keeps glibc's rule:
    assert again > pages * 0.9  # the block was mapped, unmapped, and mapped again


def test_importing_the_library_changes_no_setting():
    code = ("import os, rtls_eval\n"
            "print(os.environ.get('ARROW_DEFAULT_MEMORY_POOL'), "
            "os.environ.get('NUMPY_MADVISE_HUGEPAGE'))")
    env = {k: v for k, v in os.environ.items()
           if k not in ("ARROW_DEFAULT_MEMORY_POOL", "NUMPY_MADVISE_HUGEPAGE")}
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    assert out == ["None", "None"]


def test_the_engine_returns_free_memory_before_each_model_fit(monkeypatch):
    """evaluate() gives the heap's free memory back before each configuration's fit (what
    the last fit freed is not the next one's sizes), and not at all without models."""
    import importlib

    from conftest import SAMPLE

    ev = importlib.import_module("rtls_eval.engine.evaluate")  # the module, not the function

    calls: list[int] = []
    fitted: list[str] = []
    real_fit = ev._fit_or_record
    monkeypatch.setattr(ev, "release_free_memory", lambda: calls.append(len(fitted)) or True)
    monkeypatch.setattr(ev, "_fit_or_record",
                        lambda c, **kw: fitted.append(c.name) or real_fit(c, **kw))
    result = ev.evaluate(SAMPLE / "campaign.toml", bootstrap=20, compare=False)
    assert fitted == [c.name for c in result.configurations]
    assert calls == list(range(len(fitted)))  # one before each fit, none after
    calls.clear()
    ev.evaluate(SAMPLE / "campaign.toml", models=False)
    assert calls == []
