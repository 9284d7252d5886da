"""The documentation site (mkdocs + mkdocstrings from the numpydoc docstrings) builds with
--strict: a broken link, a missing page or an unresolvable API reference fails the tests."""

from __future__ import annotations

import subprocess
import sys

from conftest import REPO


def test_docs_build_strict(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                        str(tmp_path / "site")], cwd=REPO, capture_output=True, text=True,
                       check=False, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in ("evaluate", "ErrorData", "fit_gamma", "ErrorModel", "locate_nlls"):
        assert name in api
    assert "Time on each" not in api  # sanity: this is the API page, not the CLI help


def test_citation_and_license_exist():
    cff = (REPO / "CITATION.cff").read_text()
    assert "cff-version: 1.2.0" in cff and "IEEE Access" in cff and "Automated Guided" in cff
    assert (REPO / "LICENSE").read_text().startswith("MIT License")
