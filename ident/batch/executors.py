"""Where the flights of a batch run: :class:`Runner` (this process), :class:`PoolRunner` (local worker processes that
survive a worker's death) and :class:`DaskRunner` (an existing Dask cluster); :func:`make_runner` picks one.

Every runner's ``map(fn, calls)`` yields ``(index, result)`` as the calls complete; a call whose worker failed yields
the exception instead (the flight becomes an error row), never raises it.
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from palletrone_logs import PalletroneError

from .journal import LOCK_FDS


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
    for fd in LOCK_FDS:  # a forked worker must not keep the table's lock held after the run is killed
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


class SchedulerError(PalletroneError, ConnectionError):
    """The Dask scheduler given with ``--dask-scheduler`` cannot be reached."""



def failed_text(err: BaseException, path: str) -> str:
    """The error of a flight whose worker failed: died twice (:class:`WorkerDiedError`), a lost Dask worker…"""
    if isinstance(err, WorkerDiedError):
        return f"{path}: {err}"
    return f"{path}: worker failed: {type(err).__name__}: {err}"


def make_runner(n_logs: int, jobs: int | None = None, dask_scheduler: str | None = None) -> Runner:
    """Where ``n_logs`` flights run: on the Dask cluster at ``dask_scheduler``, else in ``jobs`` local processes
    (0: one per CPU; never more than the flights), else (``None`` or 1) in this process."""
    if dask_scheduler:
        return DaskRunner(dask_scheduler)
    n = (os.cpu_count() or 1) if jobs == 0 else (jobs or 1)
    return PoolRunner(min(n, n_logs)) if n > 1 and n_logs > 1 else Runner()
