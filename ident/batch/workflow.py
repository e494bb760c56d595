"""The batch as a Python function: :func:`run_batch` identifies every flight under some paths into one table (and its
trend plot, and with ``review`` a Rerun recording of it), resuming from an earlier run's table and journal.

>>> from ident.batch import run_batch
>>> result = run_batch(["flights/"], "results.parquet", jobs=2)   # doctest: +SKIP
>>> print(result.summary.line(result.output, result.trend))      # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import math
import shutil
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from palletrone_logs import OutputError, PalletroneError
from palletrone_logs.atomic import atomic_path
from palletrone_logs.discover import find_logs
from palletrone_logs.mapping import load_topic_map
from palletrone_logs.outputs import check_output

from . import journal
from .executors import failed_text, make_runner
from .flight import identify_call
from .journal import journal_dir, journal_read, journal_write, lock_path, table_lock
from .settings import hash_entry, settings_of
from .table import merge_rows, read_previous, records, to_frame
from .trend import plot_trend, trend_path

PROG = "palletrone-ident batch"
EXIT_INTERRUPTED = 130


class BatchUsageError(PalletroneError, ValueError):
    """The command cannot run as given (no logs, a bad option value)."""


@dataclass
class Summary:
    """What a run did, counted in flights (``rows``: the rows of the table written)."""

    found: int = 0
    done: int = 0
    skipped: int = 0
    resumed: int = 0
    failed: int = 0
    rows: int = 0
    warnings: int = 0  # of the search (a directory that cannot be listed…), on stderr
    retried: int = 0  # flights tried once more because their worker process died

    def line(self, out: Path, png: Path, review: Path | None = None) -> str:
        resumed = f"{self.resumed} resumed (finished by an interrupted run), " if self.resumed else ""
        notes = "".join([f"; {self.warnings} warning(s) on stderr" if self.warnings else "",
                         f"; {self.retried} flight(s) tried again after their worker died" if self.retried else ""])
        rrd = f", recording {review}" if review is not None else ""
        return (f"{self.found} flight(s): {self.done} identified, {self.skipped} skipped (already in {out.name}), "
                f"{resumed}{self.failed} failed; {self.rows} row(s) in {out}, trend plot {png}{rrd}{notes}")


@dataclass
class BatchResult:
    """The outcome of :func:`run_batch`. ``status``: 0 done (also when some flights failed: they are error rows), 130
    interrupted (nothing written; ``table`` is ``None``). ``errors``: the error of every flight that failed in this
    run, one line each."""

    status: int
    output: Path
    trend: Path
    review: Path | None
    summary: Summary
    table: pd.DataFrame | None = None
    errors: list[str] = field(default_factory=list)


def check_outputs(out: Path, review: Path | None) -> None:
    """The table must be a writable ``.parquet``, the recording (if any) a writable ``.rrd`` of another name: refused
    before any work (:class:`OutputError`)."""
    if out.suffix.lower() != ".parquet":
        raise OutputError(out, "the table is written as Parquet: give a .parquet name")
    check_output(out)  # an existing directory (or FIFO…) refused, the directory there and writable
    if review is not None:
        if review.suffix.lower() != ".rrd":
            raise OutputError(review, "--review writes a Rerun recording: give a .rrd name")
        if review.resolve() in (out.resolve(), trend_path(out).resolve()):
            raise OutputError(review, "is also the table or its trend plot; give the recording another name")
        check_output(review)


def run_batch(paths: Sequence[str | Path], output: str | Path, *, jobs: int | None = None,
              dask_scheduler: str | None = None, force: bool = False, topics: str | Path | None = None,
              profile: str | Path = "paper", overrides: Sequence[str] = (), lock_wait: float | None = None,
              ignore_quality: bool = False, debug: bool = False, review: str | Path | None = None) -> BatchResult:
    """Identify every log under ``paths`` into the table ``output`` (Parquet, one row per flight and mass segment)
    with its trend plot beside it and, with ``review``, the table as a Rerun recording (:mod:`ident.batch.recording`);
    all written atomically, together, once every flight is done.

    ``jobs``: local worker processes (``None`` or 1: this process; 0: one per CPU); ``dask_scheduler``: the address
    of an existing Dask cluster instead. ``force``: recompute the flights already in the table. ``topics``,
    ``profile``, ``overrides`` (``KEY=VALUE``), ``ignore_quality``: what every flight is identified with.
    ``lock_wait``: seconds to wait for another run on the same table (default :data:`journal.LOCK_WAIT_S`). Progress
    and warnings go to stderr. Raises a :class:`PalletroneError` on unusable input (no logs, bad parameters, an output
    that cannot be written, the table locked past ``lock_wait``); an interrupt (Ctrl-C) returns status 130 with
    nothing written, the flights finished so far kept in the journal."""
    out = Path(output)
    png = trend_path(out)
    rrd = Path(review) if review is not None else None
    check_outputs(out, rrd)
    overrides = list(overrides)
    # files the workers read by name: absolute, so that workers in another directory (Dask) find them
    topics = str(topics) if topics is not None else None
    if topics:
        load_topic_map(topics)  # a bad map is a usage error, not one error row per flight
        topics = str(Path(topics).resolve())
    profile = str(Path(profile).resolve()) if Path(profile).is_file() else str(profile)
    # a bad profile / --set: exit 2
    settings, settings_hash = settings_of(profile, overrides, topics, ignore_quality)
    if jobs is not None and jobs < 0:
        raise BatchUsageError(f"--jobs must be >= 0 (0: one per CPU), got {jobs}")
    wait = journal.LOCK_WAIT_S if lock_wait is None else lock_wait
    if not (math.isfinite(wait) and wait >= 0):
        raise BatchUsageError(f"--lock-wait must be a number of seconds >= 0, got {wait}")
    run = _Run(paths=list(paths), out=out, png=png, rrd=rrd, jobs=jobs, dask_scheduler=dask_scheduler, force=force,
               topics=topics, profile=profile, overrides=overrides, settings=settings, settings_hash=settings_hash,
               ignore_quality=ignore_quality, debug=debug)
    with table_lock(out, wait):  # held until the table is written and the journal gone
        return run.locked()


@dataclass
class _Run:
    """One run of :func:`run_batch`, its arguments resolved; :meth:`locked` runs it once the table's lock is held."""

    paths: list[str | Path]
    out: Path
    png: Path
    rrd: Path | None
    jobs: int | None
    dask_scheduler: str | None
    force: bool
    topics: str | None
    profile: str
    overrides: list[str]
    settings: str
    settings_hash: str
    ignore_quality: bool
    debug: bool

    def error_row(self, path: str, h: str | None, err: str) -> dict[str, Any]:
        return {"file": path, "content_hash": h, "n_segments": 0, "error": err, "warnings": "", "n_warnings": 0,
                "settings": self.settings, "settings_hash": self.settings_hash}

    def previous(self) -> tuple[pd.DataFrame | None, set[str]]:
        """The earlier table with the journal's flights merged in (they replace older rows), and the content hashes
        the journal resumes."""
        jdir = journal_dir(self.out)
        if self.force:
            shutil.rmtree(jdir, ignore_errors=True)
            return None, set()
        previous = read_previous(self.out)
        found = journal_read(jdir, self.settings_hash)
        resumable = {r["content_hash"] for r in found if r["content_hash"] is not None}
        if found:  # an interrupted run's finished flights count as done; they replace older rows
            if previous is not None:
                previous = previous[~(previous["content_hash"].isin(resumable)
                                      & (previous["settings_hash"] == self.settings_hash))]
            previous = to_frame([*([] if previous is None else records(previous)), *found])
        return previous, resumable

    def locked(self) -> BatchResult:
        from tqdm import tqdm

        out, png, jdir = self.out, self.png, journal_dir(self.out)
        previous, resumable = self.previous()
        warnings: list[str] = []
        exclude = [out, png, lock_path(out), *([self.rrd] if self.rrd is not None else [])]
        logs = [str(p.resolve()) for p in find_logs(self.paths, exclude=exclude, warnings=warnings)]
        for w in warnings:  # e.g. a directory that cannot be listed: the batch goes on without it
            print(f"{PROG}: warning: {w}", file=sys.stderr)
        if not logs:
            raise BatchUsageError(f"no logs found under {', '.join(map(str, self.paths))}")
        summary = Summary(found=len(logs), warnings=len(warnings))
        runner = make_runner(len(logs), self.jobs, self.dask_scheduler)
        new_rows: list[dict[str, Any]] = []
        skipped: dict[str, str] = {}

        def retrying(names: list[str]) -> Callable[[int, str], None]:
            def note(i: int, how: str) -> None:  # a local worker died running names[i]: tried once more
                summary.retried += 1
                tqdm.write(f"{PROG}: warning: the worker process running {names[i]} died ({how}); trying it once "
                           "more in a fresh worker", file=sys.stderr)
            return note

        try:
            done: set[str] = set()
            if previous is not None:
                ok = previous["error"].isna() & (previous["settings_hash"] == self.settings_hash)
                done = set(previous.loc[ok, "content_hash"].dropna())
            hashes: list[Any] = [(None, None)] * len(logs)
            if done:  # something to skip: hash first (else each flight's task hashes its file, in parallel)
                with tqdm(total=len(logs), desc="hashing", unit="log", file=sys.stderr, leave=False) as bar:
                    for i, res in runner.map(hash_entry, [(p,) for p in logs], on_retry=retrying(logs)):
                        hashes[i] = res if isinstance(res, tuple) else (None, failed_text(res, logs[i]))
                        bar.update()
            calls: list[tuple[Any, ...]] = []
            for path, (h, err) in zip(logs, hashes, strict=True):
                if err is not None:
                    new_rows.append(self.error_row(path, None, err))
                    summary.failed += 1
                elif h in done:
                    skipped[path] = h
                    if h in resumable:
                        summary.resumed += 1
                    else:
                        summary.skipped += 1
                else:
                    calls.append((path, self.topics, self.profile, self.overrides, h, self.debug,
                                  self.ignore_quality))
            keep_journal = True
            with tqdm(total=len(calls), desc="identifying", unit="flight", file=sys.stderr) as bar:
                for i, rows in runner.map(identify_call, calls, on_retry=retrying([c[0] for c in calls])):
                    if isinstance(rows, BaseException):  # the worker itself failed (died twice, lost)
                        rows = [self.error_row(calls[i][0], calls[i][4], failed_text(rows, calls[i][0]))]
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
            kept = (f"; the {summary.done} flight(s) it finished are kept in {jdir} and a rerun with the same "
                    "output resumes from them (--force starts afresh)") if summary.done and jdir.is_dir() else ""
            print(f"{PROG}: interrupted after {summary.done + summary.failed} flight(s); nothing written, {out} is "
                  f"as it was{kept}", file=sys.stderr)
            return BatchResult(EXIT_INTERRUPTED, out, png, self.rrd, summary)
        except BaseException:
            runner.close(cancel=True)
            raise
        runner.close()
        table = to_frame(merge_rows(previous, new_rows, set(logs), skipped))
        summary.rows = len(table)
        self.write(table)
        shutil.rmtree(jdir, ignore_errors=True)  # the table holds every finished flight now
        errors = [str(r["error"]) for r in new_rows if r.get("error")]
        return BatchResult(0, out, png, self.rrd, summary, table, errors)

    def write(self, table: pd.DataFrame) -> None:
        """The table, its plot and the recording from temporary names, renamed into place only when all are
        complete."""
        with contextlib.ExitStack() as stack:
            tmp_table = stack.enter_context(atomic_path(self.out))
            tmp_png = stack.enter_context(atomic_path(self.png))
            tmp_rrd = stack.enter_context(atomic_path(self.rrd)) if self.rrd is not None else None
            table.to_parquet(tmp_table, index=False)
            plot_trend(table, tmp_png)
            if tmp_rrd is not None:
                from .recording import write_recording

                write_recording(table, tmp_rrd, name=self.out.name)
