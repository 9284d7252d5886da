"""The process's memory and allocator settings, in one place: what ``rtls-eval`` sets once
at start (:func:`configure_process`) and how much memory the process holds
(:func:`resident_memory`, :func:`room_for`).

Each setting is a default the user's own environment variable overrides, chosen on the
10^7-sample benchmark (benchmarks/README.md); the library itself changes nothing of a
process that imports it (a notebook, a service): only the CLI calls
:func:`configure_process`, before numpy and pyarrow load.
"""

from __future__ import annotations

import os
import sys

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

#: ``mallopt``'s parameter for the most arenas (glibc's malloc.h).
M_ARENA_MAX = -8


def limit_malloc_arenas() -> bool:
    """Limit glibc's malloc to :data:`MALLOC_ARENAS` arenas for the rest of the process
    (threads started later share them); True when done. Nothing on another C library or
    system, or when the user set ``MALLOC_ARENA_MAX`` (glibc read it at start)."""
    if "MALLOC_ARENA_MAX" in os.environ or not sys.platform.startswith("linux"):
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt(M_ARENA_MAX, MALLOC_ARENAS) == 1


def configure_process() -> dict[str, str]:
    """Apply the settings above to this process (call once, before numpy and pyarrow load:
    each reads its variable once); the user's own variables win. Returns what is in effect.

    The environment variables are inherited by the processes the run starts (the figure
    worker, Dask's local workers)."""
    os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", ARROW_POOL)
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", NUMPY_HUGEPAGE)
    arenas = limit_malloc_arenas()
    return {"ARROW_DEFAULT_MEMORY_POOL": os.environ["ARROW_DEFAULT_MEMORY_POOL"],
            "NUMPY_MADVISE_HUGEPAGE": os.environ["NUMPY_MADVISE_HUGEPAGE"],
            "MALLOC_ARENA_MAX": (str(MALLOC_ARENAS) if arenas
                                 else os.environ.get("MALLOC_ARENA_MAX", "the C library's"))}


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
