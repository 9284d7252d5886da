"""Data that ships inside the package: the sample campaign and the reference tables.

Read with :mod:`importlib.resources`, so an installed wheel (not only a source checkout)
finds them:

- ``sample/`` — the bundled sample campaign (``rtls-eval fit`` with no manifest);
- ``reference/<name>.json`` — the papers' published numbers and a frozen run of the sample,
  the references of ``rtls-eval regress`` (see :data:`BUNDLED_REFERENCES`);
- ``schemas/`` — the JSON Schemas of results.json and models.json.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from rtls_eval.exceptions import InputError

#: Bundled reference tables by name: what each one is.
BUNDLED_REFERENCES: dict[str, str] = {
    "ieee-access-2024": "the published tables of Valiollahi et al., IEEE Access 2024",
    "lgv-aisy-2020": "the published figures of Monica & Ferrari, Adv. Intell. Syst. 2020",
    "sample-campaign": "a frozen run of the bundled sample campaign",
}


def _dir(name: str) -> Path:
    root = resources.files(__name__) / name
    path = Path(str(root))
    if not path.is_dir():  # pragma: no cover - a zipped install; rtls_eval is not zip-safe
        raise InputError(f"bundled data folder {name!r} not found in the installed package",
                         path=str(root))
    return path


def data_file(relative: str) -> Path:
    """A file of the package data (``schemas/results.schema.json``, ...)."""
    p = _dir(relative.split("/", 1)[0]) / relative.split("/", 1)[1]
    if not p.is_file():
        raise InputError(f"bundled file {relative!r} not found in the installed package",
                         path=str(p))
    return p


def sample_dir() -> Path:
    """Folder of the bundled sample campaign."""
    return _dir("sample")


def sample_manifest() -> Path:
    """Manifest of the bundled sample campaign (``sample/campaign.toml``)."""
    return sample_dir() / "campaign.toml"


def reference_path(name: str) -> Path:
    """A bundled reference by name (``ieee-access-2024``, ``lgv-aisy-2020``,
    ``sample-campaign``; a ``.json`` suffix is accepted).

    Raises
    ------
    InputError
        Not a bundled name (the names are listed).
    """
    stem = name.removesuffix(".json")
    if stem not in BUNDLED_REFERENCES:
        raise InputError(f"{name!r} is neither a file nor a bundled reference; bundled: "
                         f"{', '.join(BUNDLED_REFERENCES)}", field="--reference")
    return _dir("reference") / f"{stem}.json"
