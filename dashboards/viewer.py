"""Showing a written review: spawning the native viewer, serving the web viewer, and screenshots in headless Chromium.

Everything goes through the ``rerun`` executable of the installed ``rerun-sdk`` on an ``.rrd`` already written, so a
viewer that cannot start never loses the recording and never blocks the SDK (``rr.spawn`` without a display waits and
drops data). ``--serve-web`` is ``rerun --serve-web --bind ADDR`` (the CLI binds 0.0.0.0 unless told; we default to
127.0.0.1). Screenshots: the recording is served on 127.0.0.1 on free ports and Debian's ``chromium`` (headless,
software rasteriser SwiftShader; flags from ../shared/notes/libraries.md) renders the web viewer, captured over the
DevTools protocol once it has drawn.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from urllib.parse import quote

from palletrone_logs.writers import atomic_path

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
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def viewer_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web viewer page that opens the recording served by ``rerun --serve-web`` on ``grpc_port``."""
    page_host = "127.0.0.1" if host in ("0.0.0.0", "::", "") else host
    grpc_host = "localhost" if page_host in ("127.0.0.1", "localhost", "::1") else page_host
    return f"http://{page_host}:{web_port}/?url=" + quote(f"rerun+http://{grpc_host}:{grpc_port}/proxy", safe="")


def serve_command(rrd: Path, bind: str, web_port: int, grpc_port: int) -> list[str]:
    return [*rerun_command(), "--serve-web", "--bind", bind, "--web-viewer-port", str(web_port), "--port",
            str(grpc_port), str(rrd)]


def _wait_listening(host: str, port: int, proc: subprocess.Popen[bytes], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ViewerError(f"the rerun web server exited with status {proc.returncode} before listening on "
                              f"{host}:{port}")
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.settimeout(0.5)
            if s.connect_ex((host, port)) == 0:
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


@contextlib.contextmanager
def web_server(rrd: Path, bind: str = "127.0.0.1", web_port: int | None = None, grpc_port: int | None = None,
               timeout: float = 30.0, quiet: bool = True) -> Iterator[str]:
    """Serve ``rrd`` to the web viewer while the block runs; yields the page URL. The server is stopped after."""
    probe = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
    web = web_port or free_port(probe)
    grpc = grpc_port or free_port(probe)
    out = subprocess.DEVNULL if quiet else None
    proc = subprocess.Popen(serve_command(rrd, bind, web, grpc), stdin=subprocess.DEVNULL, stdout=out, stderr=out,
                            start_new_session=True)
    try:
        _wait_listening(probe, grpc, proc, timeout)
        _wait_listening(probe, web, proc, timeout)
        yield viewer_url(bind, web, grpc)
    finally:
        _stop(proc)


def serve_forever(rrd: Path, bind: str, web_port: int, grpc_port: int) -> int:
    """``--serve-web``: serve ``rrd`` until interrupted (Ctrl-C); prints the page URL on stderr."""
    with web_server(rrd, bind, web_port, grpc_port, quiet=False) as url:
        print(f"serving {rrd} to the web viewer on {bind}: open {url}  (Ctrl-C to stop)", file=sys.stderr)
        try:
            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            print("stopped", file=sys.stderr)
    return 0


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


def screenshot(rrd: Path, out_png: Path, *, window: tuple[int, int] = (1600, 900), settle_s: float = 3.0,
               timeout: float = 240.0) -> Path:
    """A PNG of the review as a person sees it in the web viewer (``rrd``'s default blueprint), via headless
    Chromium; written under a temporary name and renamed when complete.

    Chromium is driven over its DevTools protocol (``Page.captureScreenshot``, through tornado's websocket client):
    the page is captured every second until the viewer has drawn (the loading screen is one flat colour), then every
    ``settle_s`` until two captures are the same picture (the recording has finished streaming in).
    (``--screenshot`` with ``--virtual-time-budget`` captured the loading screen on a busy machine: the WebAssembly
    compile does not hold virtual time back.)"""
    chromium = chromium_executable()
    out_png = Path(out_png)
    with web_server(rrd) as url, atomic_path(out_png) as tmp:
        tmp.write_bytes(_capture(chromium, url, window, settle_s, timeout))
    return out_png


def _capture(chromium: str, url: str, window: tuple[int, int], settle_s: float, timeout: float) -> bytes:
    import asyncio

    with tempfile.TemporaryDirectory(prefix="chromium-") as prof:
        cmd = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={prof}", f"--window-size={window[0]},{window[1]}",
               "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0", url]
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                start_new_session=True)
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

    try:
        counter += 1
        metrics = {"width": window[0], "height": window[1], "deviceScaleFactor": 1, "mobile": False}
        await ws.write_message(json.dumps({"id": counter, "method": "Emulation.setDeviceMetricsOverride",
                                           "params": metrics}))
        while looks_blank(await shot()):
            await asyncio.sleep(1.0)
        # the recording is still streaming in: wait until two captures settle_s apart are the same picture
        previous = await shot()
        while True:
            await asyncio.sleep(settle_s)
            current = await shot()
            if current == previous:
                return current
            previous = current
    finally:
        ws.close()
