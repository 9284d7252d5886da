"""``python -m rtls_eval.cli``: the ``rtls-eval`` command."""

from rtls_eval.cli import main

main()
