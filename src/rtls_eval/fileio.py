"""File faults as one-line errors, and outputs that are complete or absent.

- :func:`reading` turns what a damaged or unreadable input raises (a truncated gzip's
  ``EOFError``, ``OSError``, a decode error) into an :class:`~rtls_eval.exceptions.InputError`
  naming the file;
- :func:`atomic_write` writes a file to a temporary sibling and renames it into place;
- :func:`staged_folder` builds an output folder beside its target and swaps it in only
  when everything in it was written, so a run that fails (an exception, a full disk,
  Ctrl-C) leaves the previous complete folder, never a mix.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TypeVar

from rtls_eval.exceptions import InputError, OutputError

T = TypeVar("T")

#: What a damaged input raises beside OSError.
DAMAGED = (EOFError, zlib.error, UnicodeDecodeError)


def describe(exc: BaseException) -> str:
    """A short description of a file fault."""
    if isinstance(exc, EOFError):
        return "the file ends early (a truncated gzip or capture?)"
    if isinstance(exc, FileNotFoundError):
        return "file not found"
    if isinstance(exc, UnicodeDecodeError):
        return f"not text in the expected encoding ({exc.reason} at byte {exc.start})"
    if isinstance(exc, OSError):
        return exc.strerror or str(exc) or type(exc).__name__
    return str(exc) or type(exc).__name__


@contextlib.contextmanager
def reading(path: str | Path) -> Iterator[None]:
    """Turn a file fault while reading ``path`` into an InputError naming it."""
    try:
        yield
    except (OSError, *DAMAGED) as exc:
        if isinstance(exc, InputError):
            raise
        where = getattr(exc, "filename", None) or path
        what = describe(exc)
        raise InputError(what if what == "file not found" else f"cannot read: {what}",
                         path=where) from None


def umask() -> int:
    """The process's umask (read from /proc where it can be, so that no thread ever sees
    it changed; else set and restored at once)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _as_created(path: str | Path, *, folder: bool) -> None:
    """Give a staged entry the mode an ordinary ``open``/``mkdir`` would (0o666 or 0o777
    less the umask): ``tempfile`` creates them private (0o600, 0o700), and a rename keeps
    that, so a web server, a CI uploader or a colleague could not read the output."""
    os.chmod(path, (0o777 if folder else 0o666) & ~umask())


def _target(target: str | Path) -> Path:
    """The output path to stage against: a symlink is followed (the link stays, what it
    points to is replaced), and ``.`` or a relative path is made absolute."""
    t = Path(target)
    if t.is_symlink():
        t = t.resolve()
    return Path(os.path.abspath(t))


def _check_parent(target: Path) -> Path:
    parent = target.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the folder: {describe(exc)}", path=parent) from None
    if not os.access(parent, os.W_OK):
        raise OutputError("the folder is not writable", path=parent)
    return parent


def atomic_write(path: str | Path, data: bytes | str) -> Path:
    """Write ``data`` to ``path`` through a temporary sibling (complete or unchanged).

    Raises
    ------
    OutputError
        ``path`` is a folder, its folder cannot be made or written, or the write fails.
    """
    with staged_file(path) as tmp:
        tmp.write_bytes(data.encode("utf-8") if isinstance(data, str) else data)
    return Path(path)


@contextlib.contextmanager
def staged_file(path: str | Path) -> Iterator[Path]:
    """A temporary sibling of ``path`` to write (by any library) and rename into place."""
    given = Path(path)
    p = _target(given)
    if p.is_dir():
        raise OutputError("is a folder, not a file", path=given)
    parent = _check_parent(p)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.stem}.", suffix=f".partial{p.suffix}",
                                   dir=parent)
    except OSError as exc:
        raise OutputError(f"cannot create files here ({exc.strerror or describe(exc)})",
                          path=given) from None
    os.close(fd)
    try:
        yield Path(tmp)
        _as_created(tmp, folder=False)
        os.replace(tmp, p)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise OutputError(f"cannot write: {describe(exc)}", path=given) from None
        raise


@contextlib.contextmanager
def staged_folder(target: str | Path, *, owned: tuple[str, ...] = ()) -> Iterator[Path]:
    """Build the output folder ``target`` in a temporary sibling; swap it in on success.

    Parameters
    ----------
    target
        The folder to (re)place.
    owned
        Names a previous run writes in ``target``. An existing ``target`` holding anything
        else is refused, so that replacing it never deletes a user's files.

    Raises
    ------
    OutputError
        ``target`` is a file, holds foreign files, or cannot be written.
    """
    given = Path(target)
    t = _target(given)
    if t.exists() and not t.is_dir():
        raise OutputError("exists and is a file, not a folder", path=given)
    if t.is_dir() and owned:
        foreign = sorted(p.name for p in t.iterdir() if p.name not in owned)
        if foreign:
            raise OutputError(f"exists and holds files rtls-eval did not write "
                              f"({', '.join(foreign[:3])}); choose an empty or new folder",
                              path=given)
    parent = _check_parent(t)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{t.name}.", suffix=".partial", dir=parent))
    except OSError as exc:
        raise OutputError(f"cannot create files here ({exc.strerror or describe(exc)})",
                          path=given) from None
    # the working folder (``--out .``) or one that holds it cannot be swapped away from
    # under the shell that is in it: its entries are replaced one by one instead
    here = Path.cwd().resolve()
    in_place = t.exists() and (here == t.resolve() or t.resolve() in here.parents)
    try:
        yield tmp
        _as_created(tmp, folder=True)
        if in_place:
            for name in owned:
                entry = t / name
                if entry.is_dir() and not entry.is_symlink():
                    shutil.rmtree(entry)
                elif entry.exists() or entry.is_symlink():
                    entry.unlink()
            for entry in sorted(tmp.iterdir()):
                os.replace(entry, t / entry.name)
            tmp.rmdir()
            return
        old = None
        if t.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{t.name}.", suffix=".old", dir=parent))
            os.replace(t, old / t.name)
        os.replace(tmp, t)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(exc, OSError) and not isinstance(exc, InputError):
            where = getattr(exc, "filename", None) or given
            raise OutputError(f"cannot write: {describe(exc)}", path=where) from None
        raise


def read_bytes(path: str | Path) -> bytes:
    """The bytes of ``path`` (InputError naming it when it cannot be read)."""
    with reading(path):
        return Path(path).read_bytes()


def guarded(items: Iterable[T], path: str | Path) -> Iterator[T]:
    """Iterate ``items`` (read lazily from ``path``), file faults as InputError."""
    with reading(path):
        yield from items


@contextlib.contextmanager
def staged_entries(target: str | Path, *, last: str | None = None) -> Iterator[Path]:
    """Write files in a temporary sibling of the folder ``target``, then move each into
    ``target`` (replacing its namesake, leaving other files alone), ``last`` at the end.

    For folders that hold the user's files too (a campaign folder): the slow part (making
    the files) is staged, and the entry that makes the set usable (a manifest) arrives
    last.

    Raises
    ------
    OutputError
        ``target`` is a file, or cannot be written.
    """
    given = Path(target)
    t = _target(given)
    if t.exists() and not t.is_dir():
        raise OutputError("exists and is a file, not a folder", path=given)
    parent = _check_parent(t)
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{t.name}.", suffix=".partial", dir=parent))
    except OSError as exc:
        raise OutputError(f"cannot create files here ({exc.strerror or describe(exc)})",
                          path=given) from None
    try:
        yield tmp
        t.mkdir(parents=True, exist_ok=True)
        names = sorted(p.name for p in tmp.iterdir())
        if last in names:
            names = [n for n in names if n != last] + [last]
        for n in names:
            dst = t / n
            if dst.is_dir() and not dst.is_symlink():
                shutil.rmtree(dst)
            os.replace(tmp / n, dst)
    except BaseException as exc:
        if isinstance(exc, OSError) and not isinstance(exc, InputError):
            where = getattr(exc, "filename", None) or t
            raise OutputError(f"cannot write: {describe(exc)}", path=where) from None
        raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
