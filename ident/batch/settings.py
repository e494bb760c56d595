"""What the rows of a flight depend on: the sha256 of its bytes (:func:`content_hash`) and of the settings it was
identified with (:func:`settings_of`: profile, ``--set``, topic map, ``--ignore-quality``). A re-run skips a flight
whose content and settings hashes are both in the table."""

from __future__ import annotations

import hashlib
import os
import stat
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from palletrone_logs import PalletroneError
from palletrone_logs.errors import UnknownFormatError
from palletrone_logs.outputs import file_kind
from replay.params import load_params

HASH_CHUNK = 1 << 20  # bytes read at a time when hashing


def _not_regular(path: Path, mode: int) -> UnknownFormatError:
    return UnknownFormatError(path, f"not a regular file ({file_kind(mode)}); not opened")


def _open_regular(f: Path) -> Any:
    """``f`` opened for reading in binary; anything but a regular file (a FIFO, a socket, a device) is refused
    (:class:`UnknownFormatError`) before it is opened — and opened without blocking, then checked again, in case it
    was replaced in between — so that reading it can never block forever."""
    st = os.stat(f)
    if not stat.S_ISREG(st.st_mode):
        raise _not_regular(f, st.st_mode)
    fd = os.open(f, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _not_regular(f, st.st_mode)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def content_hash(path: str | Path) -> str:
    """sha256 (hex) of a log's bytes; for a directory (a rosbag2 bag), of its files in sorted order, each file's
    path relative to the directory followed by its bytes. Anything but a regular file (a FIFO…; also inside a bag)
    is refused (:class:`UnknownFormatError`), never opened; a file that cannot be read raises ``OSError``."""
    p = Path(path)
    h = hashlib.sha256()
    is_dir = p.is_dir()
    # a bag's files: everything but its sub-directories (and dangling links), so that a FIFO in it is refused
    files = sorted((f for f in p.rglob("*") if f.exists() and not f.is_dir()),
                   key=lambda f: f.relative_to(p).as_posix()) if is_dir else [p]
    for f in files:
        if is_dir:
            h.update(f.relative_to(p).as_posix().encode() + b"\0")
        with _open_regular(f) as fh:
            while chunk := fh.read(HASH_CHUNK):
                h.update(chunk)
    return h.hexdigest()


def settings_of(profile: str, overrides: Sequence[str], topics: str | None,
                ignore_quality: bool = False) -> tuple[str, str]:
    """What the rows of a flight depend on besides its content: a readable line and its hash (sha256 of the
    resolved parameter set, the topic map's bytes and ``--ignore-quality`` when given), so that a re-run with other
    parameters recomputes."""
    params = load_params(profile, overrides)
    text = f"profile={profile}; set={','.join(overrides) or '-'}; topics={topics or '-'}"
    h = hashlib.sha256(repr(params).encode())
    if ignore_quality:  # only then part of the settings: the hashes of earlier tables stay valid
        text += "; ignore-quality"
        h.update(b"ignore-quality")
    if topics:
        h.update(Path(topics).read_bytes())
    return text, h.hexdigest()


def hash_entry(path: str) -> tuple[str | None, str | None]:
    """(content hash, None), or (None, the error) when the file cannot be read (or is no regular file)."""
    try:
        return content_hash(path), None
    except PalletroneError as err:
        return None, error_text(err, path)
    except OSError as err:
        return None, f"{path}: cannot read ({err.strerror or err})"



def error_text(err: BaseException, path: str) -> str:
    """The one line of an error row: our errors as they are (naming ``path``), anything else an internal error."""
    if isinstance(err, PalletroneError):
        text = str(err)
        return text if path in text else f"{path}: {text}"
    return f"{path}: internal error: {type(err).__name__}: {err}"

