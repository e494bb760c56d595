"""``palletrone-ident batch``: identify every flight under some paths into one table, and plot the trend.

    palletrone-ident batch PATH... -o results.parquet [--jobs N | --dask-scheduler ADDRESS] [--force]
                           [--topics F] [--profile NAME] [--set K=V ...] [--lock-wait SECONDS] [--debug]

Every log under the paths is identified with :func:`ident.cli.identify`: a file named on the command line; in
directories (searched recursively, hidden entries skipped) every file with a log suffix (``.mcap .bag .db3 .parquet
.csv .txt``; a broken one gives an error row) or whose content :func:`palletrone_logs.detect` recognises, and every
rosbag2 directory (one log). The search survives the file system's faults: each real directory is searched once
(symlink cycles end), a directory that cannot be listed is a warning (stderr and the summary) and the batch goes on
without it, a file that cannot be read is an error row, and a FIFO, socket or device named like a log is an error
row ("not a regular file") without ever being opened (other such entries are skipped). The table has one row
per flight and mass segment: the file (absolute path), the sha256 of its content, the flight's start and duration,
every identified quantity with its uncertainty, the warnings and, for a flight that could not be identified, the
error (one row, the quantities empty). Table and plot are written atomically (temporary names, renamed when both
are complete): an interrupted or failed run never leaves a partial file, and the previous table stays as it was (an
interrupted run writes no table).

Running again with the same output skips flights already in it (by content hash and the same parameters) and keeps
their rows; flights that failed before are tried again; ``--force`` recomputes everything. Until the table is written,
each finished flight is kept in a journal beside it (``.results.parquet.journal/``, one small Parquet file per flight,
written atomically): a run that is interrupted or killed leaves the table as it was (no partial output), and the next
run with the same output resumes — the journal's flights count as done — and removes the journal once the table is
written. A trend plot across the flights (mass per segment with error bars, CoM, inertia, pHRI fidelity) is written
beside the table (``results.trend.png``).

One run at a time per table: a run holds a lock beside it (``.results.parquet.lock``, ``fcntl.flock``) from before
it reads the table and the journal until it has written them. A second run on the same table waits for the first
(saying so on stderr, up to ``--lock-wait`` seconds, default 3600), then reads the table the first wrote, so the
flights of both runs end up in it; past the wait (at once with ``--lock-wait 0``) it exits 2 naming the table and
the other run's pid. The kernel drops the lock of a process that dies, so a killed run's lock file never blocks.

The work of one flight is :func:`identify_file`, which never raises for a bad file (it returns an error row). It is
what runs everywhere: in this process (``--jobs 1``, the default), in local worker processes (``--jobs N``,
:class:`PoolRunner`: a worker that dies — ``kill -9``, the out-of-memory killer — costs only its own flight, which is
tried once more in a fresh worker and is an error row saying how the worker died if that one dies too), or on an
existing Dask cluster (``--dask-scheduler ADDRESS``, a :class:`distributed.Client`; the workers must see the files
under the same paths).

Exit status: 0 when the batch is done, also when some flights failed (they are error rows; the summary counts them);
2 on unusable usage (no logs found, a path that does not exist, an output that cannot be written, bad parameters, an
unreachable scheduler, the table in use by another run past ``--lock-wait``); 130 when interrupted (nothing written).
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import errno
import hashlib
import math
import multiprocessing
import os
import shutil
import signal
import socket
import stat
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from palletrone_logs import OutputError, PalletroneError, clikit, detect, load
from palletrone_logs.errors import LogNotFoundError, UnknownFormatError
from palletrone_logs.mapping import load_topic_map
from palletrone_logs.outputs import check_output, file_kind
from palletrone_logs.readers import SUFFIX_FORMAT
from palletrone_logs.writers import atomic_path
from replay.params import apply_overrides, load_profile

from .report import identify

PROG = "palletrone-ident batch"
HASH_CHUNK = 1 << 20
LOCK_WAIT_S = 3600.0  # default --lock-wait: how long a run waits for another run on the same table
# the columns of the table, in order (columns of a future report item, e.g. ``rendered_admittance``, come after)
COLUMNS = [
    "file", "content_hash", "format", "start_time", "duration_s", "n_segments", "segment",
    "t_start_s", "t_end_s", "mass_kg", "mass_std_kg",
    "mass_force_balance_kg", "mass_force_balance_std_kg", "mass_dob_bias_kg", "mass_dob_bias_std_kg",
    "mass_vertical_ls_kg", "mass_vertical_ls_std_kg",
    "com_x_m", "com_y_m",
    "J_xx_kgm2", "J_yy_kgm2", "J_zz_kgm2", "J_xx_std_kgm2", "J_yy_std_kgm2", "J_zz_std_kgm2",
    "J_xx_identifiable", "J_yy_identifiable", "J_zz_identifiable",
    "excitation_snr_x", "excitation_snr_y", "excitation_snr_z", "inertia_condition_number", "torque_source",
    "handle_arm_m", "handle_arm_source", "wrench_source",
    "frf_axis", "frf_input", "frf_band_lo_hz", "frf_band_hi_hz", "frf_points",
    "frf_mag_dev_db_rms", "frf_mag_dev_db_max", "frf_phase_dev_deg_rms", "frf_phase_dev_deg_max",
    "frf_model_mag_dev_db_rms", "frf_model_phase_dev_deg_rms",
    "warnings", "n_warnings", "error", "settings", "settings_hash",
]
INT_COLUMNS = ("n_segments", "segment", "frf_points", "n_warnings")
BOOL_COLUMNS = ("J_xx_identifiable", "J_yy_identifiable", "J_zz_identifiable")
KEY_COLUMNS = ("file", "content_hash", "error", "settings_hash", "segment")  # what resuming reads of a table
STR_COLUMNS = ("file", "content_hash", "format", "start_time", "torque_source", "handle_arm_source", "wrench_source",
               "frf_axis", "frf_input", "warnings", "error", "settings", "settings_hash")


# -- one flight ----------------------------------------------------------------------------------------------------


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
    params = apply_overrides(load_profile(profile), overrides)
    text = f"profile={profile}; set={','.join(overrides) or '-'}; topics={topics or '-'}"
    h = hashlib.sha256(repr(params).encode())
    if ignore_quality:  # only then part of the settings: the hashes of earlier tables stay valid
        text += "; ignore-quality"
        h.update(b"ignore-quality")
    if topics:
        h.update(Path(topics).read_bytes())
    return text, h.hexdigest()


def _hash_entry(path: str) -> tuple[str | None, str | None]:
    """(content hash, None), or (None, the error) when the file cannot be read (or is no regular file)."""
    try:
        return content_hash(path), None
    except PalletroneError as err:
        return None, _error_text(err, path)
    except OSError as err:
        return None, f"{path}: cannot read ({err.strerror or err})"


def _num(x: Any) -> float:
    """A report number as a float (None, i.e. not identified, is NaN)."""
    return float("nan") if x is None else float(x)


def _flatten_extra(prefix: str, obj: Any, out: dict[str, Any]) -> None:
    """Scalars of a report item (nested dicts joined with ``_``, short lists indexed) into ``out``."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten_extra(f"{prefix}_{k}", v, out)
    elif isinstance(obj, list | tuple):
        if len(obj) <= 6:
            for i, v in enumerate(obj):
                _flatten_extra(f"{prefix}_{i}", v, out)
    elif isinstance(obj, bool | str):
        out[prefix] = obj
    elif obj is None or isinstance(obj, int | float):
        out[prefix] = _num(obj)
    elif hasattr(obj, "__float__"):  # numpy scalars
        out[prefix] = float(obj)


def report_rows(rep: dict[str, Any]) -> list[dict[str, Any]]:
    """The rows (one per mass segment) of an :func:`ident.cli.identify` report, without the file columns."""
    segs = rep["mass_segments"]
    fid = rep["frf"]["fidelity"]
    band = fid.get("band_hz") or [None, None]
    flight: dict[str, Any] = {
        "n_segments": len(segs),
        "handle_arm_m": _num(rep.get("handle_arm_m")), "handle_arm_source": rep.get("handle_arm_source"),
        "wrench_source": rep.get("wrench_source"),
        "frf_axis": rep["frf"].get("axis"), "frf_input": rep["frf"].get("input"),
        "frf_band_lo_hz": _num(band[0]), "frf_band_hi_hz": _num(band[1]), "frf_points": int(fid.get("points", 0)),
        **{f"frf_{k}": _num(fid.get(k)) for k in ("mag_dev_db_rms", "mag_dev_db_max", "phase_dev_deg_rms",
                                                     "phase_dev_deg_max", "model_mag_dev_db_rms",
                                                     "model_phase_dev_deg_rms")},
        "warnings": "\n".join(rep.get("warnings", [])), "n_warnings": len(rep.get("warnings", [])),
        "error": None,
    }
    known = {"mass_segments", "mass_methods", "com_offset_m", "com_offset_by_segment", "inertia",
             "inertia_by_segment", "handle_arm_m", "handle_arm_source", "wrench_source", "frf", "warnings"}
    for key, item in rep.items():  # report items this table does not know by name (e.g. rendered_admittance)
        if key not in known:
            _flatten_extra(key, item, flight)
    rows = []
    for i, seg in enumerate(segs):
        row: dict[str, Any] = {"segment": i, "t_start_s": _num(seg["t_start_s"]), "t_end_s": _num(seg["t_end_s"]),
                               "mass_kg": _num(seg["mass_kg"]), "mass_std_kg": _num(seg["mass_std_kg"])}
        for route, per_seg in rep["mass_methods"].items():
            row[f"mass_{route}_kg"] = _num(per_seg[i]["mass_kg"])
            row[f"mass_{route}_std_kg"] = _num(per_seg[i]["mass_std_kg"])
        com = rep["com_offset_by_segment"][i]
        row["com_x_m"], row["com_y_m"] = _num(com[0]), _num(com[1])
        inr = rep["inertia_by_segment"][i]
        for j, ax in enumerate("xyz"):
            row[f"J_{ax}{ax}_kgm2"] = _num(inr["J_diag"][j])
            row[f"J_{ax}{ax}_std_kgm2"] = _num(inr["J_std"][j])
            row[f"J_{ax}{ax}_identifiable"] = bool(inr["identifiable"][j])
            row[f"excitation_snr_{ax}"] = _num(inr["excitation_snr"][j])
        row["inertia_condition_number"] = _num(inr["condition_number"])
        row["torque_source"] = inr["torque_source"]
        rows.append({**row, **flight})
    return rows


def _error_text(err: BaseException, path: str) -> str:
    if isinstance(err, PalletroneError):
        text = str(err)
        return text if path in text else f"{path}: {text}"
    return f"{path}: internal error: {type(err).__name__}: {err}"


def identify_file(path: str, topics: str | None = None, profile: str = "paper", overrides: Sequence[str] = (),
                  *, content_hash_hex: str | None = None, debug: bool = False,
                  ignore_quality: bool = False) -> list[dict[str, Any]]:
    """The table rows of one flight: load ``path``, identify it, one row per mass segment.

    Never raises for a bad file (or any failure of the identification): the flight's one row then has ``error``
    set and empty quantities; so has a flight failing a unit/frame quality check, unless ``ignore_quality`` (then
    its failed checks are warnings of its rows). ``content_hash_hex``: the file's :func:`content_hash` when already
    computed. With ``debug`` an error row also carries the traceback under ``"traceback"`` (not a table column).
    Interrupts (``KeyboardInterrupt``, ``SystemExit``) propagate.
    """
    base: dict[str, Any] = {"file": str(path), "content_hash": content_hash_hex, "format": None,
                            "start_time": None, "duration_s": float("nan"), "settings": None, "settings_hash": None}
    try:
        base["settings"], base["settings_hash"] = settings_of(profile, overrides, topics, ignore_quality)
        if base["content_hash"] is None:
            base["content_hash"], unreadable = _hash_entry(str(path))
            if unreadable is not None:  # e.g. permission denied, or a FIFO (never opened): one line
                return [{**base, "n_segments": 0, "error": unreadable, "warnings": "", "n_warnings": 0}]
        base["format"] = detect(path)
        log = load(path, topics)
        t0, t1 = log.t_start_ns, log.t_end_ns
        if t0 is not None and t1 is not None:
            base["start_time"] = datetime.fromtimestamp(t0 / 1e9, UTC).isoformat()
            base["duration_s"] = (t1 - t0) / 1e9
        rows = report_rows(identify(log, apply_overrides(load_profile(profile), overrides),
                                    ignore_quality=ignore_quality))
        if not rows:
            raise ValueError("the identification gave no mass segment")
        return [{**base, **r} for r in rows]
    except Exception as err:  # a bad file, or a failure on it: an error row, and the batch goes on
        row = {**base, "n_segments": 0, "error": _error_text(err, str(path)), "warnings": "", "n_warnings": 0}
        if debug:
            row["traceback"] = traceback.format_exc()
        return [row]


# -- finding the logs ----------------------------------------------------------------------------------------------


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


# -- where the work runs -------------------------------------------------------------------------------------------


class Runner:
    """Runs ``fn(*args)`` for each of a list of argument tuples in this process, with one BLAS thread (as every
    worker process has: identification's small matrix products gain nothing from BLAS threads — measured on a
    10-minute flight, the same 1.0 s wall, 1.0 instead of 1.7 CPU-s); yields (index, result) as they complete."""

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            on_retry: Callable[[int, str], None] | None = None) -> Iterator[tuple[int, Any]]:
        """``on_retry(index, how)``: called when a call is tried once more because its worker died (``how``)."""
        from threadpoolctl import threadpool_limits

        for i, args in enumerate(calls):
            with threadpool_limits(limits=1, user_api="blas"):
                result = fn(*args)
            yield i, result

    def close(self, cancel: bool = False) -> None:
        pass


BLAS_THREADS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Processes started inside get one BLAS thread each (unless the user set these variables): with one worker
    per core, BLAS threads of their own only compete for the same cores (what Dask's nanny does for its workers)."""
    saved = {k: os.environ.get(k) for k in BLAS_THREADS_ENV}
    for k in BLAS_THREADS_ENV:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


PRELOAD = ("ident.cli", "ident.mass", "ident.inertia", "ident.frf", "ident.admittance", "replay.estimate",
           "palletrone_logs.readers", "palletrone_logs.sources", "palletrone_logs.sources_native",
           "palletrone_logs.tabular")
"""What :func:`identify_file` imports: imported here before the workers are forked, so none imports it again."""


def _worker_init() -> None:
    """Each worker: one BLAS thread (with one worker per core, BLAS threads only compete for the same cores)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1, user_api="blas")


class WorkerDiedError(PalletroneError, RuntimeError):
    """A local worker process died (a signal, e.g. SIGKILL from the out-of-memory killer, or an exit) while it ran a
    flight, and again when the flight was tried once more in a fresh worker."""


def _death(exitcode: int | None) -> str:
    """How a worker process ended, from its exit code: ``"killed by SIGKILL"``, ``"exited with status 1"``."""
    if exitcode is None:
        return "died"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"killed by {name}" + (", e.g. out of memory" if -exitcode == signal.SIGKILL else "")
    return f"exited with status {exitcode}"


def _pool_worker(conn: Any, inherited: Sequence[Any] = ()) -> None:
    """A worker process of :class:`PoolRunner`: runs ``(fn, args)`` tasks from ``conn`` one at a time and sends each
    ``("ok", result)`` or ``("error", exception)`` back, until ``None`` or the parent is gone. ``inherited``: the
    parent's ends of the pipes (this worker's and the other workers'), closed at once when forked, so that the
    parent's death is an end of file here. Ctrl-C is the parent's to handle (it stops the workers), so SIGINT is
    ignored here."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for c in inherited:
        c.close()
    for fd in _LOCK_FDS:  # a forked worker must not keep the table's lock held after the run is killed
        with contextlib.suppress(OSError):
            os.close(fd)
    _worker_init()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if task is None:
            return
        fn, args = task
        try:
            reply: tuple[str, Any] = ("ok", fn(*args))
        except Exception as err:
            reply = ("error", err)
        try:
            conn.send(reply)
        except (EOFError, OSError):
            return
        except Exception as err:  # a result or exception that does not pickle
            conn.send(("error", RuntimeError(f"{type(reply[1]).__name__} that cannot be sent back: {err}")))


@dataclass(eq=False)
class _Worker:
    proc: Any  # multiprocessing.Process
    conn: Any  # its end of the pipe
    task: int | None = None  # the index of the call it runs


class PoolRunner(Runner):
    """Local worker processes, each running one flight at a time over a pipe of its own. On Linux they are forked
    from this process after it has imported what the flights need (:data:`PRELOAD`; a fork server instead imports
    numpy, scipy, pandas and the project once more, ~1 s before the first flight starts: 8 ten-minute flights on 2
    cores ran 1.57x faster than ``--jobs 1`` that way, 1.64-1.68x forked); elsewhere they are spawned. One BLAS
    thread each.

    A worker that dies (``kill -9``, the out-of-memory killer, a crash in native code) costs only the flight it was
    running: the others go on, a fresh worker takes its place, and that flight is tried once more in the fresh
    worker; if it dies again, its result is a :class:`WorkerDiedError` (an error row saying how the worker died)."""

    RETRIES = 1

    def __init__(self, jobs: int) -> None:
        import importlib

        methods = multiprocessing.get_all_start_methods()
        self._ctx: Any = multiprocessing.get_context("fork" if "fork" in methods else None)
        for name in PRELOAD:
            importlib.import_module(name)
        self._workers: list[_Worker] = []
        try:
            for _ in range(jobs):
                self._workers.append(self._start())
        except BaseException:
            self.close(cancel=True)
            raise

    def _start(self) -> _Worker:
        parent, child = self._ctx.Pipe()
        forked = self._ctx.get_start_method() == "fork"  # (a spawned worker inherits no descriptors)
        inherited = [parent, *(w.conn for w in self._workers)] if forked else []
        proc = self._ctx.Process(target=_pool_worker, args=(child, inherited), daemon=True,
                                 name="palletrone-batch-worker")
        with one_blas_thread():  # spawned workers (not forked) start with these variables
            proc.start()
        child.close()
        return _Worker(proc, parent)

    def _replace(self, w: _Worker) -> _Worker:
        """A fresh worker in the place of ``w`` (dead)."""
        w.proc.join(timeout=5)
        w.conn.close()
        fresh = self._start()
        self._workers[self._workers.index(w)] = fresh
        return fresh

    @staticmethod
    def _send(w: _Worker, task: Any, i: int) -> None:
        w.task = i
        with contextlib.suppress(EOFError, OSError):  # dead already: its sentinel tells
            w.conn.send(task)

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            on_retry: Callable[[int, str], None] | None = None) -> Iterator[tuple[int, Any]]:
        from multiprocessing.connection import wait

        todo = collections.deque(range(len(calls)))
        deaths: dict[int, list[str]] = {}
        while todo or any(w.task is not None for w in self._workers):
            for w in list(self._workers):
                if w.task is None and todo:
                    if not w.proc.is_alive():  # died while idle: replaced, nothing lost
                        w = self._replace(w)
                    nxt = todo.popleft()
                    self._send(w, (fn, calls[nxt]), nxt)
            busy = [w for w in self._workers if w.task is not None]
            ready = set(wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
            for w in busy:
                i = w.task
                if i is None or (w.conn not in ready and w.proc.sentinel not in ready):
                    continue
                reply = None
                if w.conn.poll():
                    with contextlib.suppress(EOFError, OSError):
                        reply = w.conn.recv()
                if reply is not None:
                    w.task = None
                    _status, value = reply  # ("ok", result) or ("error", the exception: an error row)
                    yield i, value
                    continue
                # the worker died while running call i
                w.proc.join(timeout=5)
                how = _death(w.proc.exitcode)
                deaths.setdefault(i, []).append(how)
                fresh = self._replace(w)
                if len(deaths[i]) <= self.RETRIES:
                    if on_retry is not None:
                        on_retry(i, how)
                    self._send(fresh, (fn, calls[i]), i)  # tried once more, in the fresh worker
                else:
                    yield i, WorkerDiedError(f"the worker process running it died ({deaths[i][0]}), and again in a "
                                             f"fresh worker ({deaths[i][-1]}); not tried again")

    def close(self, cancel: bool = False) -> None:
        """Stop the workers: at once with ``cancel`` (interrupted: the flights in progress are not waited for),
        else once idle."""
        for w in self._workers:
            if cancel:
                w.proc.terminate()
            else:
                with contextlib.suppress(EOFError, OSError):
                    w.conn.send(None)
        for w in self._workers:
            w.proc.join(timeout=5 if cancel else 30)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
            w.conn.close()
        self._workers = []


class DaskRunner(Runner):
    """An existing Dask distributed cluster (``distributed.Client(address)``)."""

    def __init__(self, address: str) -> None:
        import distributed  # untyped: used through Any

        self._dd: Any = distributed
        self._pending: list[Any] = []
        try:
            self.client: Any = self._dd.Client(address, timeout="10s")
        except (OSError, TimeoutError, ValueError) as err:
            raise SchedulerError(f"cannot reach the Dask scheduler at {address}: {err}") from err

    def map(self, fn: Callable[..., Any], calls: Sequence[tuple[Any, ...]],
            on_retry: Callable[[int, str], None] | None = None) -> Iterator[tuple[int, Any]]:
        # a worker lost mid-task is retried by the scheduler itself (distributed.scheduler.allowed-failures)
        futures = [self.client.submit(fn, *args, pure=False) for args in calls]
        self._pending = futures
        index = {f.key: i for i, f in enumerate(futures)}
        for f in self._dd.as_completed(futures):
            yield index[f.key], _outcome(f.result)

    def close(self, cancel: bool = False) -> None:
        if cancel and self._pending:
            with contextlib.suppress(Exception):  # the cluster may be gone already
                self.client.cancel(self._pending)
        self.client.close()


def _outcome(result: Callable[[], Any]) -> Any:
    """A task's result, or the exception it ended with (a worker that died, a lost cluster worker): the flight
    becomes an error row. Interrupts propagate."""
    try:
        return result()
    except Exception as err:
        return err


class BatchUsageError(PalletroneError, ValueError):
    """The command cannot run as given (no logs, a bad option value)."""


class SchedulerError(PalletroneError, ConnectionError):
    """The Dask scheduler given with ``--dask-scheduler`` cannot be reached."""


# -- the table -----------------------------------------------------------------------------------------------------


def to_frame(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Rows in the table's column order and types, sorted by file and segment."""
    df = pd.DataFrame(rows)
    for c in COLUMNS:
        if c not in df:
            df[c] = None
    df = df[COLUMNS + sorted(c for c in df.columns if c not in COLUMNS and c != "traceback")]
    for c in COLUMNS:
        if c in INT_COLUMNS:
            df[c] = pd.to_numeric(df[c]).astype("Int64")
        elif c in BOOL_COLUMNS:
            df[c] = df[c].astype("boolean")
        elif c in STR_COLUMNS:
            df[c] = df[c].astype("string")
        else:
            df[c] = pd.to_numeric(df[c]).astype(float)
    return df.sort_values(["file", "segment"], na_position="first", kind="stable").reset_index(drop=True)


def read_previous(out: Path) -> pd.DataFrame | None:
    """The table of an earlier run at ``out`` (None when there is none); an unusable file is an error."""
    if not out.exists():
        return None
    try:
        df = pd.read_parquet(out)
    except Exception as err:
        raise OutputError(out, f"exists but is not a readable table ({type(err).__name__}); remove it or use "
                               "--force to replace it") from err
    missing = set(KEY_COLUMNS) - set(df.columns)
    if missing:
        raise OutputError(out, f"exists but is not a batch table (no {', '.join(sorted(missing))}); remove it or "
                               "use --force to replace it")
    return df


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


def records(df: pd.DataFrame) -> list[dict[str, Any]]:
    """The rows of a table as dicts, missing values as ``None``."""
    return [{str(k): (None if v is pd.NA else v) for k, v in r.items()} for r in df.to_dict("records")]


_LOCK_FDS: set[int] = set()  # the table locks this process holds (closed in forked workers)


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
    _LOCK_FDS.add(fd)
    try:
        with contextlib.suppress(OSError):  # who holds it, for the message of a run that waits (not essential)
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        _LOCK_FDS.discard(fd)
        os.close(fd)


def trend_path(out: Path) -> Path:
    """``results.parquet`` -> ``results.trend.png`` beside it."""
    return out.with_name(out.stem + ".trend.png")


def _flight_order(df: pd.DataFrame) -> list[str]:
    first = df.drop_duplicates("file").copy()
    first["_t"] = first["start_time"].fillna("")
    return list(first.sort_values(["_t", "file"], kind="stable")["file"])


def plot_trend(df: pd.DataFrame, png: Path) -> None:
    """Mass per segment (± std), CoM offset, diag(J) (± std, identifiable axes only) and the pHRI fidelity figure
    across the flights of ``df`` (by start time, then file), failed flights shaded, as a PNG at ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import numpy as np
    from matplotlib.figure import Figure

    files = _flight_order(df)
    pos = {f: i for i, f in enumerate(files)}
    failed = df["error"].notna().to_numpy(dtype=bool)
    ok = df[~failed]
    bad_files = sorted(set(df.loc[failed, "file"]), key=pos.__getitem__)
    n = max(1, len(files))
    seg = ok["segment"].to_numpy(dtype=float, na_value=0.0)
    n_seg = int(seg.max()) + 1 if len(seg) else 0
    # flights along x; a flight's segments side by side around it
    x = ok["file"].map(pos).to_numpy(dtype=float) + (0.0 if n_seg <= 1 else (seg - (n_seg - 1) / 2) * 0.3 / (n_seg - 1))

    def col(name: str) -> Any:
        return ok[name].to_numpy(dtype=float, na_value=np.nan)

    fig = Figure(figsize=(min(40.0, max(10.0, 4.0 + 0.35 * n)), 9.0))
    # fixed margins (a layout engine would draw the figure twice): room below for the rotated file names
    fig.subplots_adjust(left=0.07, right=0.91, top=0.92, bottom=0.2, wspace=0.35, hspace=0.15)
    ax_m, ax_c, ax_j, ax_f = fig.subplots(2, 2, sharex=True).ravel()
    for s in range(n_seg):
        m = seg == s
        ax_m.errorbar(x[m], col("mass_kg")[m], yerr=np.nan_to_num(col("mass_std_kg")[m]), fmt="o", capsize=3,
                      label=f"segment {s}")
    ax_m.set(ylabel="mass (kg)", title="mass per segment (± 1 std)")
    ax_c.plot(x, col("com_x_m") * 100, "o", label="x")
    ax_c.plot(x, col("com_y_m") * 100, "^", label="y")
    ax_c.set(ylabel="CoM offset (cm)", title="centre-of-mass offset per segment")
    for j, a in enumerate("xyz"):
        ax_j.errorbar(x + (j - 1) * 0.08, col(f"J_{a}{a}_kgm2"), yerr=np.nan_to_num(col(f"J_{a}{a}_std_kgm2")),
                      fmt="s", capsize=3, label=f"J_{a}{a}")
    ax_j.set(ylabel="inertia (kg·m²)", title="diag(J) (± 1 std), identifiable axes only")
    first = ok.drop_duplicates("file")
    xf = first["file"].map(pos).to_numpy(dtype=float)
    ax_f.plot(xf, first["frf_mag_dev_db_rms"].to_numpy(dtype=float), "o", label="magnitude (dB RMS)")
    ax_p = ax_f.twinx()
    ax_p.plot(xf, first["frf_phase_dev_deg_rms"].to_numpy(dtype=float), "^", color="tab:orange",
              label="phase (deg RMS)")
    ax_f.set(ylabel="magnitude deviation (dB RMS)", title="pHRI fidelity: felt vs nominal Eq. (11)")
    if not np.isfinite(first["frf_mag_dev_db_rms"].to_numpy(dtype=float)).any():
        ax_f.text(0.5, 0.5, "no flight with a coherent band\n(not enough excitation)", ha="center", va="center",
                  transform=ax_f.transAxes, color="0.4")
    ax_p.set_ylabel("phase deviation (deg RMS)")
    step = max(1, math.ceil(n / 40))
    for ax in (ax_m, ax_c, ax_j, ax_f):
        for f in bad_files:
            ax.axvspan(pos[f] - 0.4, pos[f] + 0.4, color="tab:red", alpha=0.15, lw=0)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize="small", loc="upper left")
        ax.grid(True, alpha=0.3)
        ax.set_xlim(-0.6, n - 0.4)
    ax_p.legend(fontsize="small", loc="upper right")
    for ax in (ax_j, ax_f):
        ax.set_xticks(range(0, len(files), step))
        ax.set_xticklabels([Path(f).name for f in files[::step]], rotation=60, ha="right", fontsize="small")
    fig.suptitle(f"{len(files)} flight(s), {len(bad_files)} failed (shaded red)")
    fig.savefig(png, format="png", dpi=90)


# -- the command ---------------------------------------------------------------------------------------------------


@dataclass
class Summary:
    found: int = 0
    done: int = 0
    skipped: int = 0
    resumed: int = 0
    failed: int = 0
    rows: int = 0
    warnings: int = 0  # of the search (a directory that cannot be listed…), on stderr
    retried: int = 0  # flights tried once more because their worker process died

    def line(self, out: Path, png: Path) -> str:
        resumed = f"{self.resumed} resumed (finished by an interrupted run), " if self.resumed else ""
        notes = "".join([f"; {self.warnings} warning(s) on stderr" if self.warnings else "",
                         f"; {self.retried} flight(s) tried again after their worker died" if self.retried else ""])
        return (f"{self.found} flight(s): {self.done} identified, {self.skipped} skipped (already in {out.name}), "
                f"{resumed}{self.failed} failed; {self.rows} row(s) in {out}, trend plot {png}{notes}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Identify every flight under PATHs into one table (one row "
                                                       "per flight and mass segment) with a trend plot beside it.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="log files or directories (searched recursively)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.parquet", help="the table (Parquet)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, metavar="N", help="local worker processes (default 1: this process; "
                                                             "0: one per CPU)")
    where.add_argument("--dask-scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. "
                                                                   "tcp://10.0.0.5:8786")
    p.add_argument("--force", action="store_true", help="recompute flights already in the output")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map (for every log)")
    p.add_argument("--profile", default="paper", help="parameter profile (the controller's nominal values)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--lock-wait", type=float, default=LOCK_WAIT_S, metavar="SECONDS",
                   help="when another batch is writing the same table, wait this long for it to finish (default "
                        f"{LOCK_WAIT_S:g}; 0: refuse at once)")
    clikit.add_ignore_quality(p)
    clikit.add_debug(p)
    return p


def _check_output(out: Path) -> None:
    if out.suffix.lower() != ".parquet":
        raise OutputError(out, "the table is written as Parquet: give a .parquet name")
    check_output(out)  # an existing directory (or FIFO…) refused, the directory there and writable


def run_batch(args: argparse.Namespace) -> int:
    """The command (see the module docstring); returns the exit status."""
    out = Path(args.output)
    png = trend_path(out)
    _check_output(out)
    overrides = list(args.set or [])
    # files the workers read by name: absolute, so that workers in another directory (Dask) find them
    if args.topics:
        load_topic_map(args.topics)  # a bad map is a usage error, not one error row per flight
        args.topics = str(Path(args.topics).resolve())
    if Path(args.profile).is_file():
        args.profile = str(Path(args.profile).resolve())
    # a bad --profile / --set: exit 2
    settings, settings_hash = settings_of(args.profile, overrides, args.topics, args.ignore_quality)
    if args.jobs is not None and args.jobs < 0:
        raise BatchUsageError(f"--jobs must be >= 0 (0: one per CPU), got {args.jobs}")
    if not (math.isfinite(args.lock_wait) and args.lock_wait >= 0):
        raise BatchUsageError(f"--lock-wait must be a number of seconds >= 0, got {args.lock_wait}")
    with table_lock(out, args.lock_wait):  # held until the table is written and the journal gone
        return _run_locked(args, out, png, overrides, settings, settings_hash)


def _run_locked(args: argparse.Namespace, out: Path, png: Path, overrides: list[str], settings: str,
                settings_hash: str) -> int:
    """The run, once the table's lock is held (:func:`run_batch`)."""
    from tqdm import tqdm

    jdir = journal_dir(out)
    if args.force:
        shutil.rmtree(jdir, ignore_errors=True)
    previous = None if args.force else read_previous(out)
    journal = [] if args.force else journal_read(jdir, settings_hash)
    resumable = {r["content_hash"] for r in journal if r["content_hash"] is not None}
    if journal:  # an interrupted run's finished flights count as done; they replace older rows
        if previous is not None:
            previous = previous[~(previous["content_hash"].isin(resumable)
                                  & (previous["settings_hash"] == settings_hash))]
        previous = to_frame([*([] if previous is None else records(previous)), *journal])
    warnings: list[str] = []
    logs = [str(p.resolve()) for p in find_logs(args.paths, exclude=[out, png, lock_path(out)], warnings=warnings)]
    for w in warnings:  # e.g. a directory that cannot be listed: the batch goes on without it
        print(f"{PROG}: warning: {w}", file=sys.stderr)
    if not logs:
        raise BatchUsageError(f"no logs found under {', '.join(map(str, args.paths))}")
    summary = Summary(found=len(logs), warnings=len(warnings))
    runner = make_runner(args, len(logs))
    new_rows: list[dict[str, Any]] = []
    skipped: dict[str, str] = {}

    def error_row(path: str, h: str | None, err: str) -> dict[str, Any]:
        return {"file": path, "content_hash": h, "n_segments": 0, "error": err, "warnings": "", "n_warnings": 0,
                "settings": settings, "settings_hash": settings_hash}

    def retrying(names: list[str]) -> Callable[[int, str], None]:
        def note(i: int, how: str) -> None:  # a local worker died running names[i]: tried once more
            summary.retried += 1
            tqdm.write(f"{PROG}: warning: the worker process running {names[i]} died ({how}); trying it once more "
                       "in a fresh worker", file=sys.stderr)
        return note

    try:
        done: set[str] = set()
        if previous is not None:
            ok = previous["error"].isna() & (previous["settings_hash"] == settings_hash)
            done = set(previous.loc[ok, "content_hash"].dropna())
        hashes: list[Any] = [(None, None)] * len(logs)
        if done:  # something to skip: hash first (else each flight's task hashes its file, in parallel with others)
            with tqdm(total=len(logs), desc="hashing", unit="log", file=sys.stderr, leave=False) as bar:
                for i, res in runner.map(_hash_entry, [(p,) for p in logs], on_retry=retrying(logs)):
                    hashes[i] = res if isinstance(res, tuple) else (None, _failed_text(res, logs[i]))
                    bar.update()
        calls: list[tuple[Any, ...]] = []
        for path, (h, err) in zip(logs, hashes, strict=True):
            if err is not None:
                new_rows.append(error_row(path, None, err))
                summary.failed += 1
            elif h in done:
                skipped[path] = h
                if h in resumable:
                    summary.resumed += 1
                else:
                    summary.skipped += 1
            else:
                calls.append((path, args.topics, args.profile, overrides, h, bool(args.debug),
                              bool(args.ignore_quality)))
        keep_journal = True
        with tqdm(total=len(calls), desc="identifying", unit="flight", file=sys.stderr) as bar:
            for i, rows in runner.map(_identify_call, calls, on_retry=retrying([c[0] for c in calls])):
                if isinstance(rows, BaseException):  # the worker itself failed (died twice, lost)
                    rows = [error_row(calls[i][0], calls[i][4], _failed_text(rows, calls[i][0]))]
                new_rows.extend(rows)
                if not rows[0].get("error") and keep_journal:
                    try:
                        journal_write(jdir, rows)
                    except OSError as err:  # the run goes on; only resuming it after an interrupt is lost
                        keep_journal = False
                        tqdm.write(f"{PROG}: warning: cannot keep finished flights in {jdir} ({err}); an "
                                   "interrupted run will start afresh", file=sys.stderr)
                if rows[0].get("error"):
                    summary.failed += 1
                    bar.set_postfix(failed=summary.failed)
                    if "traceback" in rows[0]:
                        tqdm.write(rows[0]["traceback"], file=sys.stderr)
                else:
                    summary.done += 1
                bar.update()
    except KeyboardInterrupt:
        runner.close(cancel=True)
        kept = (f"; the {summary.done} flight(s) it finished are kept in {jdir} and a rerun with the same output "
                "resumes from them (--force starts afresh)") if summary.done and jdir.is_dir() else ""
        print(f"{PROG}: interrupted after {summary.done + summary.failed} flight(s); nothing written, {out} is as "
              f"it was{kept}", file=sys.stderr)
        return 130
    except BaseException:
        runner.close(cancel=True)
        raise
    runner.close()
    table = to_frame(merge_rows(previous, new_rows, set(logs), skipped))
    summary.rows = len(table)
    # both files from temporary names, renamed into place only when both are complete
    with atomic_path(out) as tmp_table, atomic_path(png) as tmp_png:
        table.to_parquet(tmp_table, index=False)
        plot_trend(table, tmp_png)
    shutil.rmtree(jdir, ignore_errors=True)  # the table holds every finished flight now
    for r in new_rows:
        if r.get("error"):
            print(f"{PROG}: failed: {r['error']}", file=sys.stderr)
    print(summary.line(out, png))
    return clikit.EXIT_OK


def _failed_text(err: BaseException, path: str) -> str:
    """The error of a flight whose worker failed: died twice (:class:`WorkerDiedError`), a lost Dask worker…"""
    if isinstance(err, WorkerDiedError):
        return f"{path}: {err}"
    return f"{path}: worker failed: {type(err).__name__}: {err}"


def make_runner(args: argparse.Namespace, n_logs: int) -> Runner:
    """Where the flights run: ``--dask-scheduler``, else ``--jobs`` local processes, else this process."""
    if args.dask_scheduler:
        return DaskRunner(args.dask_scheduler)
    jobs = (os.cpu_count() or 1) if args.jobs == 0 else (args.jobs or 1)
    return PoolRunner(min(jobs, n_logs)) if jobs > 1 and n_logs > 1 else Runner()


def merge_rows(previous: pd.DataFrame | None, new_rows: list[dict[str, Any]], files: set[str],
               skipped: dict[str, str]) -> list[dict[str, Any]]:
    """The rows of the new table: this run's; for each skipped flight (``skipped``: path -> content hash), the
    earlier rows of its content under its current path; and the earlier rows of flights this run did not look at,
    unless they were recomputed or found under another path and their file is gone (moved)."""
    if previous is None:
        return list(new_rows)
    prev = records(previous)
    by_hash: dict[str, list[dict[str, Any]]] = {}
    for r in prev:
        if r["error"] is None and r["content_hash"] is not None:
            group = by_hash.setdefault(r["content_hash"], [])
            if not group or group[0]["file"] == r["file"]:  # one file's rows per content
                group.append(r)
    carried = [{**r, "file": path} for path, h in skipped.items() for r in by_hash.get(h, [])]
    seen = ({r.get("content_hash") for r in new_rows} | set(skipped.values())) - {None}
    kept = [r for r in prev if r["file"] not in files
            and (r["content_hash"] not in seen or Path(str(r["file"])).exists())]
    return kept + carried + list(new_rows)


def _identify_call(path: str, topics: str | None, profile: str, overrides: list[str], h: str | None,
                   debug: bool, ignore_quality: bool = False) -> list[dict[str, Any]]:
    return identify_file(path, topics, profile, overrides, content_hash_hex=h, debug=debug,
                         ignore_quality=ignore_quality)


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), run_batch, argv)


if __name__ == "__main__":
    sys.exit(main())
