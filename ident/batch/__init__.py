"""``palletrone-ident batch``: identify every flight under some paths into one table, and plot the trend.

    palletrone-ident batch PATH... -o results.parquet [--review OUT.rrd] [--jobs N | --dask-scheduler ADDRESS]
                           [--force] [--topics F] [--profile NAME] [--set K=V ...] [--lock-wait SECONDS] [--debug]

Every log under the paths (:func:`palletrone_logs.discover.find_logs`) is identified with
:func:`ident.report.identify`: a file named on the command line; in directories (searched recursively, hidden
entries skipped) every file with a log suffix (``.mcap .bag .db3 .parquet .csv .txt``; a broken one gives an error
row) or whose content :func:`palletrone_logs.detect` recognises, and every
rosbag2 directory (one log). The search survives the file system's faults: each real directory is searched once
(symlink cycles end), a directory that cannot be listed is a warning (stderr and the summary) and the batch goes on
without it, a file that cannot be read is an error row, and a FIFO, socket or device named like a log is an error
row ("not a regular file") without ever being opened (other such entries are skipped). The table has one row
per flight and mass segment: the file (absolute path), the sha256 of its content, the flight's start and duration,
every identified quantity with its uncertainty, the warnings and, for a flight that could not be identified, the
error (one row, the quantities empty). Table and plot are written atomically (temporary names, renamed when both
are complete): an interrupted or failed run never leaves a partial file, and the previous table stays as it was (an
interrupted run writes no table). With ``--review OUT.rrd`` the table is also written as a Rerun recording, renamed
into place with the other two: every per-flight figure a scalar against the flight's start time, failed flights
marked (:mod:`ident.batch.recording`).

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

From Python: :func:`run_batch` (plain arguments, returns a :class:`BatchResult`). The package, one concern per
module: :mod:`~ident.batch.settings` (content and settings hashes), :mod:`~ident.batch.table` (report -> rows, the
table's columns, merging with an earlier table), :mod:`~ident.batch.flight` (one flight: :func:`identify_file`),
:mod:`~ident.batch.journal` (the resume journal and the table's lock), :mod:`~ident.batch.executors` (where the work
runs), :mod:`~ident.batch.trend` (the PNG), :mod:`~ident.batch.recording` (the ``.rrd``),
:mod:`~ident.batch.workflow` (:func:`run_batch`) and :mod:`~ident.batch.cli` (the command line over it).
"""

from palletrone_logs.discover import find_logs

from ..report import identify
from .cli import build_parser, main
from .executors import (
    BLAS_THREADS_ENV,
    PRELOAD,
    DaskRunner,
    PoolRunner,
    Runner,
    SchedulerError,
    WorkerDiedError,
    make_runner,
    one_blas_thread,
)
from .flight import identify_file
from .journal import LOCK_WAIT_S, journal_dir, journal_read, journal_write, lock_path, table_lock
from .recording import write_recording
from .settings import content_hash, settings_of
from .table import (
    BOOL_COLUMNS,
    COLUMNS,
    INT_COLUMNS,
    KEY_COLUMNS,
    STR_COLUMNS,
    merge_rows,
    read_previous,
    records,
    report_rows,
    to_frame,
)
from .trend import plot_trend, trend_path
from .workflow import PROG, BatchResult, BatchUsageError, Summary, run_batch

__all__ = [
    "BLAS_THREADS_ENV",
    "BOOL_COLUMNS",
    "COLUMNS",
    "INT_COLUMNS",
    "KEY_COLUMNS",
    "LOCK_WAIT_S",
    "PRELOAD",
    "PROG",
    "STR_COLUMNS",
    "BatchResult",
    "BatchUsageError",
    "DaskRunner",
    "PoolRunner",
    "Runner",
    "SchedulerError",
    "Summary",
    "WorkerDiedError",
    "build_parser",
    "content_hash",
    "find_logs",
    "identify",
    "identify_file",
    "journal_dir",
    "journal_read",
    "journal_write",
    "lock_path",
    "main",
    "make_runner",
    "merge_rows",
    "one_blas_thread",
    "plot_trend",
    "read_previous",
    "records",
    "report_rows",
    "run_batch",
    "settings_of",
    "table_lock",
    "to_frame",
    "trend_path",
    "write_recording",
]
