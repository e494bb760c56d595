"""What every benchmark script shares: the code fingerprint, the provenance line of its table, and the rewriting of
its block in the README.

* :func:`fingerprint`: a short sha256 of the product packages a benchmark exercises (every file under them but
  caches: the sources and the parameter profiles), the same computation in every script, so that a table says which
  code it measured and whether that is still today's code.
* :class:`Provenance`: taken at the start of a run and finished at its end, it gives the line each table carries under
  its title: the date, the command as run (its arguments, not a description of them), the fingerprint with the
  commit and whether the packages had uncommitted changes, the baseline tree's commit and fingerprint where there is
  one, and a warning when the code changed while the benchmark ran.
* :func:`replace_block` / :func:`write_readme`: a table lives in the README between ``<!-- bench-NAME:start -->`` and
  ``<!-- bench-NAME:end -->``; ``--readme`` replaces what is between the markers and nothing else.
* The rest of a script's frame: :func:`parser` and :func:`output_options` (``--markdown``, ``--readme``),
  :func:`write_table` (the table to stdout, ``--markdown`` and the README block), :func:`median_time` (the median
  of repeated calls) and :func:`machine_line` (Python, numpy, CPUs and the load average under a table's title).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import hashlib
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
LAYERS = ("palletrone_logs", "replay", "ident", "dashboards")  # the product, in import order (ARCHITECTURE.md)
_SKIP_SUFFIXES = (".pyc", ".pyo", ".nbi", ".nbc")  # byte code and numba's caches, never sources


# -- code fingerprint --------------------------------------------------------------------------------------------------


def source_files(packages: Iterable[str], root: Path = ROOT) -> list[Path]:
    """The files of ``packages`` (directories under ``root``) that the fingerprint covers, sorted: everything but
    ``__pycache__`` and compiled caches."""
    out = []
    for pkg in sorted(set(packages)):
        base = Path(root) / pkg
        if not base.is_dir():
            raise FileNotFoundError(f"{base}: no such package directory")
        out += [f for f in base.rglob("*") if f.is_file() and "__pycache__" not in f.relative_to(root).parts
                and not f.name.endswith(_SKIP_SUFFIXES)]
    return sorted(out, key=lambda f: f.relative_to(root).as_posix())


def fingerprint(packages: Iterable[str], root: Path = ROOT) -> str:
    """12 hex digits of sha256 over each file's path (relative to ``root``) and bytes, in path order: the same code
    gives the same fingerprint on any machine, and any change to a file, a new file or a renamed one changes it."""
    h = hashlib.sha256()
    for f in source_files(packages, root):
        rel = f.relative_to(root).as_posix().encode()
        data = f.read_bytes()
        h.update(len(rel).to_bytes(8, "little") + rel + len(data).to_bytes(8, "little"))
        h.update(data)
    return h.hexdigest()[:12]


def _git(tree: Path, *args: str) -> str | None:
    """Output of a read-only git command in ``tree`` (``None`` when it is not a checkout or git is missing)."""
    try:
        res = subprocess.run(["git", "--no-optional-locks", "-C", str(tree), *args], capture_output=True, text=True,
                             timeout=30, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def describe_tree(packages: Sequence[str], tree: Path = ROOT) -> str:
    """``1c8f297, no uncommitted changes there`` (or ``with uncommitted changes to …``): the tree's commit and the
    state of ``packages`` in it."""
    head = _git(tree, "rev-parse", "--short", "HEAD")
    if head is None:
        return "not a git checkout"
    status = _git(tree, "status", "--porcelain", "--untracked-files=normal", "--", *packages) or ""
    # porcelain lines are "XY PATH" (the stripped output loses the first line's leading blank: split on it)
    changed = sorted({line.split(maxsplit=1)[1].split("/", 1)[0] for line in status.splitlines() if line.strip()})
    return f"HEAD {head}, " + (f"with uncommitted changes to {', '.join(changed)}" if changed
                               else "no uncommitted changes there")


# -- provenance of a run -----------------------------------------------------------------------------------------------

_OUTPUT_OPTIONS = ("--readme", "--markdown")  # where the table goes, not what was measured


def command_line(script: str, argv: Sequence[str]) -> str:
    """``SCRIPT ARGS`` as run, without the output options (``--readme [PATH]``, ``--markdown PATH``)."""
    args, i = [], 0
    while i < len(argv):
        a = argv[i]
        name = a.split("=", 1)[0]
        i += 1
        if name not in _OUTPUT_OPTIONS:
            args.append(a)
        elif "=" not in a and i < len(argv) and (name == "--markdown" or not argv[i].startswith("-")):
            i += 1  # the option's value
    return " ".join([script, *(shlex.quote(a) for a in args)])


def script_name(path: str | Path, root: Path = ROOT) -> str:
    """A script's path relative to the checkout (``benchmarks/bench_load.py``), else its file name."""
    p = Path(path).resolve()
    return p.relative_to(root).as_posix() if p.is_relative_to(root) else p.name


@dataclass
class Provenance:
    """Which code a run measured, with what arguments, when. :meth:`start` before measuring, :meth:`finish` after."""

    script: str  # as :func:`script_name` gives it
    argv: list[str]
    packages: tuple[str, ...]
    root: Path = ROOT
    baseline: Path | None = None
    started: _dt.datetime = field(default_factory=lambda: _dt.datetime.now(_dt.UTC))
    seen: list[str] = field(default_factory=list)  # fingerprints at the start, of children, at the end
    tree_state: str = ""
    baseline_seen: list[str] = field(default_factory=list)
    baseline_state: str = ""

    @classmethod
    def start(cls, script: str, argv: Sequence[str], packages: Sequence[str], *, baseline: Path | None = None,
              root: Path = ROOT) -> Provenance:
        p = cls(script_name(script, Path(root).resolve()), list(argv), tuple(packages), Path(root),
                None if baseline is None else Path(baseline).resolve())
        p.seen.append(fingerprint(p.packages, p.root))
        p.tree_state = describe_tree(p.packages, p.root)
        if p.baseline is not None:
            p.baseline_seen.append(fingerprint(p.packages, p.baseline))
            p.baseline_state = describe_tree(p.packages, p.baseline)
        return p

    def observe(self, fp: str) -> None:
        """A fingerprint a child process computed of the code it imported."""
        if fp not in self.seen:
            self.seen.append(fp)

    def finish(self) -> None:
        self.observe(fingerprint(self.packages, self.root))
        if self.baseline is not None:
            fp = fingerprint(self.packages, self.baseline)
            if fp not in self.baseline_seen:
                self.baseline_seen.append(fp)

    @property
    def code(self) -> str:
        return self.seen[0]

    @property
    def changed(self) -> bool:
        return len(self.seen) > 1 or len(self.baseline_seen) > 1

    def line(self) -> str:
        """The line under a table's title."""
        pk = ", ".join(f"{p}/" for p in self.packages)
        text = (f"Run {self.started:%Y-%m-%d %H:%M} UTC: `{command_line(self.script, self.argv)}`. Code fingerprint "
                f"`{self.code}` (sha256 of {pk}; {self.tree_state})")
        if self.baseline is not None:
            text += (f"; baseline `{self.baseline}`: fingerprint `{self.baseline_seen[0]}` ({self.baseline_state})")
        text += "."
        if self.changed:
            text += (f" **WARNING: the code changed while this ran** (ours {' -> '.join(self.seen)}"
                     + (f", baseline {' -> '.join(self.baseline_seen)}" if self.baseline is not None else "")
                     + "): rows may have measured different code; rerun.")
        return text


def file_note(path: Path, generated: bool) -> str:
    """``written by this run`` or ``cached since 2026-12-21 14:22 UTC``: where a benchmark's input flight came from."""
    if generated:
        return "written by this run"
    mtime = _dt.datetime.fromtimestamp(path.stat().st_mtime, _dt.UTC)
    return f"cached, written {mtime:%Y-%m-%d %H:%M} UTC"


# -- the README block --------------------------------------------------------------------------------------------------


def markers(block: str) -> tuple[str, str]:
    return f"<!-- {block}:start -->", f"<!-- {block}:end -->"


def replace_block(doc: str, block: str, body: str) -> str:
    """``doc`` with what lies between ``block``'s markers replaced by ``body`` (the markers and everything outside
    them unchanged). Each marker must occur exactly once, the start before the end."""
    start, end = markers(block)
    for m in (start, end):
        if doc.count(m) != 1:
            raise ValueError(f"{m!r} occurs {doc.count(m)} times in the document (must be once)")
    i, j = doc.index(start) + len(start), doc.index(end)
    if j < i:
        raise ValueError(f"{end!r} comes before {start!r}")
    return f"{doc[:i]}\n{body.strip(chr(10))}\n{doc[j:]}"


def write_readme(path: Path, block: str, body: str) -> None:
    """Replace ``block`` in the file ``path`` (atomically: a temporary file beside it, then a rename)."""
    path = Path(path)
    new = replace_block(path.read_text(encoding="utf-8"), block, body)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(new)
        os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    print(f"rewrote the {block} block of {path}")


def add_readme_option(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--readme", type=Path, nargs="?", const=README, default=None, metavar="PATH",
                    help=f"also replace this script's block in the README (default {README.relative_to(ROOT)})")


# -- the frame of a benchmark script -----------------------------------------------------------------------------------


def parser(doc: str | None) -> argparse.ArgumentParser:
    """A script's parser: its description the first paragraph of the script's docstring ``doc``, shown as written."""
    return argparse.ArgumentParser(description=(doc or "").split("\n\n")[0],
                                   formatter_class=argparse.RawTextHelpFormatter)


def output_options(ap: argparse.ArgumentParser, markdown_help: str = "also write the table to this file") -> None:
    """``--markdown FILE`` and ``--readme [PATH]`` (:func:`add_readme_option`): where the table goes besides stdout
    (:func:`write_table`)."""
    ap.add_argument("--markdown", type=Path, help=markdown_help)
    add_readme_option(ap)


def write_table(text: str, args: argparse.Namespace, block: str) -> None:
    """The table ``text`` to stdout, to ``--markdown`` (its directory made) and into the README's ``block``
    (``--readme``)."""
    print(text)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text, encoding="utf-8")
    if args.readme is not None:
        write_readme(args.readme, block, text)


def median_time(fn: Callable[[], Any], repeat: int, cpu: list[float] | None = None) -> tuple[float, list[float], Any]:
    """Median wall time of ``repeat`` calls of ``fn``, all the times, and the last result; ``cpu``: a list refilled
    with each call's process CPU time (the machine may be shared). The previous result is released before each call,
    as in a program that runs one computation after another (its memory can be reused)."""
    times: list[float] = []
    out: Any = None
    if cpu is not None:
        cpu.clear()
    for _ in range(repeat):
        out = None
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t0)
        if cpu is not None:
            cpu.append(time.process_time() - c0)
    return statistics.median(times), times, out


def load_average() -> float:
    """The 1-minute load average (NaN where the system has none)."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def machine_line(load: float | None = None) -> str:
    """``Python 3.11.7, numpy 2.1.0, 2 CPUs, load average at the end 1.23``: the machine under a table's title
    (``load``: the load average, default :func:`load_average` now)."""
    import numpy as np

    if load is None:
        load = load_average()
    return (f"Python {platform.python_version()}, numpy {np.__version__}, {os.cpu_count()} CPUs, load average at the "
            f"end {load:.2f}")


def publish_table(args: argparse.Namespace, block: str, prov: Provenance, text: str) -> None:
    """A table script's output: into the README's ``block`` under its provenance line (``--readme``), else to
    ``--output``, else to stdout."""
    if args.readme:
        write_readme(args.readme, block, f"{prov.line()}\n\n{text}")
    elif args.output:
        args.output.write_text(text, encoding="utf-8")
    else:
        sys.stdout.write(text)
