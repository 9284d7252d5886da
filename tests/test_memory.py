"""The memory settings in one module (rtls_eval.memory): what the CLI sets once, what it
leaves to the user, and how the process's memory is read."""

from __future__ import annotations

import json
import os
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
    env = {k: v for k, v in os.environ.items()
           if k not in ("ARROW_DEFAULT_MEMORY_POOL", "NUMPY_MADVISE_HUGEPAGE",
                        "MALLOC_ARENA_MAX")}
    got = json.loads(subprocess.run([sys.executable, "-c", code], env=env, check=True,
                                    capture_output=True, text=True).stdout)
    assert got["ARROW_DEFAULT_MEMORY_POOL"] == memory.ARROW_POOL
    assert got["NUMPY_MADVISE_HUGEPAGE"] == memory.NUMPY_HUGEPAGE
    if sys.platform.startswith("linux"):
        assert got["MALLOC_ARENA_MAX"] == str(memory.MALLOC_ARENAS)
    mine = {**env, "ARROW_DEFAULT_MEMORY_POOL": "system", "NUMPY_MADVISE_HUGEPAGE": "1",
            "MALLOC_ARENA_MAX": "4"}
    got = json.loads(subprocess.run([sys.executable, "-c", code], env=mine, check=True,
                                    capture_output=True, text=True).stdout)
    assert got == {"ARROW_DEFAULT_MEMORY_POOL": "system", "NUMPY_MADVISE_HUGEPAGE": "1",
                   "MALLOC_ARENA_MAX": "4"}


def test_importing_the_library_changes_no_setting():
    code = ("import os, rtls_eval\n"
            "print(os.environ.get('ARROW_DEFAULT_MEMORY_POOL'), "
            "os.environ.get('NUMPY_MADVISE_HUGEPAGE'))")
    env = {k: v for k, v in os.environ.items()
           if k not in ("ARROW_DEFAULT_MEMORY_POOL", "NUMPY_MADVISE_HUGEPAGE")}
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True,
                         capture_output=True, text=True).stdout.split()
    assert out == ["None", "None"]
