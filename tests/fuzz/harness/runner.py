"""The forked runner (:func:`run`): the harness process imports every reader module and loads each seed once
(:func:`warm_up`), then forks one child per case (``workers`` at a time), so a child starts warm within milliseconds
and anything it does — a hang, a segfault, a runaway allocation — cannot touch the harness. The child caps its address
space (``RLIMIT_AS`` = its size at the fork + ``as_headroom``), runs :func:`exercise` on the mutated file (``load``, the
quality report, the ``info``/``validate`` output, resampling with ``to_frame``) and writes one JSON line to a pipe: its
outcome, time and peak-RSS growth. The outcomes are listed in :mod:`tests.fuzz.harness`."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import selectors
import signal
import time
import traceback
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .mutators import Case
from .seeds import MIB

# to_frame in a case is bounded to 16 M values (128 MiB of float64); its default limit is 8x that
FRAME_CELLS = 1 << 24


# ---------------------------------------------------------------------------------------------------------------------
# what a case runs: the loaders and every output built from a loaded log


def exercise(path: Path) -> str:
    """Load ``path`` and build what ``info``/``validate`` and resampling build from it; returns a short summary.

    Checks the model's invariants on the way (int64 stamps, float64 (N, C) data); a violation is a crash."""
    import numpy as np

    from palletrone_logs import load
    from palletrone_logs.cli import format_info, format_validate, info_dict
    from palletrone_logs.quality import quality_report

    log = load(path)
    for s in log.values():
        assert s.t_ns.dtype == np.int64 and s.t_ns.ndim == 1, s.name
        assert s.data.dtype == np.float64 and s.data.shape == (len(s.t_ns), len(s.channels)), s.name
    rep = quality_report(log)
    json.dumps(rep.to_dict())
    json.dumps(info_dict(log))
    format_validate(rep)
    format_info(log)
    if log.message_count:
        frame = log.to_frame(20.0, max_cells=FRAME_CELLS)
        assert frame["t_ns"].dtype == np.int64
    return f"{len(log)} streams, {log.message_count} samples"


def warm_up(seed_paths: Iterable[Path]) -> None:
    """Import every module a reader may import lazily, and load each seed once, in this (the parent) process."""
    import bz2  # noqa: F401
    import sqlite3  # noqa: F401

    import lz4.frame  # noqa: F401
    import mcap.reader
    import mcap.stream_reader  # noqa: F401
    import pyarrow.parquet  # noqa: F401
    import pyulog  # noqa: F401
    import rosbags.rosbag1
    import rosbags.rosbag2
    import rosbags.typesys  # noqa: F401
    import zstandard  # noqa: F401

    from palletrone_logs import PalletroneError

    for p in seed_paths:
        with contextlib.suppress(PalletroneError):
            exercise(p)


# ---------------------------------------------------------------------------------------------------------------------
# the runner


@dataclass
class Outcome:
    index: int
    seed: str
    mutator: str
    detail: str
    status: str  # ok | error | crash | hang | memory
    error: str = ""  # our error's class, or the escaped exception "Type: message"
    message: str = ""
    seconds: float = 0.0  # the child's own time for the case (load and outputs)
    wall_seconds: float = 0.0  # fork to reaped, as the parent saw it
    rss_growth: int = 0  # bytes, the child's peak RSS minus its RSS at the start
    traceback: str = ""


@dataclass
class Report:
    outcomes: list[Outcome] = field(default_factory=list)
    wall_seconds: float = 0.0
    workers: int = 0
    timeout_s: float = 0.0
    mem_bound: int = 0

    def count(self, status: str) -> int:
        return sum(o.status == status for o in self.outcomes)

    @property
    def failures(self) -> list[Outcome]:
        return [o for o in self.outcomes if o.status in ("crash", "hang", "memory")]

    def figures(self) -> dict[str, Any]:
        done = [o for o in self.outcomes if o.status != "hang"]
        return {
            "cases": len(self.outcomes), "ok": self.count("ok"), "our_errors": self.count("error"),
            "crashes": self.count("crash"), "hangs": self.count("hang"), "memory": self.count("memory"),
            "max_case_s": max((o.seconds for o in done), default=0.0),
            "max_wall_s": max((o.wall_seconds for o in self.outcomes), default=0.0),
            "median_case_s": sorted(o.seconds for o in done)[len(done) // 2] if done else 0.0,
            "max_rss_growth_mib": max((o.rss_growth for o in self.outcomes), default=0) / MIB,
            "wall_s": self.wall_seconds, "workers": self.workers, "timeout_s": self.timeout_s,
            "mem_bound_mib": self.mem_bound / MIB,
        }

    def error_classes(self) -> Counter[str]:
        return Counter(o.error for o in self.outcomes if o.status == "error")

    def describe_failures(self, limit: int = 20) -> str:
        lines = []
        for o in self.failures[:limit]:
            lines.append(f"#{o.index} {o.seed} {o.mutator} ({o.detail}): {o.status} {o.error} {o.message[:200]}")
            if o.traceback:
                lines.append("    " + o.traceback.strip().replace("\n", "\n    ")[-1500:])
        return "\n".join(lines)


def _status_line(path: str, name: str) -> int:
    try:
        with open(path, encoding="ascii") as f:
            for line in f:
                if line.startswith(name):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def _chain_has_memory_error(err: BaseException) -> bool:
    seen = set()
    e: BaseException | None = err
    while e is not None and id(e) not in seen:
        if isinstance(e, MemoryError):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _child(path: Path, wfd: int, op: Callable[[Path], str], as_headroom: int) -> None:
    """Run in the forked child: cap memory, run ``op(path)``, write one JSON line, and leave without cleanup."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        vm = _status_line("/proc/self/status", "VmSize:")
        if vm and as_headroom:
            resource.setrlimit(resource.RLIMIT_AS, (vm + as_headroom, resource.RLIM_INFINITY))
        from palletrone_logs import PalletroneError

        rss0 = _status_line("/proc/self/status", "VmRSS:")
        res: dict[str, Any] = {}
        t0 = time.perf_counter()
        try:
            res["message"] = op(path)
            res["status"] = "ok"
        except BaseException as err:  # everything is an outcome here
            res["memory_error"] = _chain_has_memory_error(err)
            res["message"] = str(err)[:500]
            if isinstance(err, PalletroneError):
                res["status"] = "error"
                res["error"] = type(err).__name__
            else:
                res["status"] = "crash"
                res["error"] = f"{type(err).__module__}.{type(err).__name__}"
            if res["status"] == "crash" or res["memory_error"]:
                res["traceback"] = "".join(traceback.format_exception(err))[-6000:]
        res["seconds"] = time.perf_counter() - t0
        res["rss_growth"] = max(0, _status_line("/proc/self/status", "VmHWM:") - rss0)
        os.write(wfd, (json.dumps(res) + "\n").encode())
    finally:
        os._exit(0)


def run(case_iter: Iterable[Case], work_dir: Path, *, workers: int = 2, timeout_s: float = 20.0,
        mem_bound: int = 512 * MIB, as_headroom: int = 2048 * MIB,
        op: Callable[[Path], str] = exercise, progress: Callable[[int, Outcome], None] | None = None) -> Report:
    """Run every case in its own forked child, ``workers`` at a time; see the module docstring for the outcomes."""
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    report = Report(workers=workers, timeout_s=timeout_s, mem_bound=mem_bound)
    sel = selectors.DefaultSelector()
    running: dict[int, tuple[Case, Path, int, float, bytearray]] = {}
    it = iter(case_iter)
    exhausted = False
    t_start = time.perf_counter()

    def start(case: Case) -> None:
        path = work / f"case{case.index:06d}{case.suffix}"
        path.write_bytes(case.data)
        rfd, wfd = os.pipe()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - the child never returns
            os.close(rfd)
            _child(path, wfd, op, as_headroom)
        os.close(wfd)
        running[pid] = (case, path, rfd, time.perf_counter(), bytearray())
        sel.register(rfd, selectors.EVENT_READ, pid)

    def finish(pid: int, hung: bool) -> None:
        case, path, rfd, t0, buf = running.pop(pid)
        sel.unregister(rfd)
        if hung:
            os.kill(pid, signal.SIGKILL)
        _pid, status = os.waitpid(pid, 0)
        wall = time.perf_counter() - t0
        os.close(rfd)
        path.unlink(missing_ok=True)
        o = Outcome(case.index, case.seed, case.mutator, case.detail, "hang", wall_seconds=wall)
        if not hung:
            try:
                res = json.loads(bytes(buf).decode())
            except ValueError:
                sig = os.WTERMSIG(status) if os.WIFSIGNALED(status) else None
                o.status = "crash"
                o.error = f"child died (signal {sig})" if sig else f"child exited {os.WEXITSTATUS(status)}"
            else:
                o.status = res["status"]
                o.error = res.get("error", "")
                o.message = res.get("message", "")
                o.seconds = res["seconds"]
                o.rss_growth = res["rss_growth"]
                o.traceback = res.get("traceback", "")
                if res.get("memory_error") or o.rss_growth > mem_bound:
                    o.status = "memory"
        report.outcomes.append(o)
        if progress is not None:
            progress(len(report.outcomes), o)

    try:
        while running or not exhausted:
            while not exhausted and len(running) < workers:
                try:
                    start(next(it))
                except StopIteration:
                    exhausted = True
            if not running:
                break
            now = time.perf_counter()
            deadline = min(t0 for _c, _p, _r, t0, _b in running.values()) + timeout_s
            for key, _ev in sel.select(timeout=max(0.0, deadline - now)):
                pid = key.data
                chunk = os.read(key.fd, 65536)
                if chunk:
                    running[pid][4].extend(chunk)
                else:
                    finish(pid, hung=False)
            now = time.perf_counter()
            for pid in [p for p, v in running.items() if now - v[3] > timeout_s]:
                finish(pid, hung=True)
    finally:
        for pid in list(running):
            finish(pid, hung=True)
        sel.close()
    report.outcomes.sort(key=lambda o: o.index)
    report.wall_seconds = time.perf_counter() - t_start
    return report


def markdown(report: Report) -> str:
    """The figures of a run as a short markdown table (for the README)."""
    f = report.figures()
    rows = [("cases", f"{f['cases']}"), ("loaded", f"{f['ok']}"), ("refused with our error", f"{f['our_errors']}"),
            ("crashes", f"{f['crashes']}"), ("hangs", f"{f['hangs']} (bound {f['timeout_s']:.0f} s)"),
            ("memory over bound", f"{f['memory']} (bound {f['mem_bound_mib']:.0f} MiB)"),
            ("max time per case", f"{f['max_case_s']:.2f} s (median {f['median_case_s'] * 1e3:.0f} ms)"),
            ("max peak-RSS growth per case", f"{f['max_rss_growth_mib']:.1f} MiB"),
            ("wall time", f"{f['wall_s']:.0f} s on {f['workers']} workers")]
    return "\n".join(["| figure | value |", "| --- | --- |", *(f"| {k} | {v} |" for k, v in rows)])
