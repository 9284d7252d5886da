"""A griffe extension for the API reference: the Sphinx roles of rtls_eval's numpydoc
docstrings (``:func:`~rtls_eval.io.read_positions```, ``:class:`Campaign```) become
mkdocstrings cross-references where the name resolves inside the package to an object the
site renders (a ``::: identifier`` of a page under docs/, or a member of one), and inline
code where it does not (numpy, pandas, scipy: the docs are built without the internet, so
no inventories; internal helpers the reference leaves out). ``~`` shows the last part of
the name, as in Sphinx."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import griffe

#: The identifiers the site renders (``::: identifier`` lines of the pages).
RENDERED: frozenset[str] = frozenset(
    m.group(1) for page in (Path(__file__).resolve().parents[1]).glob("*.md")
    for m in re.finditer(r"^::: ([\w.]+)", page.read_text(encoding="utf-8"), re.M))


def rendered(path: str) -> bool:
    """Whether the site shows ``path`` (an identifier of a page, or a member of one)."""
    return any(path == r or path.startswith(r + ".") for r in RENDERED)


#: A Sphinx role: ``:kind:`target``` (``~`` for the short title, ``!`` for no link).
ROLE = re.compile(r":(?:py:)?(?:class|func|mod|meth|data|attr|exc|obj|const):`([~!]?)([^`]+)`")


def _full_name(obj: griffe.Object, target: str) -> str | None:
    """The package path ``target`` names from ``obj``'s scope, or None."""
    target = target.strip().rstrip("()")
    collection = obj.modules_collection
    for candidate in (target, f"{obj.package.path}.{target}"):
        try:
            collection.get_member(candidate)
        except (KeyError, ValueError, AttributeError, griffe.AliasResolutionError):
            continue
        return candidate
    scope: griffe.Object | None = obj if obj.is_module or obj.is_class else obj.parent
    while scope is not None:
        try:
            return scope.resolve(target)
        except (griffe.NameResolutionError, ValueError, KeyError):
            scope = scope.parent
    return None


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring of the loaded package."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        seen: set[int] = set()

        def walk(obj: griffe.Object) -> None:
            if id(obj) in seen:
                return
            seen.add(id(obj))
            if obj.docstring is not None and ":" in obj.docstring.value:
                obj.docstring.value = ROLE.sub(lambda m: _replace(obj, m), obj.docstring.value)
            for member in obj.members.values():
                if not member.is_alias:
                    walk(member)  # type: ignore[arg-type]

        walk(pkg)


def _replace(obj: griffe.Object, m: re.Match[str]) -> str:
    mark, target = m.group(1), m.group(2)
    title = target.split(".")[-1] if mark == "~" else target
    full = None if mark == "!" else _full_name(obj, target)
    return f"[`{title}`][{full}]" if full and _shown(obj, full) else f"`{title}`"


def _shown(obj: griffe.Object, full: str) -> bool:
    """Whether the page renders ``full``: an identifier of a page, or a public member with
    a docstring of one (mkdocstrings leaves members without a docstring out)."""
    if full in RENDERED:
        return True
    if not rendered(full) or any(part.startswith("_") for part in full.split(".")):
        return False
    try:
        target = obj.modules_collection.get_member(full)
    except (KeyError, ValueError, AttributeError, griffe.AliasResolutionError):
        return False
    try:
        return target.docstring is not None
    except griffe.AliasResolutionError:
        return False
