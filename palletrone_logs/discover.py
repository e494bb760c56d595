"""Finding the flight logs under some paths: the one search ``palletrone-ident batch``, ``palletrone-ident regress``
and the multi-flight review (``palletrone-review DIR``) share.

>>> from palletrone_logs.discover import find_logs
>>> find_logs(["flights/"])             # doctest: +SKIP
[PosixPath('flights/a.mcap'), PosixPath('flights/day2/bag')]

A file named on the command line is always a log (an unreadable one gives its error where it is read); in directories
(searched recursively, hidden entries skipped) every file with a log suffix (``.mcap .bag .db3 .parquet .csv .txt``
…: :data:`palletrone_logs.readers.SUFFIX_FORMAT`) or whose content :func:`palletrone_logs.detect` recognises, and every
rosbag2 directory (one log). The search survives the file system's faults (symlink cycles, directories that cannot be
listed, FIFOs named like logs): see :func:`find_logs`.
"""

from __future__ import annotations

import errno
import os
import stat
from collections.abc import Sequence
from pathlib import Path

from .errors import LogNotFoundError, PalletroneError
from .readers import SUFFIX_FORMAT, detect

__all__ = ["find_logs"]


def _is_log(p: Path) -> bool:
    """A log by its suffix (one of the formats palletrone_logs reads: a broken one gives an error row) or, without
    such a suffix, by its content."""
    if p.suffix.lower() in SUFFIX_FORMAT:
        return True
    try:
        detect(p)
    except PalletroneError:
        return False
    except OSError:
        return True  # a log we cannot read: an error row says so
    return True


def find_logs(paths: Sequence[str | Path], exclude: Sequence[Path] = (),
              warnings: list[str] | None = None) -> list[Path]:
    """Every log under ``paths``, sorted, each once: a file given by name is always one (an error row tells when it
    is not readable); in directories, files with a log suffix (``palletrone_logs.readers.SUFFIX_FORMAT``) or a
    content :func:`palletrone_logs.detect` recognises, and rosbag2 directories (one log each, not searched further);
    hidden files and directories are skipped, and so are ``exclude``.

    Faults of the file system never stop the search: each real directory is searched once (by device and inode), so
    links back up the tree (``ln -s .. d/up``) end; a directory that cannot be listed (permission denied) is passed
    over with a warning appended to ``warnings``; a FIFO, socket or device named like a log (``x.mcap``) is one
    (its error row says it is not a regular file, and it is never opened), other such entries are skipped; an entry
    that cannot be looked at is one when it is named like a log (its error row says why), else a warning."""
    skip = {p.resolve() for p in exclude}
    found: dict[Path, Path] = {}
    searched: set[tuple[int, int]] = set()  # (st_dev, st_ino) of the directories searched

    def warn(text: str) -> None:
        if warnings is not None:
            warnings.append(text)

    def add(p: Path) -> None:
        r = p.resolve()
        if r not in skip:
            found.setdefault(r, p)

    def walk(d: Path, st: os.stat_result) -> None:
        if (st.st_dev, st.st_ino) in searched:
            return  # a link to a directory searched already (a symlink cycle, or two links to one place)
        searched.add((st.st_dev, st.st_ino))
        try:
            with os.scandir(d) as it:
                entries = sorted(it, key=lambda e: e.name)
        except OSError as err:
            warn(f"{d}: cannot list this directory ({err.strerror or err}); the logs in it, if any, are not in "
                 "the table")
            return
        if any(e.name == "metadata.yaml" and _entry_is_file(e) for e in entries):
            add(d)
            return
        for e in entries:
            if e.name.startswith("."):
                continue
            p = Path(e.path)
            named_like_log = p.suffix.lower() in SUFFIX_FORMAT
            try:
                if e.is_dir():
                    walk(p, e.stat())
                elif e.is_file():
                    if _is_log(p):
                        add(p)
                elif named_like_log:  # a FIFO, socket or device: an error row (a dangling link raises: skipped)
                    e.stat()
                    add(p)
            except FileNotFoundError:
                continue  # a dangling link, or an entry removed meanwhile
            except OSError as err:
                if named_like_log:
                    add(p)  # its error row says why it cannot be read
                else:
                    warn(f"{p}: cannot look at it ({err.strerror or err}); skipped")

    for raw in paths:
        p = Path(raw)
        try:
            st = os.stat(p)
        except OSError as err:
            if err.errno in (errno.ENOENT, errno.ENOTDIR, errno.ELOOP):
                raise LogNotFoundError(p, "no such file or directory") from err
            add(p)  # e.g. permission denied on a directory above it: its error row says so
            continue
        if stat.S_ISDIR(st.st_mode):
            walk(p, st)
        else:
            add(p)
    return sorted(found.values(), key=lambda q: str(q))


def _entry_is_file(e: os.DirEntry[str]) -> bool:
    """``e.is_file()`` (a regular file, following links), False when it cannot be looked at."""
    try:
        return e.is_file()
    except OSError:
        return False
