"""``palletrone-review --serve-web`` with real processes (issue 12, item 10): the ``rerun`` server dies with the review
process whatever stops it (SIGTERM, SIGINT, SIGHUP, SIGKILL), a busy port is an error before anything starts, and a
non-loopback ``--bind`` warns that the flight is visible on the network.

Every process is bounded in time and killed (by pid) in ``finally``. The review runs as ``python -m dashboards.cli``
with this checkout first on ``PYTHONPATH`` (the code under test, also from a git worktree)."""

from __future__ import annotations

import contextlib
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from dashboards.errors import ViewerError
from dashboards.viewer import free_port
from palletrone_logs.writers import write
from replay.params import load_profile
from replay.scenarios import get_scenario
from replay.simlog import run_scenario, to_flight_log

ROOT = Path(__file__).resolve().parents[2]
STARTUP_S = 150.0  # import + review of a 1 s flight + rerun start; ~10 s on an idle machine, more on a busy one
GONE_S = 5.0  # after the parent ended: the ports are free and the server is gone within this


@pytest.fixture(scope="module")
def small_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """exp3-cargo, 1 s, simulated and written as MCAP by the project's writer (aux streams at 200 Hz)."""
    params = load_profile("paper")
    res = run_scenario(get_scenario("exp3-cargo"), params, seed=0, duration=1.0)
    log = to_flight_log(res, params, name="exp3-cargo-1s", aux_rate_hz=200.0)
    return write(log, tmp_path_factory.mktemp("flight") / "exp3-cargo-1s.mcap")


class Review:
    """``palletrone-review LOG --serve-web ...`` as a child process; its stderr read line by line in a thread."""

    def __init__(self, log: Path, out: Path, *extra: str) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        cmd = [sys.executable, "-m", "dashboards.cli", str(log), "-o", str(out), "--no-progress", "--no-compare",
               "--serve-web", *extra]
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str | None] = queue.Queue()
        self.seen: list[str] = []
        self.servers: list[int] = []  # its children once seen: killed at the end even when they outlived it
        self.eof = False
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.put(line)
        self.lines.put(None)

    def wait_for(self, text: str, timeout: float, *others: str) -> str | None:
        """The first stderr line containing ``text`` or one of ``others`` (``None`` when the process ended first or
        on timeout)."""
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                line = self.lines.get(timeout=min(left, 1.0))
            except queue.Empty:
                continue
            if line is None:
                self.eof = True
                return None
            self.seen.append(line)
            if any(t in line for t in (text, *others)):
                return line
        return None

    def rest(self, timeout: float = 10.0) -> str:
        """stderr up to the end (after the process ended)."""
        deadline = time.monotonic() + timeout
        while not self.eof and time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line is None:
                self.eof = True
            else:
                self.seen.append(line)
        return "".join(self.seen)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=30)


@pytest.fixture
def reviews() -> Iterator[list[Review]]:
    """Every Review started by a test, and every process it had started, killed (by pid) at the end."""
    started: list[Review] = []
    yield started
    for r in started:
        kids = _descendants(r.proc.pid) + r.servers
        r.kill()
        for pid in kids:
            _kill(pid)


def _ppid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return int(stat.rpartition(")")[2].split()[1])


def _alive(pid: int) -> bool:
    """The process exists and is not a zombie (one killed after its parent died may wait for init to reap it)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def _descendants(pid: int) -> list[int]:
    """Children, grandchildren, ... of ``pid`` (from /proc)."""
    procs = [int(p.name) for p in Path("/proc").iterdir() if p.name.isdigit()]
    parents = {p: _ppid(p) for p in procs}
    out: list[int] = []
    frontier = [pid]
    while frontier:
        kids = [p for p, pp in parents.items() if pp in frontier and p not in out]
        out += kids
        frontier = kids
    return out


def _kill(pid: int) -> None:
    if _alive(pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _listeners(port: int) -> set[int]:
    """Pids of the processes holding a listening TCP socket on ``port`` (/proc/net/tcp{,6} and /proc/*/fd)."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if f[3] == "0A" and int(f[1].rpartition(":")[2], 16) == port:  # state 0A = LISTEN
                inodes.add(f[9])
    pids = set()
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            links = [os.readlink(fd) for fd in (proc / "fd").iterdir()]
        except OSError:
            continue
        if any(link == f"socket:[{i}]" for i in inodes for link in links):
            pids.add(int(proc.name))
    return pids


def _port_free(port: int) -> bool:
    """Nothing listens on 127.0.0.1:``port`` (a server could bind it, as servers do, with SO_REUSEADDR)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


@pytest.mark.parametrize(("sig", "status"), [(signal.SIGTERM, 128 + signal.SIGTERM), (signal.SIGINT, 0),
                                             (signal.SIGHUP, 128 + signal.SIGHUP), (signal.SIGKILL, -signal.SIGKILL)],
                         ids=["SIGTERM", "SIGINT", "SIGHUP", "SIGKILL"])
def test_server_dies_with_the_review(small_flight: Path, tmp_path: Path, reviews: list[Review], sig: int,
                                     status: int) -> None:
    web, grpc = free_port(), free_port()
    r = Review(small_flight, tmp_path / "r.rrd", "--web-port", str(web), "--grpc-port", str(grpc))
    reviews.append(r)
    line = r.wait_for("serving", STARTUP_S)
    assert line is not None, f"not serving within {STARTUP_S:.0f} s:\n{r.rest()}"
    assert f"http://127.0.0.1:{web}/" in line
    servers = r.servers = _descendants(r.proc.pid)
    holders = _listeners(web) | _listeners(grpc)
    assert servers and holders and holders <= set(servers), (servers, holders)  # the ports are our child's

    os.kill(r.proc.pid, sig)
    ended = r.proc.wait(timeout=30)
    deadline = time.monotonic() + GONE_S
    while time.monotonic() < deadline and (any(map(_alive, servers)) or not (_port_free(web) and _port_free(grpc))):
        time.sleep(0.1)
    left = [p for p in servers if _alive(p)]
    assert not left, f"{signal.Signals(sig).name}: server processes {left} still running {GONE_S} s after the review"
    assert _port_free(web) and _port_free(grpc)
    err = r.rest()
    assert ended == status, err
    assert "warning" not in err  # 127.0.0.1: no network warning
    if sig != signal.SIGKILL:
        assert "stopped" in err


def test_busy_port_is_an_error_before_anything_starts(small_flight: Path, tmp_path: Path,
                                                      reviews: list[Review]) -> None:
    with socket.socket() as holder:  # the page port held, as by a --serve-web still running
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        busy = holder.getsockname()[1]
        r = Review(small_flight, tmp_path / "b.rrd", "--web-port", str(busy), "--grpc-port", str(free_port()))
        reviews.append(r)
        assert r.wait_for("serving", STARTUP_S) is None, "served (the old recording's port) instead of refusing"
        assert r.proc.wait(timeout=30) == 2
        err = r.rest().strip()
    assert err == f"palletrone-review: error: port {busy} on 127.0.0.1 is in use (another server, or a --serve-web " \
                  f"still running); choose another with --web-port"
    assert not (tmp_path / "b.rrd").exists()  # refused before the review was computed


def test_non_loopback_bind_warns(small_flight: Path, tmp_path: Path, reviews: list[Review]) -> None:
    web, grpc = free_port(), free_port()
    r = Review(small_flight, tmp_path / "w.rrd", "--bind", "0.0.0.0", "--web-port", str(web), "--grpc-port", str(grpc))
    reviews.append(r)
    line = r.wait_for("--bind", STARTUP_S, "serving")
    try:
        assert line is not None and "serving" not in line, r.rest()
        assert line.strip() == (f"palletrone-review: warning: --bind 0.0.0.0 is not a loopback address: the flight "
                                f"is then visible on the network to anyone who can reach this machine (ports {web} "
                                f"and {grpc})")
    finally:
        kids = _descendants(r.proc.pid)
        r.proc.send_signal(signal.SIGTERM)  # stop at once: nothing is served on 0.0.0.0 for long
        r.proc.wait(timeout=30)
        for pid in kids:
            _kill(pid)


def test_ports_urls_and_loopback() -> None:
    from dashboards.viewer import check_port_free, is_loopback, viewer_url

    assert all(map(is_loopback, ["127.0.0.1", "127.1.2.3", "::1", "localhost", "LOCALHOST", "[::1]"]))
    assert not any(map(is_loopback, ["0.0.0.0", "::", "10.0.0.1", "192.168.1.20", "example.org", ""]))
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen()
        busy = holder.getsockname()[1]
        with pytest.raises(ViewerError, match=rf"port {busy} on 127.0.0.1 is in use"):
            check_port_free("127.0.0.1", busy)
        with pytest.raises(ViewerError, match=rf"port {busy} on 0.0.0.0 is in use.*with --grpc-port$"):
            check_port_free("0.0.0.0", busy, "--grpc-port")  # the wildcard conflicts with a loopback listener
    check_port_free("127.0.0.1", busy)  # closed again
    assert viewer_url("::1", 9090, 9876) == "http://[::1]:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy"
    assert viewer_url("0.0.0.0", 1, 2).startswith("http://127.0.0.1:1/")
