"""What keeps a batch's table consistent across runs: the resume journal (every finished flight kept beside the table
until the table is written, so that an interrupted or killed run resumes) and the table's lock (one run at a time per
table, ``fcntl.flock``).

Beside ``results.parquet``: ``.results.parquet.journal/`` (one small Parquet file per flight, each written
atomically; removed once the table is written) and ``.results.parquet.lock`` (held for the whole run; the kernel drops
the lock of a process that dies, so a killed run's lock file never blocks).
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd

from palletrone_logs import OutputError
from palletrone_logs.atomic import atomic_path

from .table import KEY_COLUMNS, records, to_frame

PROG = "palletrone-ident batch"
LOCK_WAIT_S = 3600.0  # default --lock-wait: how long a run waits for another run on the same table


def journal_dir(out: Path) -> Path:
    """Where a run keeps each flight it has finished until the table is written: ``.results.parquet.journal``
    beside ``results.parquet`` (hidden, so a search of that directory skips it); removed once the table is written."""
    return out.with_name(f".{out.name}.journal")


def journal_write(jdir: Path, rows: list[dict[str, Any]]) -> None:
    """Keep one identified flight's rows (no error) in the journal: one Parquet file per content and settings,
    written atomically (a run killed while writing it leaves no half entry)."""
    jdir.mkdir(exist_ok=True)
    name = f"{rows[0]['content_hash']}-{str(rows[0]['settings_hash'])[:16]}.parquet"
    with atomic_path(jdir / name) as tmp:
        to_frame(rows).to_parquet(tmp, index=False)


def journal_read(jdir: Path, settings_hash: str) -> list[dict[str, Any]]:
    """The rows an interrupted (or killed) run finished with these settings; an unreadable entry is passed over
    (its flight is identified again)."""
    rows: list[dict[str, Any]] = []
    for f in sorted(jdir.glob("*.parquet")) if jdir.is_dir() else []:
        try:
            df = pd.read_parquet(f)
        except Exception:  # an unreadable entry: that flight is simply computed again
            continue
        if set(KEY_COLUMNS) <= set(df.columns):
            rows += records(df[(df["settings_hash"] == settings_hash) & df["error"].isna()])
    return rows


LOCK_FDS: set[int] = set()  # the table locks this process holds (closed in forked workers)


def lock_path(out: Path) -> Path:
    """The lock a run holds on its table: ``.results.parquet.lock`` beside ``results.parquet`` (hidden)."""
    return out.with_name(f".{out.name}.lock")


def _lock_holder(path: Path) -> str:
    """Who holds the lock at ``path``, from what it wrote in it: ``"pid 1234"`` (``"pid 1234 on HOST"`` when that
    is another machine, sharing the directory)."""
    try:
        pid, _, host = path.read_text().strip().partition(" ")
    except (OSError, UnicodeDecodeError):
        pid, host = "", ""
    if not pid.isdigit():
        return "pid unknown"
    return f"pid {pid}" + (f" on {host}" if host and host != socket.gethostname() else "")


@contextlib.contextmanager
def table_lock(out: Path, wait_s: float) -> Iterator[None]:
    """Hold the lock of the table ``out`` (:func:`lock_path`, ``fcntl.flock``) for the whole run, the journal
    included, so that two runs on one table never write it at once (each would keep only its own rows).

    When another run holds it, wait for it to finish — up to ``wait_s`` seconds, saying so on stderr — then go on
    (that run's table is then read as the previous one, so both runs' flights end up in it); after ``wait_s``
    (at once with 0) an :class:`OutputError` names the table and the other run's pid. The kernel releases a lock
    when its process dies, so the lock file of a killed run never blocks. The file is removed when the run ends
    (while still locked; a run that finds it replaced or removed after locking it locks the new one)."""
    try:
        import fcntl
    except ImportError:  # no flock (Windows): runs on one table are not kept apart
        yield
        return
    path = lock_path(out)
    deadline = time.monotonic() + wait_s
    said = False
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        except OSError as err:
            raise OutputError(out, f"cannot create its lock {path.name}: {err.strerror or err}") from err
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise OutputError(out, f"cannot lock {path.name}: {err.strerror or err}") from err
            holder = _lock_holder(path)
            if time.monotonic() >= deadline:
                if wait_s <= 0:
                    raise OutputError(out, f"in use by another batch ({holder}); try again when it has finished, "
                                           "or give --lock-wait SECONDS to wait for it") from None
                raise OutputError(out, f"in use by another batch ({holder}) for more than {wait_s:g} s; try "
                                       "again when it has finished") from None
            if not said:
                print(f"{PROG}: {out} is in use by another batch ({holder}); waiting for it to finish (up to "
                      f"{wait_s:g} s, --lock-wait)", file=sys.stderr, flush=True)
                said = True
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
            continue
        try:
            mine, now = os.fstat(fd), os.stat(path)
            same = (mine.st_dev, mine.st_ino) == (now.st_dev, now.st_ino)
        except FileNotFoundError:
            same = False
        if not same:  # removed by the run that held it, after we opened it: lock the file now there
            os.close(fd)
            continue
        break
    LOCK_FDS.add(fd)
    try:
        with contextlib.suppress(OSError):  # who holds it, for the message of a run that waits (not essential)
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        LOCK_FDS.discard(fd)
        os.close(fd)

