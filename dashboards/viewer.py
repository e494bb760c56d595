"""Showing a written review: spawning the native viewer, serving the web viewer, and screenshots in headless Chromium.

Everything goes through the ``rerun`` executable of the installed ``rerun-sdk`` on an ``.rrd`` already written, so a
viewer that cannot start never loses the recording and never blocks the SDK (``rr.spawn`` without a display waits and
drops data). ``--serve-web`` is ``rerun --serve-web --bind ADDR`` (the CLI binds 0.0.0.0 unless told; we default to
127.0.0.1). Screenshots: the recording is served on 127.0.0.1 on free ports and Debian's ``chromium`` (headless,
software rasteriser SwiftShader; flags from ../shared/notes/libraries.md) renders the web viewer, captured over the
DevTools protocol once it has drawn.

Our children die with us: each is started with ``prctl(PR_SET_PDEATHSIG, SIGTERM)`` on Linux (the kernel sends it
SIGTERM when we die, even of SIGKILL), and ``--serve-web`` stops the server on SIGTERM, SIGINT and SIGHUP. The
``rerun`` started is the CLI binary itself (one process, holding both ports), not its Python wrapper.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import ipaddress
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import FrameType
from urllib.parse import quote

from palletrone_logs.atomic import atomic_path

from .errors import ViewerError

CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--disable-quic", "--enable-unsafe-swiftshader",
                  "--use-angle=swiftshader", "--hide-scrollbars")


def display_problem() -> str | None:
    """Why a native viewer cannot open here (``None`` when it can): on Linux/BSD it needs DISPLAY or
    WAYLAND_DISPLAY."""
    if sys.platform in ("darwin", "win32"):
        return None
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        return None
    return "no display: neither DISPLAY nor WAYLAND_DISPLAY is set"


def rerun_command() -> list[str]:
    """The ``rerun`` CLI binary of the installed ``rerun-sdk`` (not its Python wrapper, which would leave the binary
    running when stopped), else ``rerun`` beside the Python executable or on PATH, else ``python -m rerun``."""
    try:
        import rerun_cli

        binary = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if binary.is_file():
            return [str(binary)]
    except ImportError:
        pass
    beside = Path(sys.executable).parent / "rerun"
    if beside.is_file():
        return [str(beside)]
    found = shutil.which("rerun")
    return [found] if found else [sys.executable, "-m", "rerun"]


def spawn_viewer(rrd: Path) -> subprocess.Popen[bytes]:
    """Open the native viewer on ``rrd`` in its own session; returns at once (the viewer outlives us)."""
    problem = display_problem()
    if problem:
        raise ViewerError(f"--spawn: {problem}; not opening a viewer")
    return subprocess.Popen([*rerun_command(), str(rrd)], start_new_session=True, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def check_viewer_url(url: str, timeout: float = 2.0) -> None:
    """Raise :class:`ViewerError` unless something listens at the host and port of ``url``
    (``rerun+http://HOST:PORT/proxy``): streaming to nobody would otherwise wait for ever when the SDK flushes."""
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    if not parts.scheme.startswith("rerun") or not parts.hostname:
        raise ViewerError(f"--connect {url!r}: expected rerun+http://HOST:PORT/proxy")
    port = parts.port or 9876
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout):
            pass
    except OSError as err:
        raise ViewerError(f"--connect: no viewer listening at {parts.hostname}:{port} ({err.strerror or err}); start "
                          f"one with `rerun` (it listens on 9876) or leave --connect out") from err


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def is_loopback(host: str) -> bool:
    """True for ``localhost`` and the loopback addresses (127.0.0.0/8, ::1): nothing outside this machine can reach a
    server bound there. A host name other than ``localhost`` counts as not loopback (it is not resolved)."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def _probe_host(bind: str) -> str:
    """Where to connect to reach a server bound to ``bind`` (a wildcard address is reached on loopback)."""
    return {"0.0.0.0": "127.0.0.1", "": "127.0.0.1", "::": "::1"}.get(bind, bind)


def check_port_free(host: str, port: int, option: str = "") -> None:
    """Raise :class:`ViewerError` unless a server could listen on ``host:port`` now: the port is not in use (by an
    earlier ``--serve-web`` still running, say), ``host`` is an address of this machine, the port is allowed.
    ``option`` (``--web-port``) is named in the hint."""
    hint = f"; choose another with {option}" if option else ""
    try:
        infos = socket.getaddrinfo(host or None, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except (socket.gaierror, UnicodeError) as err:
        raise ViewerError(f"--bind {host!r}: not an address or host name this machine can bind to ({err})") from err
    family, kind, proto, _, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as servers do: a port left in TIME_WAIT is free
        try:
            s.bind(addr)
        except OSError as err:
            if err.errno == errno.EADDRINUSE:
                raise ViewerError(f"port {port} on {host} is in use (another server, or a --serve-web still running)"
                                  f"{hint}") from None
            if err.errno == errno.EADDRNOTAVAIL:
                raise ViewerError(f"--bind {host}: not an address of this machine") from None
            raise ViewerError(f"cannot listen on port {port} on {host}: {err.strerror or err}{hint}") from None


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def viewer_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web viewer page that opens the recording served by ``rerun --serve-web`` on ``grpc_port``."""
    page_host = _probe_host(host)
    grpc_host = "localhost" if page_host in ("127.0.0.1", "localhost", "::1") else page_host
    return (f"http://{_url_host(page_host)}:{web_port}/?url="
            + quote(f"rerun+http://{_url_host(grpc_host)}:{grpc_port}/proxy", safe=""))


def serve_command(rrd: Path, bind: str, web_port: int, grpc_port: int) -> list[str]:
    return [*rerun_command(), "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port), "--port",
            str(grpc_port), str(rrd)]


def _wait_listening(host: str, port: int, proc: subprocess.Popen[bytes], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ViewerError(f"the rerun web server exited with status {proc.returncode} before listening on "
                              f"{host}:{port}")
        with contextlib.suppress(OSError), socket.create_connection((host, port), timeout=0.5):
            return
        time.sleep(0.1)
    raise ViewerError(f"the rerun web server did not listen on {host}:{port} within {timeout:.0f} s")


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Stop ``proc`` and every process of its session (it was started with ``start_new_session``)."""
    for sig, wait in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 10.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=wait)
            break
        except subprocess.TimeoutExpired:
            continue


def _load_prctl() -> Callable[[int, int, int, int, int], int] | None:
    """libc's ``prctl`` (Linux), loaded before any fork; ``None`` elsewhere or when libc cannot be loaded."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        fn = libc.prctl
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    fn.restype = ctypes.c_int
    return fn


PR_SET_PDEATHSIG = 1
_PRCTL = _load_prctl()


def _die_with_parent() -> Callable[[], None] | None:
    """A ``preexec_fn`` that has the kernel send the child SIGTERM when we die (``PR_SET_PDEATHSIG``), also of
    SIGKILL, and ends the child at once if we died before it was set. ``None`` where there is no ``prctl`` (the
    signal handlers of :func:`serve_forever` still stop the child on SIGTERM, SIGINT and SIGHUP).

    The kernel sends it when the *thread* that started the child ends: children are started and stopped by the same
    thread here (the context managers below)."""
    prctl = _PRCTL
    if prctl is None:
        return None
    parent = os.getpid()

    def preexec() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent:  # we died between fork and prctl
            os._exit(1)

    return preexec


def _popen(cmd: list[str], stdout: int | None, stderr: int | None) -> subprocess.Popen[bytes]:
    """A child in its own session (so :func:`_stop` reaches its helpers) that dies with us."""
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=stdout, stderr=stderr, start_new_session=True,
                            preexec_fn=_die_with_parent())


class Stopped(BaseException):
    """SIGTERM or SIGHUP arrived while serving (SIGINT stays :class:`KeyboardInterrupt`). A :class:`BaseException`
    like that one, so that no ``except Exception`` on the way keeps the server running."""

    def __init__(self, signum: int) -> None:
        self.signum = signum
        super().__init__(signal.Signals(signum).name)


STOP_SIGNALS = tuple(s for s in (signal.SIGTERM, signal.SIGINT, getattr(signal, "SIGHUP", None)) if s is not None)
"""The signals that stop ``--serve-web`` (no SIGHUP on Windows)."""


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """While the block runs, SIGTERM and SIGHUP raise :class:`Stopped` and SIGINT :class:`KeyboardInterrupt`, so the
    ``finally`` of :func:`web_server` stops the server; later signals are ignored while it stops. A signal the
    process inherited as ignored (``nohup`` ignores SIGHUP) stays ignored. Only in the main thread (Python delivers
    signals there); elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stopping = False

    def handler(signum: int, frame: FrameType | None) -> None:
        nonlocal stopping
        if stopping:
            return
        stopping = True
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Stopped(signum)

    previous = {sig: signal.getsignal(sig) for sig in STOP_SIGNALS}
    for sig, old in previous.items():
        if old is not signal.SIG_IGN:
            signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if old is not None else signal.SIG_DFL)


@contextlib.contextmanager
def web_server(rrd: Path, bind: str = "127.0.0.1", web_port: int | None = None, grpc_port: int | None = None,
               timeout: float = 30.0, quiet: bool = True) -> Iterator[str]:
    """Serve ``rrd`` to the web viewer while the block runs; yields the page URL. The server is stopped after (and
    dies with us). A port in use is a :class:`ViewerError` before the server starts."""
    probe = _probe_host(bind)
    web = web_port or free_port(probe)
    grpc = grpc_port or free_port(probe)
    if web == grpc:
        raise ViewerError(f"--web-port and --grpc-port are both {web}; give them different ports")
    check_port_free(bind, grpc, "--grpc-port")
    check_port_free(bind, web, "--web-port")
    out = subprocess.DEVNULL if quiet else None
    proc = _popen(serve_command(rrd, bind, web, grpc), stdout=out, stderr=out)
    try:
        _wait_listening(probe, grpc, proc, timeout)
        _wait_listening(probe, web, proc, timeout)
        yield viewer_url(bind, web, grpc)
    finally:
        _stop(proc)


def serve_forever(rrd: Path, bind: str, web_port: int, grpc_port: int) -> int:
    """``--serve-web``: serve ``rrd`` until Ctrl-C (SIGINT: exit 0), SIGTERM or SIGHUP (exit 128 + the signal's
    number, as a shell reports a process ended by it); prints the page URL on stderr. The server is stopped in every
    case (and dies with us when we are killed outright)."""
    try:
        with stop_on_signals(), web_server(rrd, bind, web_port, grpc_port, quiet=False) as url:
            print(f"serving {rrd} to the web viewer on {bind}: open {url}  (Ctrl-C to stop)", file=sys.stderr)
            while True:
                time.sleep(1.0)
    except KeyboardInterrupt:
        print("stopped", file=sys.stderr)
        return 0
    except Stopped as sig:
        print(f"stopped ({sig})", file=sys.stderr)
        return 128 + sig.signum


def chromium_executable() -> str:
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found:
        return found
    if Path("/usr/bin/chromium").is_file():
        return "/usr/bin/chromium"
    raise ViewerError("--screenshot needs Debian's chromium (apt-get install chromium); it was not found on PATH")


def looks_blank(png: bytes | Path) -> bool:
    """True for a page that has not drawn the viewer yet (one flat colour but for a line of loading text)."""
    import io

    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png) if isinstance(png, bytes) else png, format="png")
    return bool(float(img[..., :3].std()) < 0.03)


def shows_recording(png: bytes | Path) -> bool:
    """True once the web viewer shows a recording opened with the review's blueprint: its time panel (collapsed, the
    timeline's bar along the bottom of the page) is drawn. Before that the page is the loading screen or Rerun's
    welcome page, whose bottom is one flat colour (the welcome page is otherwise full of text: on a busy machine it
    stayed the same picture for seconds, and was captured as the review)."""
    import io

    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png) if isinstance(png, bytes) else png, format="png")
    h, w = img.shape[:2]
    strip = img[int(0.965 * h):int(0.995 * h), int(0.2 * w):int(0.85 * w), :3]
    return bool(float(strip.std()) > 0.1)


def screenshot(rrd: Path, out_png: Path, *, window: tuple[int, int] = (1600, 900), settle_s: float = 2.0,
               timeout: float = 240.0) -> Path:
    """A PNG of the review as a person sees it in the web viewer (``rrd``'s default blueprint), via headless
    Chromium; written under a temporary name and renamed when complete.

    Chromium is driven over its DevTools protocol (``Page.captureScreenshot``, through tornado's websocket client):
    the page is captured every second until the viewer shows the recording (:func:`shows_recording`: not the loading
    screen, one flat colour, nor Rerun's welcome page), then every ``settle_s`` until three captures are the same
    picture (the recording has finished streaming in). What made it slow (2.5-3 min for the Review tab, on 2 busy
    cores) was mostly not the data but the picture never settling: Rerun's default 3D eye eased towards the scene's
    bounds as they grew, and every frame of that is drawn by the software rasteriser; the blueprint's fixed eye
    (:func:`dashboards.blueprints.eye_controls`) ends that. The recording is served without the timelines the blueprint
    does not show (:func:`served_copy`). (``--screenshot`` with ``--virtual-time-budget`` captured the loading screen
    on a busy machine: the WebAssembly compile does not hold virtual time back.)"""
    chromium = chromium_executable()
    out_png = Path(out_png)
    with tempfile.TemporaryDirectory(prefix="palletrone-screenshot-") as work:
        served = served_copy(rrd, Path(work) / rrd.name)
        with web_server(served) as url, atomic_path(out_png) as tmp:
            tmp.write_bytes(_capture(chromium, url, window, settle_s, timeout))
    return out_png


LOAD_SCALE = 0.5
"""The page's size while the recording streams in, as a fraction of the screenshot's: the software rasteriser draws
every frame of the way on the CPU the viewer needs to take the data in."""
SCREENSHOT_DROPS_TIMELINES = ("log_time",)
"""Timelines the screenshot's copy of the recording leaves out: the blueprint shows ``flight_time`` only, and each
timeline is a column of every chunk the web viewer must take in before it draws."""


def not_shown(rrd: Path) -> list[str]:
    """The entities of ``rrd`` that no tab shows (:data:`dashboards.blueprints.NOT_SHOWN`, under any root: a
    multi-flight review's ``/flights/<name>/`` too)."""
    import rerun.chunk as rc

    from .blueprints import NOT_SHOWN

    paths = {ch.entity_path for ch in rc.RrdReader(rrd).stream()}
    return sorted(p for p in paths if any(p == f"/{s}" or p.endswith(f"/{s}") for s in NOT_SHOWN))


def served_copy(rrd: Path, out: Path, timeout: float = 60.0) -> Path:
    """What the screenshot serves: ``rrd`` without :data:`SCREENSHOT_DROPS_TIMELINES` and the entities no tab shows
    (:func:`not_shown`) (``rerun rrd filter``, written to ``out``); ``rrd`` itself when that fails (the picture is the
    same, only the viewer has more to take in)."""
    try:
        drop = not_shown(rrd)
    except Exception:  # an unreadable recording is served as it is (the viewer says what is wrong)
        return rrd
    cmd = [*rerun_command(), "rrd", "filter", *[a for t in SCREENSHOT_DROPS_TIMELINES for a in ("--drop-timeline", t)],
           *[a for e in drop for a in ("--drop-entity", e)], str(rrd), "-o", str(out)]
    try:
        done = subprocess.run(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              timeout=timeout, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return rrd
    return out if done.returncode == 0 and out.is_file() and out.stat().st_size > 0 else rrd


def _capture(chromium: str, url: str, window: tuple[int, int], settle_s: float, timeout: float) -> bytes:
    import asyncio

    with tempfile.TemporaryDirectory(prefix="chromium-") as prof:
        cmd = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={prof}", f"--window-size={window[0]},{window[1]}",
               "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0", url]
        proc = _popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            return asyncio.run(asyncio.wait_for(_devtools_capture(Path(prof), proc, window, settle_s), timeout))
        except TimeoutError as err:
            raise ViewerError(f"the web viewer had not drawn the review within {timeout:.0f} s") from err
        finally:
            _stop(proc)  # chromium and its helper processes


async def _devtools_capture(profile: Path, proc: subprocess.Popen[bytes], window: tuple[int, int],
                            settle_s: float) -> bytes:
    import asyncio
    import base64
    import json
    import urllib.request

    from tornado.websocket import websocket_connect

    port_file = profile / "DevToolsActivePort"
    while not port_file.is_file() or not port_file.read_text().strip():
        if proc.poll() is not None:
            raise ViewerError(f"chromium exited with status {proc.returncode} before it was ready")
        await asyncio.sleep(0.2)
    port = int(port_file.read_text().split()[0])
    page = None
    while page is None:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:  # localhost only
            page = next((t for t in json.load(r) if t.get("type") == "page"), None)
        if page is None:
            await asyncio.sleep(0.2)
    ws = await websocket_connect(page["webSocketDebuggerUrl"], max_message_size=256 * 2**20)
    counter = 0

    async def shot() -> bytes:
        nonlocal counter
        counter += 1
        await ws.write_message(json.dumps({"id": counter, "method": "Page.captureScreenshot",
                                           "params": {"format": "png"}}))
        while True:
            msg = await ws.read_message()
            if msg is None:
                raise ViewerError("chromium closed the DevTools connection")
            reply = json.loads(msg)
            if reply.get("id") == counter:
                if "error" in reply:
                    raise ViewerError(f"chromium could not capture the page: {reply['error']}")
                return base64.b64decode(reply["result"]["data"])

    async def size(w: int, h: int) -> None:
        nonlocal counter
        counter += 1
        await ws.write_message(json.dumps({"id": counter, "method": "Emulation.setDeviceMetricsOverride",
                                           "params": {"width": w, "height": h, "deviceScaleFactor": 1,
                                                      "mobile": False}}))

    async def settled() -> bytes:
        # the recording is still streaming in: wait until three captures settle_s apart are the same picture (two
        # alone were once the empty layout, drawn before the data, on a busy machine)
        previous, same = await shot(), 0
        while True:
            await asyncio.sleep(settle_s)
            current = await shot()
            same = same + 1 if current == previous else 0
            if same >= 2:
                return current
            previous = current

    try:
        # the recording streams in while the page is small (every frame drawn on the way costs a quarter), then the
        # page is drawn at its size once
        await size(max(320, int(window[0] * LOAD_SCALE)), max(180, int(window[1] * LOAD_SCALE)))
        while True:
            first = await shot()
            if not looks_blank(first) and shows_recording(first):
                break
            await asyncio.sleep(1.0)
        await settled()
        await size(*window)
        return await settled()
    finally:
        ws.close()
