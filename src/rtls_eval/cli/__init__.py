"""``rtls-eval``: the command-line interface (typer + rich).

Thin by design: each command parses its arguments, calls one library function and renders
the result. :mod:`rtls_eval.cli._app` holds the app and imports no command; the command
modules below register themselves on it when imported.
"""

from __future__ import annotations

import sys
import traceback
from collections.abc import Callable
from typing import Any

from rtls_eval._version import __version__

#: The memory and allocator settings the CLI applies once (:mod:`rtls_eval.memory`).
from rtls_eval.memory import ARROW_POOL, NUMPY_HUGEPAGE, configure_process

__all__ = ["ARROW_POOL", "NUMPY_HUGEPAGE", "main"]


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
    # before pyarrow and numpy load (each reads its variable once); the commands import the
    # library (numpy, scipy, pandas, pyarrow) only when one runs
    configure_process()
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
    install their own handler while they run.

    A handler's exception raised while Python runs a weakref callback or a finalizer
    (the import system's module locks have one) is not raised but passed to
    ``sys.unraisablehook``, and the run would go on to exit 0: the signal is delivered
    again to the main thread (``_thread.interrupt_main``) until it lands in code that
    raises it."""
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
    if not isinstance(sys.unraisablehook, _Redeliver):
        sys.unraisablehook = _Redeliver(sys.unraisablehook)


class _Redeliver:
    """``sys.unraisablehook`` that delivers an interrupt again to the main thread when
    the handlers' exception was raised where Python cannot raise it (a weakref callback,
    a finalizer); any other unraisable exception goes to the hook it replaced."""

    #: How long the delivery waits [s]: the main thread has left this hook (a handler that
    #: ran in it would be lost again) and, almost always, the callback.
    DELAY_S = 0.002

    def __init__(self, previous: Callable[[Any], object]) -> None:
        self.previous = previous

    def __call__(self, info: Any) -> None:
        import signal
        import threading

        from rtls_eval.exceptions import Terminated, interrupted

        signum = interrupted()
        if isinstance(info.exc_value, (Terminated, KeyboardInterrupt)) and signum is not None:
            # from another thread: delivered here, the handler would raise in this hook
            # (a callback it lands in again comes back here)
            later = threading.Timer(self.DELAY_S, _interrupt_main, (signal.Signals(signum),))
            later.daemon = True
            later.start()
            return
        self.previous(info)


def _interrupt_main(signum: int) -> None:
    import _thread
    import signal

    _thread.interrupt_main(signal.Signals(signum))


__all__ = ["main"]
