"""The second process of :func:`rtls_eval.output.plotting.save_figures`.

``python -m rtls_eval.output.figure_worker`` reads a pickle from its standard input: the
figures' data (:func:`~rtls_eval.output.plotting.figure_data`), the output folder, whether
to write SVG too, the names of the figures to draw and the starting process's matplotlib
rcParams (its style, so that both processes draw alike). It draws them with
:func:`~rtls_eval.output.plotting.draw_figures` and prints each file it wrote on a line of
its standard output. A failure exits with 1 and its traceback on standard error.

The pickle comes from the process that started this one (it is never read from anywhere
else).
"""

from __future__ import annotations

import pickle
import sys
from pathlib import Path


def main() -> int:
    """Draw the figures asked for on standard input; the exit code."""
    import matplotlib

    matplotlib.use("Agg")
    from rtls_eval.output.plotting import draw_figures

    result, out, svg, names, rc = pickle.loads(sys.stdin.buffer.read())
    with matplotlib.rc_context(rc):
        for p in draw_figures(result, Path(out), svg=svg, names=names):
            print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
