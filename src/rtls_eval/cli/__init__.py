"""``rtls-eval``: the command-line interface (typer + rich).

Thin by design: each command parses its arguments, calls one library function and renders
the result. :mod:`rtls_eval.cli._app` holds the app and imports no command; the command
modules below register themselves on it when imported.
"""

from __future__ import annotations

import sys
import traceback

from rich.markup import escape

from rtls_eval.cli import cameras, evaluate, lgv, mqtt, regress, simulate, store  # noqa: F401
from rtls_eval.cli._app import State, app, err_console
from rtls_eval.exceptions import RtlsEvalError


def main(argv: list[str] | None = None) -> None:
    """Console-script entry point: runs the app, turning rtls_eval errors into exit 1.

    Usage errors are handled by typer (exit 2); an :class:`RtlsEvalError` prints one line
    (the traceback too with ``--debug``) and exits 1.
    """
    try:
        app(args=argv, prog_name="rtls-eval")
    except RtlsEvalError as exc:
        if State.debug:
            traceback.print_exc()
        err_console.print(f"[red]error:[/] {escape(str(exc))}", highlight=False)
        sys.exit(1)


__all__ = ["app", "main"]
