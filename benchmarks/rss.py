"""Peak resident memory of a command run in a new Python process, for the benchmarks' memory bounds.

The child reports its own high-water mark, ``VmHWM`` of /proc/self/status, as it exits (``ru_maxrss`` where there is
no /proc). ``ru_maxrss`` of a child as its parent sees it (``wait4``, ``/usr/bin/time``) is not used: it survives
``execve``, so a child started by a benchmark that holds a 10-minute flight would report at least the benchmark's
own size. ``tree``: the checkout whose packages the child imports (``PYTHONPATH``, ahead of the editable install),
so one benchmark measures today's code beside another tree's (``git worktree add /tmp/old HEAD``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

MIB = 2**20

# run ``module:function`` (a console script's entry point) or a script with argv; VmHWM (bytes) to a file at exit
_WRAPPER = r"""
import atexit, importlib, sys

def _hwm():
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024

_out, _entry = sys.argv[1], sys.argv[2]
atexit.register(lambda: open(_out, "w", encoding="ascii").write(str(_hwm())))
sys.argv = [sys.argv[3], *sys.argv[4:]]
if _entry.endswith(".py"):  # a script
    import runpy
    runpy.run_path(_entry, run_name="__main__")
else:  # module:function, a console script's entry point
    _module, _func = _entry.split(":")
    sys.exit(getattr(importlib.import_module(_module), _func)())
"""


@dataclass
class Run:
    """One measured run: exit code, wall seconds, peak RSS in bytes, captured output."""

    returncode: int
    seconds: float
    peak_bytes: int
    stdout: str
    stderr: str

    @property
    def peak_mib(self) -> float:
        return self.peak_bytes / MIB


def tree_env(tree: Path | None) -> dict[str, str]:
    """The environment of a child importing ``tree``'s packages first (``None``: the caller's environment)."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = str(Path(tree).resolve())
    return env


def run_entry(entry: str, args: list[str], *, tree: Path | None = None, prog: str = "prog",
              timeout: float | None = None) -> Run:
    """Run the console entry point ``entry`` (``"dashboards.cli:main"``) with ``args`` in a new process that
    imports ``tree``'s code; its wall time and its own peak RSS."""
    with tempfile.TemporaryDirectory(prefix="rss-") as tmp:
        hwm = Path(tmp) / "hwm"
        t0 = time.perf_counter()
        # -P: no current directory on sys.path, so PYTHONPATH's tree comes first even when run inside another
        res = subprocess.run([sys.executable, "-P", "-c", _WRAPPER, str(hwm), entry, prog, *args],
                             capture_output=True, text=True, env=tree_env(tree), timeout=timeout, check=False)
        seconds = time.perf_counter() - t0
        peak = int(hwm.read_text(encoding="ascii")) if hwm.exists() else 0
    return Run(res.returncode, seconds, peak, res.stdout, res.stderr)


def run_code(code: str, args: list[str], *, tree: Path | None = None, timeout: float | None = None) -> Run:
    """Run Python ``code`` (``sys.argv[1:]`` = ``args``) in a new process importing ``tree``'s code; the code's
    last stdout line is kept in :attr:`Run.stdout`, the process's own peak RSS measured as by :func:`run_entry`."""
    with tempfile.TemporaryDirectory(prefix="rss-") as tmp:
        script = Path(tmp) / "child.py"
        script.write_text(code, encoding="utf-8")
        return run_entry(str(script), args, tree=tree, prog=str(script), timeout=timeout)
