"""``python -m rtls_eval``: the ``rtls-eval`` command."""

from rtls_eval.cli import main

if __name__ == "__main__":
    main()
