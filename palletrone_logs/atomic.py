"""The one way the project writes a file: :func:`atomic_path` yields a temporary name beside the target and renames
it into place on success, so a failure never leaves a partial file (and never replaces a directory or an input).
Every writer of every layer goes through it; it knows nothing of logs or formats."""

from __future__ import annotations

import contextlib
import os
import shutil
import sqlite3
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

from .errors import OutputError, PalletroneError

_ACTIVE: list[Path] = []  # temporary directories of the atomic_path blocks now open (innermost last)


def _tmp_prefix(name: str) -> str:
    """The start of the temporary directory's name: a dot, the target's name cut to 16 bytes, a dot. With the
    random part and ``.tmp`` the directory's name is at most 30 bytes, so a target name near the file-system limit
    (255 bytes) still fits: the file inside the directory has exactly the target's name."""
    return "." + os.fsencode(name)[:16].decode("utf-8", "ignore") + "."


def _mentions(err: BaseException, tmpdir: Path) -> bool:
    return str(tmpdir) in str(getattr(err, "filename", "") or "") or str(tmpdir) in str(err)


def _write_problem(err: BaseException, tmpdir: Path, target: Path) -> str:
    if isinstance(err, OSError) and err.strerror:
        return err.strerror
    return str(err).replace(str(tmpdir / target.name), str(target)).replace(str(tmpdir), str(target.parent))


@contextlib.contextmanager
def atomic_path(target: Path, directory: bool = False, inputs: Iterable[str | Path | None] = ()) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; on success rename it onto ``target``, on failure remove it.

    ``target`` is checked first (:func:`palletrone_logs.outputs.check_output`, with ``inputs``): an existing
    directory (or FIFO, device…) is refused, never removed, and so is an input; an existing regular file is replaced
    only by the rename. A failure to write (a full disk, a read-only or vanished directory, sqlite's "database or disk
    is full") becomes an :class:`OutputError` naming ``target``, not the temporary name, and leaves nothing behind.
    The yielded path has ``target``'s name, in a temporary directory beside it (``directory`` is accepted for old
    callers and changes nothing)."""
    from .outputs import check_output

    target = check_output(target, inputs)
    parent = target.parent if str(target.parent) else Path(".")
    try:
        tmpdir = Path(tempfile.mkdtemp(prefix=_tmp_prefix(target.name), suffix=".tmp", dir=parent))
    except OSError as err:
        raise OutputError(target, f"cannot create a file in {parent}: {err.strerror or err}") from err
    tmp = tmpdir / target.name
    _ACTIVE.append(tmpdir)
    try:
        try:
            yield tmp
        except PalletroneError:
            raise
        except (OSError, sqlite3.Error) as err:
            others = [d for d in _ACTIVE if d != tmpdir]
            if not _mentions(err, tmpdir) and any(_mentions(err, d) for d in others):
                raise  # another (enclosing) output's failure: that block names its own target
            raise OutputError(target, f"cannot write: {_write_problem(err, tmpdir, target)}") from err
        try:
            os.replace(tmp, target)
        except IsADirectoryError as err:  # a directory appeared there meanwhile: never replaced
            raise OutputError(target, "is a directory; refusing to replace it") from err
        except OSError as err:
            raise OutputError(target, f"cannot move the finished file into place: {err.strerror or err}") from err
    finally:
        _ACTIVE.remove(tmpdir)
        shutil.rmtree(tmpdir, ignore_errors=True)
