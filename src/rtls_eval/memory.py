"""The process's memory and allocator settings, in one place: what ``rtls-eval`` sets once
at start (:func:`configure_process`) and how much memory the process holds
(:func:`resident_memory`, :func:`room_for`).

Each setting is a default the user's own environment variable overrides, chosen on the
10^7-sample benchmark (benchmarks/README.md); the library itself changes nothing of a
process that imports it (a notebook, a service): only the CLI calls
:func:`configure_process`, before numpy and pyarrow load.
"""

from __future__ import annotations

import functools
import os
import sys
from typing import Any

#: Arrow's allocator for the CLI's process (and the Dask workers it starts), unless the
#: user's ``ARROW_DEFAULT_MEMORY_POOL`` says otherwise. Arrow's default, mimalloc, maps
#: fresh pages for each large table; on the 10^7-sample benchmark jemalloc (in pyarrow's
#: Linux wheels) or the system allocator cut the kernel time of ``fit`` from 5.8 to 2.8 s
#: and the peak memory by 0.35 GB (benchmarks/README.md).
ARROW_POOL = "jemalloc" if sys.platform == "linux" else "system"

#: numpy's transparent-hugepage advice for the CLI's process (and its Dask workers), unless
#: the user's ``NUMPY_MADVISE_HUGEPAGE`` says otherwise. With the kernel's common
#: ``defrag = madvise`` setting, each advised allocation may stall in direct memory
#: compaction: on the 2-core benchmark machine a fresh 0.8 GB array took 3.5-6.8 s with the
#: advice and 0.27-0.29 s without, and the kernel time of the 10^7-sample ``fit --no-models
#: --no-figures`` fell from 10.1 to 2.3 s (benchmarks/README.md).
NUMPY_HUGEPAGE = "0"

#: glibc's malloc arenas for the CLI's process, unless the user's ``MALLOC_ARENA_MAX`` says
#: otherwise. The threads a fit starts (the errors writer, the two threads of the GOF pass)
#: would each get an arena of their own, which keeps the blocks freed in it: on the
#: 10^7-sample benchmark 0.22 GB of the full fit's peak (1.40 -> 1.18 GB), and no slower
#: with one (benchmarks/README.md).
MALLOC_ARENAS = 1

#: Size [bytes] from which glibc's malloc maps a block of its own for the CLI's process
#: (``M_MMAP_THRESHOLD``), unless the user's ``MALLOC_MMAP_THRESHOLD_`` says otherwise.
#: glibc's own threshold stops at 32 MiB, below a 10^7-sample column of the 10^7-sample
#: benchmark's configurations (39 MB): every such temporary was mapped, first touched page
#: by page and unmapped on release, about 1.4 million page faults and 3-4 s of kernel time
#: in a full fit. Above the threshold, blocks come from the heap and are reused
#: (benchmarks/README.md).
MALLOC_MMAP_THRESHOLD = 256 << 20

#: Free memory [bytes] at the top of glibc's heap above which malloc returns it to the
#: system (``M_TRIM_THRESHOLD``) for the CLI's process, unless the user's
#: ``MALLOC_TRIM_THRESHOLD_`` says otherwise: large enough that a step's temporaries are
#: reused by the next one instead of being returned and faulted in again;
#: :func:`release_free_memory` returns what is free between the steps that would otherwise
#: keep it at the run's peak.
MALLOC_TRIM_THRESHOLD = 128 << 20

#: ``mallopt``'s parameters (glibc's malloc.h).
M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
M_ARENA_MAX = -8


@functools.cache
def _glibc() -> Any:
    """The C library's handle where it is glibc on Linux (``mallopt``, ``malloc_trim``),
    else None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.mallopt.restype = ctypes.c_int
        libc.malloc_trim.argtypes = (ctypes.c_size_t,)
        libc.malloc_trim.restype = ctypes.c_int
    except (OSError, AttributeError):  # another C library (musl has no malloc_trim)
        return None
    return libc


def _mallopt(parameter: int, value: int, variable: str) -> bool:
    """``mallopt(parameter, value)`` unless the user set ``variable`` (glibc read it at
    start) or the C library is not glibc; True when done."""
    if variable in os.environ:
        return False
    libc = _glibc()
    return libc is not None and libc.mallopt(parameter, value) == 1


def limit_malloc_arenas() -> bool:
    """Limit glibc's malloc to :data:`MALLOC_ARENAS` arenas for the rest of the process
    (threads started later share them); True when done. Nothing on another C library or
    system, or when the user set ``MALLOC_ARENA_MAX`` (glibc read it at start)."""
    return _mallopt(M_ARENA_MAX, MALLOC_ARENAS, "MALLOC_ARENA_MAX")


def keep_freed_blocks() -> tuple[bool, bool]:
    """Set glibc's mapping and trimming thresholds (:data:`MALLOC_MMAP_THRESHOLD`,
    :data:`MALLOC_TRIM_THRESHOLD`) for the rest of the process; (mapping, trimming): True
    where set. Nothing where the user's variable says otherwise or the C library is not
    glibc."""
    return (_mallopt(M_MMAP_THRESHOLD, MALLOC_MMAP_THRESHOLD, "MALLOC_MMAP_THRESHOLD_"),
            _mallopt(M_TRIM_THRESHOLD, MALLOC_TRIM_THRESHOLD, "MALLOC_TRIM_THRESHOLD_"))


def release_free_memory() -> bool:
    """Return the C heap's free memory to the system (glibc's ``malloc_trim(0)``: the top
    of the heap and the free pages inside it); True when some was returned. The engine
    calls it before each configuration's model fit (the last one's temporaries are not
    the next one's sizes) and the writer before the figures; a no-op on other C
    libraries."""
    libc = _glibc()
    return libc is not None and libc.malloc_trim(0) == 1


def configure_process() -> dict[str, str]:
    """Apply the settings above to this process (call once, before numpy and pyarrow load:
    each reads its variable once); the user's own variables win. Returns what is in effect.

    The environment variables are inherited by the processes the run starts (the figure
    worker, Dask's local workers)."""
    os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", ARROW_POOL)
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", NUMPY_HUGEPAGE)
    arenas = limit_malloc_arenas()
    mapping, trimming = keep_freed_blocks()

    def said(variable: str, done: bool, value: int) -> str:
        return str(value) if done else os.environ.get(variable, "the C library's")

    return {"ARROW_DEFAULT_MEMORY_POOL": os.environ["ARROW_DEFAULT_MEMORY_POOL"],
            "NUMPY_MADVISE_HUGEPAGE": os.environ["NUMPY_MADVISE_HUGEPAGE"],
            "MALLOC_ARENA_MAX": said("MALLOC_ARENA_MAX", arenas, MALLOC_ARENAS),
            "MALLOC_MMAP_THRESHOLD_": said("MALLOC_MMAP_THRESHOLD_", mapping,
                                           MALLOC_MMAP_THRESHOLD),
            "MALLOC_TRIM_THRESHOLD_": said("MALLOC_TRIM_THRESHOLD_", trimming,
                                           MALLOC_TRIM_THRESHOLD)}


def resident_memory() -> tuple[int, int] | None:
    """(resident now, peak resident so far) of this process [bytes], or None where the
    system does not say (``/proc/self/status``: Linux)."""
    try:
        with open("/proc/self/status") as fh:
            kb = {k: int(v.split()[0]) for k, _, v in (ln.partition(":") for ln in fh)
                  if k in ("VmRSS", "VmHWM")}
    except (OSError, ValueError):
        return None
    if len(kb) < 2:
        return None
    return kb["VmRSS"] * 1024, kb["VmHWM"] * 1024


def room_for(extra: int, budget: int) -> bool:
    """Whether this process's resident memory now plus ``extra`` [bytes] stays within the
    larger of its peak so far and ``budget`` [bytes] (False where the system does not
    say): a helper process that would raise the run's peak is not started."""
    mem = resident_memory()
    if mem is None:
        return False
    rss, peak = mem
    return rss + extra <= max(peak, budget)
