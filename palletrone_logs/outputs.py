"""Checks on the files a command reads and writes, before it opens or replaces them.

Every command that writes a file (``-o``, ``--junit``, ``--screenshot``…) calls :func:`check_output` on it before it
starts the work, and writes it through :func:`palletrone_logs.atomic.atomic_path` (which checks again):

* an existing **directory** is never replaced (nor deleted): it is refused, as is any other existing thing that is not
  a regular file (a FIFO, a device such as ``/dev/null``, a socket);
* an existing regular file is replaced only atomically (a temporary name beside it, then ``os.replace``);
* the output must not be one of the command's **inputs** (the same file by device and inode, so also through a
  symbolic or hard link), nor inside an input rosbag2 directory;
* the output directory must exist and be writable, and the name must fit the file system's limit.

Every log a command reads is checked by :func:`check_input` before it is opened (in
:func:`palletrone_logs.readers.detect`): only a regular file or a directory is read, so a FIFO, a socket or a device
is refused instead of blocking forever (or reading ``/dev/zero`` without end).
"""

from __future__ import annotations

import os
import stat
from collections.abc import Iterable
from pathlib import Path

from .errors import LogError, LogNotFoundError, OutputError, UnknownFormatError

NAME_MAX = 255  # bytes in one path component on every file system we write to (ext4, xfs, btrfs, tmpfs, NTFS)


def file_kind(mode: int) -> str:
    """What an ``st_mode`` is, as words for a message: ``"a FIFO"``, ``"a directory"``, ``"a character device"``…"""
    for test, words in ((stat.S_ISREG, "a regular file"), (stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"),
                        (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                        (stat.S_ISBLK, "a block device"), (stat.S_ISLNK, "a symbolic link")):
        if test(mode):
            return words
    return "not a file of a known type"


def _reason(err: OSError) -> str:
    return err.strerror or str(err) or type(err).__name__


def check_input(path: str | Path) -> os.stat_result:
    """``os.stat`` of the log ``path`` (following links); raises unless it is a regular file or a directory.

    Raises :class:`LogNotFoundError` when it does not exist, :class:`UnknownFormatError` for a FIFO, socket or
    device (never opened: opening a FIFO blocks until a writer comes), :class:`LogError` when it cannot be looked at."""
    p = Path(path)
    try:
        st = os.stat(p)
    except FileNotFoundError as err:
        raise LogNotFoundError(p, "no such file or directory") from err
    except OSError as err:
        raise LogError(p, f"cannot read: {_reason(err)}") from err
    if not (stat.S_ISREG(st.st_mode) or stat.S_ISDIR(st.st_mode)):
        raise UnknownFormatError(p, f"not a regular file ({file_kind(st.st_mode)}); a log must be a file or a "
                                    "rosbag2 directory (save a piped log to a file first)")
    return st


def _same(a: os.stat_result, b: os.stat_result) -> bool:
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)


def _within(path: Path, directory: Path) -> bool:
    try:
        path.resolve().relative_to(directory.resolve())
    except (ValueError, OSError, RuntimeError):
        return False
    return True


def check_output(target: str | Path, inputs: Iterable[str | Path | None] = ()) -> Path:
    """Refuse ``target`` as an output unless writing it there loses nothing; returns it as a :class:`Path`.

    ``inputs``: the files (and rosbag2 directories) the command reads; ``None`` and names that do not exist are
    passed over. Raises :class:`OutputError` naming ``target`` when: its directory does not exist or is not writable;
    its name is longer than the file system allows; it exists as a directory or anything else that is not a regular
    file; it is one of ``inputs`` (same device and inode: also through a link) or lies inside an input directory."""
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if not parent.is_dir():
        problem = "does not exist" if not parent.exists() else "is not a directory"
        raise OutputError(target, f"output directory {parent} {problem}")
    size = len(os.fsencode(target.name))
    if size > NAME_MAX:
        raise OutputError(target, f"the file name is {size} bytes, longer than the file system allows "
                                  f"({NAME_MAX}); use a shorter name")
    try:
        st: os.stat_result | None = os.stat(target)
    except FileNotFoundError:
        st = None  # nothing there (or a dangling link, which the rename replaces)
    except OSError as err:
        raise OutputError(target, f"cannot look at the output: {_reason(err)}") from err
    if st is not None and not stat.S_ISREG(st.st_mode):
        kind = file_kind(st.st_mode)
        raise OutputError(target, f"is {kind}; refusing to replace it" + (
            "" if stat.S_ISDIR(st.st_mode) else " (the output must be a regular file)"))
    for inp in inputs:
        if inp is None:
            continue
        ip = Path(inp)
        try:
            ist = os.stat(ip)
        except OSError:
            continue  # not there (a profile name, say): nothing to lose
        if st is not None and _same(st, ist):
            same = "" if os.path.abspath(ip) == os.path.abspath(target) else f" ({ip})"
            raise OutputError(target, f"is the input{same}; refusing to overwrite it (write to another name)")
        if stat.S_ISDIR(ist.st_mode) and _within(parent, ip):
            raise OutputError(target, f"is inside the input directory {ip}; refusing to write into it")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(target, f"output directory {parent} is not writable")
    return target
