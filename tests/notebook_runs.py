"""Execute the notebooks of ``notebooks/`` as a reader would, with this interpreter's
rtls_eval; ``python tests/notebook_runs.py --write`` stores their outputs in the repository
(so that GitHub and the docs site show them), and the tests check that the stored outputs
are the ones this version of rtls_eval produces.

Only what a change of rtls_eval changes is compared: the text of every output (stream,
plain text, HTML, Markdown) and which outputs carry a figure; a figure's bytes depend on
matplotlib's version and fonts, not on rtls_eval.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS = REPO / "notebooks"
NAMES = ("01-campaign-walkthrough.ipynb", "02-lgv-localizers.ipynb", "03-digital-twin.ipynb")

#: Text that depends on where and when a notebook ran, not on what it computed.
_VOLATILE = (
    (re.compile(r"(/[\w.+-]+)+/(pytest-\d+|tmp\w*)/[\w./+-]*"), "<tmp>"),
    (re.compile(r"/tmp/[\w./+-]*"), "<tmp>"),
    (re.compile(r" at 0x[0-9a-f]+"), " at 0x…"),
    (re.compile(r"\d+(\.\d+)? ?(s|ms) elapsed"), "… elapsed"),
)


def execute(name: str, workdir: Path) -> Any:
    """The notebook ``name`` executed in ``workdir`` by a kernel of this interpreter."""
    import os

    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
    spec = workdir / "jupyter" / "kernels" / "rtls-eval-notebooks"
    spec.mkdir(parents=True, exist_ok=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3", "language": "python"}))
    old = os.environ.get("JUPYTER_PATH")
    os.environ["JUPYTER_PATH"] = str(workdir / "jupyter")
    try:
        NotebookClient(nb, kernel_name="rtls-eval-notebooks", timeout=600,
                       resources={"metadata": {"path": str(workdir)}}).execute()
    finally:
        if old is None:
            os.environ.pop("JUPYTER_PATH", None)
        else:
            os.environ["JUPYTER_PATH"] = old
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3",
                                 "language": "python"}
    return nb


#: A number printed to more digits than a change of numpy's or scipy's build can keep.
_LONG_NUMBER = re.compile(r"-?\d+\.\d{5,}(?:e[-+]?\d+)?")


def _text(value: Any) -> str:
    text = "".join(value) if isinstance(value, list) else str(value)
    for pattern, repl in _VOLATILE:
        text = pattern.sub(repl, text)
    return _LONG_NUMBER.sub(lambda m: f"{float(m.group()):.5g}", text)


def fingerprint(nb: Any) -> list[list[tuple[str, str]]]:
    """Per code cell, its outputs as (kind, text): what rtls_eval decides of them."""
    cells = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        outs = []
        for o in cell.get("outputs", []):
            kind = o["output_type"]
            if kind == "stream":
                outs.append((f"stream:{o['name']}", _text(o["text"])))
            elif kind == "error":
                outs.append(("error", f"{o['ename']}: {o['evalue']}"))
            else:
                data = o.get("data", {})
                for mime in ("text/html", "text/markdown", "text/plain"):
                    if mime in data:
                        text = _text(data[mime])
                        if "image/png" in data and mime == "text/plain":
                            text = re.sub(r"\d+x\d+", "WxH", text)  # <Figure size ...>
                        outs.append((mime, text))
                        break
                if "image/png" in data:
                    outs.append(("image/png", ""))
        cells.append(outs)
    return cells


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", action="store_true",
                        help="store the outputs in notebooks/ (else only check them)")
    args = parser.parse_args()
    import nbformat

    stale = []
    for name in NAMES:
        with tempfile.TemporaryDirectory() as d:
            nb = execute(name, Path(d))
        if args.write:
            nbformat.write(nb, NOTEBOOKS / name)
            print(f"{name}: outputs stored")
        elif fingerprint(nb) != fingerprint(nbformat.read(NOTEBOOKS / name, as_version=4)):
            stale.append(name)
    if stale:
        print("stored outputs are stale: " + ", ".join(stale)
              + " (python tests/notebook_runs.py --write)", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
