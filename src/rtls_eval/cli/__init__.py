"""``rtls-eval``: the command-line interface (typer + rich).

Thin by design: each command parses its arguments, calls one library function and renders
the result. :mod:`rtls_eval.cli._app` holds the app and imports no command; the command
modules below register themselves on it when imported.
"""

from __future__ import annotations

import sys
import traceback

from rtls_eval._version import __version__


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
    # the commands import the library (numpy, scipy, pandas): only when one runs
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
    )
    from rtls_eval.cli._app import EXIT_FAILED, State, app, err_console
    from rtls_eval.exceptions import RtlsEvalError
    from rtls_eval.fileio import describe

    try:
        app(args=argv, prog_name="rtls-eval")
    except (RtlsEvalError, OSError) as exc:
        if State.debug:
            traceback.print_exc()
        msg = str(exc)
        if isinstance(exc, OSError) and not isinstance(exc, RtlsEvalError):
            msg = f"{exc.filename}: {describe(exc)}" if exc.filename else describe(exc)
        err_console.print(f"[red]error:[/] {escape(msg)}", highlight=False)
        sys.exit(EXIT_FAILED)


__all__ = ["main"]
