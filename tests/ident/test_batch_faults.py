"""palletrone-ident batch under faults (issue 12, items 5-8 and the batch side of 9): a worker killed with SIGKILL, a
directory that cannot be read, two batches on one table, symlink cycles, FIFOs. Every case is bounded in time: a
regression fails instead of hanging."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest

import ident.batch as batch
from ident.cli import main as ident_main
from palletrone_logs.errors import UnknownFormatError
from palletrone_logs.samples import sample_path

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = 7.635  # kg, the true mass of every simulated sample flight used here (sample_logs/README.md)
SMALL = ("exp2-pulley.mcap", "wind-gust.mcap", "wind-gust-2s.db3", "exp2-pulley.bag")  # ~1 s to identify each


class Hung(BaseException):
    """Raised by :func:`bounded` when its time is up: a BaseException, so that no ``except Exception`` of the code
    under test turns a hang into an error row."""


@contextlib.contextmanager
def bounded(seconds: float) -> Iterator[None]:
    """Fail (raise :class:`Hung`) when the block takes longer than ``seconds``: SIGALRM interrupts a blocking
    ``open`` of a FIFO as well as a loop in Python."""
    def alarm(signum: int, frame: Any) -> None:
        raise Hung(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def _run(*args: str | Path) -> int:
    return ident_main(["batch", *map(str, args)])


def _flights(d: Path, names: tuple[str, ...] = SMALL[:2], prefix: str = "") -> list[Path]:
    d.mkdir(parents=True, exist_ok=True)
    out = []
    for name in names:
        shutil.copy(sample_path(name), d / f"{prefix}{name}")
        out.append(d / f"{prefix}{name}")
    return out


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "TQDM_DISABLE": "1"}


def _stop(proc: subprocess.Popen[Any]) -> None:
    """Kill a test's subprocess and everything it started (its own session: workers too), if still running."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


# -- item 5: a worker killed with SIGKILL costs only its own flight ----------------------------------------------

KILL_SCRIPT = """
import os, sys, time
from pathlib import Path
import ident.batch.flight as b

marks = Path(sys.argv[1])
real = b.identify_file

def hook(path, *a, **kw):  # test only: the victims' workers announce themselves, then hang until killed
    name = Path(path).name
    if name.startswith("victim-"):
        attempt = len(list(marks.glob(name + ".*")))
        if name.startswith("victim-always") or attempt == 0:
            (marks / f"{name}.{attempt}.{os.getpid()}").write_text("")
            time.sleep(300)
    return real(path, *a, **kw)

b.identify_file = hook
from ident.cli import main
sys.exit(main(["batch", *sys.argv[2:]]))
"""


def test_a_killed_worker_costs_only_its_flight_which_is_retried_once(tmp_path: Path) -> None:
    """--jobs 2, real processes: the worker running ``victim-once`` is killed with SIGKILL, its flight runs again in
    a fresh worker and is identified; the worker running ``victim-always`` is killed twice, its flight is one error
    row saying how the worker died; every other flight has its rows (before: BrokenProcessPool rows for all)."""
    d = tmp_path / "flights"
    _flights(d, SMALL[:2])
    _flights(d, ("wind-gust-2s.db3",), prefix="victim-once-")
    _flights(d, ("exp2-pulley.bag",), prefix="victim-always-")
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "r.parquet"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(marks), str(d), "-o", str(out), "--jobs", "2"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
                            start_new_session=True)
    killed: list[str] = []
    try:
        deadline = time.monotonic() + 180
        while proc.poll() is None and time.monotonic() < deadline:
            for m in sorted(marks.iterdir()):
                if m.name not in killed:
                    pid = int(m.name.rsplit(".", 1)[1])
                    assert pid != proc.pid  # a worker, not the batch itself
                    os.kill(pid, signal.SIGKILL)  # from outside, as the out-of-memory killer would
                    killed.append(m.name)
            time.sleep(0.05)
        std_out, std_err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
    finally:
        _stop(proc)
    assert proc.returncode == 0, std_err
    # name.attempt.pid of each worker killed: victim-always twice (in two workers), victim-once once
    assert sorted(k.rsplit(".", 1)[0] for k in killed) == ["victim-always-exp2-pulley.bag.0",
                                                           "victim-always-exp2-pulley.bag.1",
                                                           "victim-once-wind-gust-2s.db3.0"]
    assert len({k.rsplit(".", 1)[1] for k in killed}) == 3
    assert "BrokenProcessPool" not in std_err
    assert "4 flight(s): 3 identified" in std_out and "1 failed" in std_out
    assert "2 flight(s) tried again after their worker died" in std_out
    assert std_err.count("died (killed by SIGKILL") == 3  # two retries announced, one error row
    df = pd.read_parquet(out)
    by_name = {Path(f).name: g for f, g in df.groupby("file")}
    assert sorted(by_name) == sorted(p.name for p in d.iterdir())
    dead = by_name.pop("victim-always-exp2-pulley.bag")
    assert len(dead) == 1
    err = dead["error"].iloc[0]
    assert err.startswith(str(d / "victim-always-exp2-pulley.bag") + ": the worker process running it died "
                          "(killed by SIGKILL")
    assert "again in a fresh worker (killed by SIGKILL" in err and "not tried again" in err
    for name, rows in by_name.items():  # the retried one included
        assert rows["error"].isna().all(), name
        assert rows["mass_kg"].iloc[0] == pytest.approx(VEHICLE, rel=0.05), name


def test_the_pool_replaces_a_worker_that_died_while_idle() -> None:
    import multiprocessing

    before = set(multiprocessing.active_children())
    runner = batch.PoolRunner(2)
    try:
        assert sorted(r for _, r in runner.map(abs, [(-1,), (-2,)])) == [1, 2]
        workers = set(multiprocessing.active_children()) - before
        assert len(workers) == 2
        idle = workers.pop()
        os.kill(idle.pid, signal.SIGKILL)  # between two maps (between the hashing and the identification)
        idle.join(timeout=10)
        with bounded(60):
            assert [r for _, r in sorted(runner.map(abs, [(-3,), (-4,), (-5,)]))] == [3, 4, 5]
        assert len(set(multiprocessing.active_children()) - before - {idle}) == 2
    finally:
        runner.close()
    assert not set(multiprocessing.active_children()) - before


# -- item 6: a directory that cannot be read is a warning ---------------------------------------------------------


def test_an_unreadable_directory_is_a_warning_and_the_batch_goes_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                                    capsys: pytest.CaptureFixture[str]) -> None:
    """``locked`` behaves as a directory of mode 000 does for a user who is not root (the tests run as root, where
    chmod does not stop reads): it can be seen, not listed, and nothing in it can be looked at. Before: an internal
    PermissionError, and no table."""
    d = tmp_path / "flights"
    good = _flights(d, SMALL[:1])
    locked = d / "day2" / "locked"
    _flights(locked, SMALL[1:2])
    real_scandir, real_listdir, real_stat = os.scandir, os.listdir, os.stat

    def denied(p: Any) -> bool:
        if isinstance(p, int):
            return False
        q = Path(os.fsdecode(p))
        return q == locked or locked in q.parents

    def scandir(p: Any = ".") -> Any:
        if denied(p):
            raise PermissionError(13, "Permission denied", os.fsdecode(p))
        return real_scandir(p)

    def listdir(p: Any = ".") -> list[Any]:
        if denied(p):
            raise PermissionError(13, "Permission denied", os.fsdecode(p))
        return real_listdir(p)

    def stat(p: Any, *a: Any, **kw: Any) -> os.stat_result:
        if denied(p) and Path(os.fsdecode(p)) != locked:  # inside it: no search permission
            raise PermissionError(13, "Permission denied", os.fsdecode(p))
        return real_stat(p, *a, **kw)

    monkeypatch.setattr(os, "scandir", scandir)
    monkeypatch.setattr(os, "listdir", listdir)
    monkeypatch.setattr(os, "stat", stat)
    out = tmp_path / "r.parquet"
    capsys.readouterr()
    assert _run(d, "-o", out) == 0
    std = capsys.readouterr()
    assert f"palletrone-ident batch: warning: {locked}: cannot list this directory (Permission denied)" in std.err
    assert "internal error" not in std.err and "Traceback" not in std.err
    assert "1 flight(s): 1 identified" in std.out and "1 warning(s) on stderr" in std.out
    df = pd.read_parquet(out)
    assert list(df["file"]) == [str(good[0])] and df["error"].isna().all()
    warnings: list[str] = []
    assert batch.find_logs([d], warnings=warnings) == good
    assert warnings == [f"{locked}: cannot list this directory (Permission denied); the logs in it, if any, are not "
                        "in the table"]


NOBODY_UID = 65534


def test_unreadable_directories_and_files_for_a_user_who_is_not_root(tmp_path: Path) -> None:
    """The real thing, as a user who is not root (``setpriv`` to nobody when the tests run as root): a directory
    of mode 000 is a warning, a file of mode 000 and a file in a directory without search permission (mode 644:
    its names can be listed, nothing in it opened) are error rows saying so, the good flight is identified."""
    as_root = os.geteuid() == 0
    top = Path(tempfile.mkdtemp(prefix="batch-nobody-", dir="/tmp")) if as_root else tmp_path
    try:
        d = top / "flights"
        _flights(d, SMALL[2:3])
        _flights(d / "locked", SMALL[1:2])
        _flights(d / "noexec", ("lab-2023-10-17.bag",), prefix="visible-")
        shutil.copy(sample_path("lab-2023-10-17.bag"), d / "secret.bag")
        os.chmod(d / "secret.bag", 0o000)
        os.chmod(d / "locked", 0o000)
        os.chmod(d / "noexec", 0o644)
        os.chmod(top, 0o777)
        out = top / "r.parquet"
        cmd = [sys.executable, "-c", "import sys; from ident.cli import main; sys.exit(main(sys.argv[1:]))", "batch",
               str(d), "-o", str(out)]
        env = {"HOME": str(top), "PATH": os.environ.get("PATH", "/usr/bin:/bin"), "TQDM_DISABLE": "1",
               "PYTHONPATH": str(ROOT)}
        if as_root:
            cmd = ["setpriv", f"--reuid={NOBODY_UID}", f"--regid={NOBODY_UID}", "--clear-groups", *cmd]
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=180, cwd=top)
        assert res.returncode == 0, res.stderr
        assert f"warning: {d / 'locked'}: cannot list this directory (Permission denied)" in res.stderr
        assert "internal error" not in res.stderr and "Traceback" not in res.stderr
        assert "3 flight(s): 1 identified" in res.stdout and "2 failed" in res.stdout
        assert "1 warning(s) on stderr" in res.stdout
        df = pd.read_parquet(out).set_index("file")
        assert sorted(df.index) == [str(d / "noexec" / "visible-lab-2023-10-17.bag"), str(d / "secret.bag"),
                                    str(d / "wind-gust-2s.db3")]
        for bad in (d / "noexec" / "visible-lab-2023-10-17.bag", d / "secret.bag"):
            assert df.loc[str(bad), "error"] == f"{bad}: cannot read (Permission denied)"
        assert pd.isna(df.loc[str(d / "wind-gust-2s.db3"), "error"])
    finally:
        for p in (top / "flights" / "locked", top / "flights" / "noexec"):
            with contextlib.suppress(OSError):
                os.chmod(p, 0o755)
        if as_root:
            shutil.rmtree(top, ignore_errors=True)


# -- item 7: two batches on one table -----------------------------------------------------------------------------

AT_ONCE_SCRIPT = """
import sys, time
from pathlib import Path
from ident.cli import main  # imported first, then both start together when the test says go
go = Path(sys.argv[1])
Path(sys.argv[2]).touch()
while not go.exists():
    time.sleep(0.01)
sys.exit(main(["batch", *sys.argv[3:]]))
"""


def _two_at_once(tmp_path: Path) -> tuple[Path, list[Path], list[subprocess.Popen[str]], list[tuple[str, str]]]:
    """Two real batches over other flights (a/, b/: a good flight and one that fails each) onto one table,
    released at the same moment."""
    dirs = [tmp_path / "a", tmp_path / "b"]
    for x, good in zip(dirs, SMALL[:2], strict=True):
        _flights(x, (good, "lab-2023-10-17.bag"), prefix=f"{x.name}-")
    out = tmp_path / "r.parquet"
    go = tmp_path / "go"
    ready = [tmp_path / f"ready-{x.name}" for x in dirs]
    procs = [subprocess.Popen([sys.executable, "-c", AT_ONCE_SCRIPT, str(go), str(r), str(x), "-o", str(out)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(),
                              start_new_session=True) for r, x in zip(ready, dirs, strict=True)]
    try:
        deadline = time.monotonic() + 120  # until both have imported the project, so that they start together
        while time.monotonic() < deadline and not all(r.exists() for r in ready):
            assert all(p.poll() is None for p in procs), [p.communicate() for p in procs]
            time.sleep(0.05)
        go.touch()
        outs = [p.communicate(timeout=180) for p in procs]
    finally:
        for p in procs:
            _stop(p)
    return out, dirs, procs, outs


def test_two_batches_on_one_table_keep_every_flight(tmp_path: Path) -> None:
    """The second waits for the first (saying so), then adds its flights to the first's table: before, the table
    held only one run's rows. (Refusing instead, ``--lock-wait 0``: the next test.)"""
    out, dirs, procs, outs = _two_at_once(tmp_path)
    assert [p.returncode for p in procs] == [0, 0], outs
    waited = [i for i, (_, err) in enumerate(outs) if "in use by another batch" in err]
    assert len(waited) == 1, outs
    other = procs[1 - waited[0]]
    assert f"{out} is in use by another batch (pid {other.pid}); waiting for it to finish" in outs[waited[0]][1]
    df = pd.read_parquet(out).set_index("file")
    assert sorted(df.index) == sorted(str(p) for x in dirs for p in x.iterdir())  # four flights, one row each
    assert df["error"].isna().tolist() == [not f.endswith("lab-2023-10-17.bag") for f in df.index]
    assert not batch.lock_path(out).exists() and not batch.journal_dir(out).exists()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (not gone, not a zombie)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


def _children(pid: int) -> set[int]:
    return {int(c) for t in Path(f"/proc/{pid}/task").iterdir() for c in (t / "children").read_text().split()}


def test_a_killed_batch_leaves_no_lock_held_by_its_workers(tmp_path: Path) -> None:
    """``kill -9`` of a --jobs 2 batch while a worker is still busy: the worker (forked with the lock's file open)
    must not keep the table locked, so the next batch runs at once while that orphan is still alive; the idle
    worker sees its parent gone and exits."""
    d = tmp_path / "flights"
    _flights(d, ("lab-2023-10-17.bag",))
    _flights(d, ("wind-gust-2s.db3",), prefix="victim-always-")
    marks = tmp_path / "marks"
    marks.mkdir()
    out = tmp_path / "r.parquet"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(marks), str(d), "-o", str(out), "--jobs", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=_env(), start_new_session=True)
    worker = None
    try:
        deadline = time.monotonic() + 120
        while not list(marks.iterdir()) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.05)
        [mark] = list(marks.iterdir())
        worker = int(mark.name.rsplit(".", 1)[1])
        workers = _children(proc.pid)
        assert worker in workers and len(workers) == 2
        proc.kill()  # the batch itself; its worker sleeps on in the victim's flight
        proc.wait(timeout=30)
        [idle] = workers - {worker}
        deadline = time.monotonic() + 30
        while _alive(idle) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(idle), "the idle worker outlived its parent"
        assert _alive(worker)
        assert batch.lock_path(out).exists()
        with bounded(120):
            assert _run(d, "-o", out, "--lock-wait", "0") == 0
        assert _alive(worker)  # the run above did not wait for it
        df = pd.read_parquet(out).set_index("file")
        assert pd.isna(df.loc[str(d / "victim-always-wind-gust-2s.db3"), "error"])
    finally:
        _stop(proc)
        if worker is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(worker, signal.SIGKILL)


LOCK_HOLDER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT)
fcntl.flock(fd, fcntl.LOCK_EX)
os.write(fd, f"{os.getpid()} {os.uname().nodename}\\n".encode())
print("locked", flush=True)
time.sleep(300)
"""


def test_lock_held_refused_bounded_wait_and_stale_lock(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Another process holding the lock: refused at once with --lock-wait 0, after the bounded wait otherwise (the
    wait said on stderr); once that process is killed (SIGKILL: the kernel drops its lock, the file stays), the
    next batch runs at once and removes the lock file."""
    d = tmp_path / "flights"
    _flights(d, SMALL[2:3])
    out = tmp_path / "r.parquet"
    lock = tmp_path / ".r.parquet.lock"
    holder = subprocess.Popen([sys.executable, "-c", LOCK_HOLDER, str(lock)], stdout=subprocess.PIPE, text=True,
                              start_new_session=True)
    try:
        assert holder.stdout is not None and holder.stdout.readline() == "locked\n"
        capsys.readouterr()
        monkeypatch.setattr(batch.journal, "LOCK_WAIT_S", 0.0, raising=False)  # the default --lock-wait, for this test
        with bounded(60):
            assert _run(d, "-o", out) == 2
        assert capsys.readouterr().err == (f"palletrone-ident batch: error: {out}: in use by another batch (pid "
                                           f"{holder.pid}); try again when it has finished, or give --lock-wait "
                                           "SECONDS to wait for it\n")
        t0 = time.monotonic()
        with bounded(60):
            assert _run(d, "-o", out, "--lock-wait", "0.5") == 2
        assert 0.5 <= time.monotonic() - t0 < 30
        err = capsys.readouterr().err
        assert err.startswith(f"palletrone-ident batch: {out} is in use by another batch (pid {holder.pid}); "
                              "waiting for it to finish (up to 0.5 s, --lock-wait)\n")
        assert err.endswith(f"error: {out}: in use by another batch (pid {holder.pid}) for more than 0.5 s; try "
                            "again when it has finished\n")
        assert not out.exists()
    finally:
        _stop(holder)
    assert batch.lock_path(out) == lock
    assert lock.exists()  # left by the killed process, no longer locked
    with bounded(120):
        assert _run(d, "-o", out, "--lock-wait", "0") == 0
    assert pd.read_parquet(out)["error"].isna().all()
    assert not lock.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["flights", "r.parquet", "r.trend.png"]
    capsys.readouterr()
    assert _run(d, "-o", out, "--lock-wait", "nan") == 2
    assert "--lock-wait" in capsys.readouterr().err


# -- item 8: symlink cycles ---------------------------------------------------------------------------------------


def test_symlink_cycles_are_followed_once(tmp_path: Path) -> None:
    """``ln -s . d/self; ln -s .. d/up`` (and one deeper): each real directory is searched once; before, the search
    never ended."""
    d = tmp_path / "flights"
    [a] = _flights(d, SMALL[:1])
    [b] = _flights(d / "sub", SMALL[2:3])
    (d / "self").symlink_to(".")
    (d / "up").symlink_to("..")
    (d / "sub" / "loop").symlink_to("../..")
    (d / "sub" / "again").symlink_to(d / "sub")
    with bounded(20):
        assert batch.find_logs([d]) == [a, b]
        found = batch.find_logs([d / "sub", d, d / "self" / "up"])  # each flight once, under the first name found
        assert sorted(p.resolve() for p in found) == [a.resolve(), b.resolve()]
    out = tmp_path / "r.parquet"
    with bounded(120):
        assert _run(d, "-o", out) == 0
    df = pd.read_parquet(out)
    assert list(df["file"]) == [str(a), str(b)] and df["error"].isna().all()


# -- item 9 (batch side): FIFOs are never opened ------------------------------------------------------------------


def test_fifos_are_error_rows_and_never_opened(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A FIFO named like a log in a searched directory, and one named on the command line, are error rows "not a
    regular file (a FIFO)" (a FIFO not named like a log is no log: skipped); nothing blocks, also when the second
    run hashes every file first. Before: the batch blocked forever opening the FIFO."""
    d = tmp_path / "flights"
    [good] = _flights(d, SMALL[2:3])
    os.mkfifo(d / "x.mcap")
    os.mkfifo(d / "notes")
    named = tmp_path / "named.db3"
    os.mkfifo(named)
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    os.mkfifo(bag / "bag_0.db3")
    out = tmp_path / "r.parquet"
    with bounded(20):
        for fifo in (d / "x.mcap", named, bag):
            with pytest.raises(UnknownFormatError, match="not a regular file"):
                batch.content_hash(fifo)
        [row] = batch.identify_file(str(named))
        assert row["error"] == f"{named}: not a regular file (a FIFO); not opened"
        assert batch.find_logs([d, named]) == [d / "wind-gust-2s.db3", d / "x.mcap", named]
    for attempt in ("first run", "second run: every file hashed first"):
        capsys.readouterr()
        with bounded(120):
            assert _run(d, named, "-o", out) == 0, attempt
        std = capsys.readouterr()
        assert "3 flight(s): " in std.out and "2 failed" in std.out, attempt
        df = pd.read_parquet(out).set_index("file")
        assert sorted(df.index) == sorted([str(good), str(d / "x.mcap"), str(named)])
        for fifo in (d / "x.mcap", named):
            assert df.loc[str(fifo), "error"] == f"{fifo}: not a regular file (a FIFO); not opened", attempt
        assert pd.isna(df.loc[str(good), "error"])
