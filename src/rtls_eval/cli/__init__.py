"""``rtls-eval``: the command-line interface (typer + rich).

Thin by design: each command parses its arguments, calls one library function and renders
the result. :mod:`rtls_eval.cli._app` holds the app and imports no command; the command
modules below register themselves on it when imported.
"""

from __future__ import annotations

import os
import sys
import traceback

from rtls_eval._version import __version__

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


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: runs the app, turning rtls_eval errors into exit 1.

    Usage errors are handled by typer (exit 2); an :class:`RtlsEvalError` prints one line
    (the traceback too with ``--debug``) and exits 1. ``--version`` answers before the
    commands (and the scientific stack they import) are loaded.
    """
    args = sys.argv[1:] if argv is None else list(argv)
    if args == ["--version"]:
        sys.stdout.write(f"rtls-eval {__version__}\n")
        return
    # set before pyarrow and numpy load (each reads its variable once); the commands import the
    # library (numpy, scipy, pandas, pyarrow) only when one runs
    os.environ.setdefault("ARROW_DEFAULT_MEMORY_POOL", ARROW_POOL)
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", NUMPY_HUGEPAGE)
    limit_malloc_arenas()
    from rich.markup import escape

    from rtls_eval.cli import (  # noqa: F401
        cameras,
        evaluate,
        lgv,
        locate,
        mqtt,
        regress,
        simulate,
        store,
        twin,
    )
    from rtls_eval.cli._app import EXIT_FAILED, State, app, err_console, report_fatal
    from rtls_eval.exceptions import RtlsEvalError
    from rtls_eval.fileio import describe

    _handle_signals()
    try:
        app(args=argv, prog_name="rtls-eval")
    except (RtlsEvalError, OSError) as exc:
        if State.debug:
            traceback.print_exc()
        msg = str(exc)
        if isinstance(exc, OSError) and not isinstance(exc, RtlsEvalError):
            msg = f"{exc.filename}: {describe(exc)}" if exc.filename else describe(exc)
        if not report_fatal(msg):
            err_console.print(f"[red]error:[/] {escape(msg)}", highlight=False)
        sys.exit(EXIT_FAILED)


def _handle_signals() -> None:
    """SIGTERM is handled like Ctrl-C (raised in the main thread as
    :class:`~rtls_eval.exceptions.Terminated`, exit 143), and both are recorded, so that a
    reader whose library turned the interrupt into a parse error re-raises it as the
    interrupt it was. Commands that stop cleanly on SIGTERM (``record``, ``monitor``)
    install their own handler while they run."""
    import signal
    import threading

    from rtls_eval.exceptions import Terminated, note_interrupt

    if threading.current_thread() is not threading.main_thread():
        return

    def on_interrupt(signum: int, frame: object) -> None:
        note_interrupt(signum)
        raise KeyboardInterrupt

    def on_terminate(signum: int, frame: object) -> None:
        note_interrupt(signum)
        raise Terminated

    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, on_interrupt)
    signal.signal(signal.SIGTERM, on_terminate)


__all__ = ["main"]
