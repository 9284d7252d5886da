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
    # the docstrings' Sphinx roles are cross-references (docs/_ext/sphinx_roles.py), never
    # printed literally
    for page in (tmp_path / "site").rglob("*.html"):
        text = page.read_text()
        for role in (":class:", ":func:", ":mod:", ":meth:", ":data:", ":attr:"):
            assert role not in text, f"{role} in {page.relative_to(tmp_path)}"
    assert 'href="#rtls_eval.results.CampaignResult"' in api
    for path in ("engine.trajectories.compare", "engine.trajectories.detect",
                 "output.views.Tables", "output.views.Plots",
                 "detection.evaluate_detections", "engine.registration.umeyama", "tracking"):
        assert f'id="rtls_eval.{path}"' in api, path
    # the notebooks are pages of the site, with the outputs they are stored with
    for nb, shown in (("01-campaign-walkthrough", "Table 3 — accuracy statistics"),
                      ("02-lgv-localizers", "availability"),
                      ("03-digital-twin", "checks pass")):
        page = (tmp_path / "site" / "notebooks" / nb / "index.html").read_text()
        assert "data:image/png;base64," in page and shown in page, nb


def test_citation_and_license_exist():
    cff = (REPO / "CITATION.cff").read_text()
    assert "cff-version: 1.2.0" in cff and "IEEE Access" in cff and "Automated Guided" in cff
    assert (REPO / "LICENSE").read_text().startswith("MIT License")
