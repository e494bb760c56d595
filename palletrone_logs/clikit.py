"""What every console script of the project shares: error handling, ``--debug``, and strict JSON.

A user sees one line naming the file and the problem, never a traceback, unless ``--debug`` is given.
Exit status: 0 success, 1 a check failed (e.g. a regression), 2 unusable input or bad usage, 130 interrupted.
Every ``--json`` output goes through :func:`jsonable` (the one place that makes values JSON-safe): NaN and ±inf are
``null``, numpy scalars and arrays Python numbers and lists, so the output is strict JSON (RFC 8259).
"""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from .errors import PalletroneError

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_INPUT = 2


def jsonable(obj: Any) -> Any:
    """``obj`` (dicts, lists, tuples, numbers, numpy scalars and arrays, strings, ``None``) as strict JSON values: NaN
    and ±inf become ``None``, numpy scalars Python ``bool`` / ``int`` / ``float``, arrays and tuples lists, dict keys
    strings; anything else is returned as it is (``json.dumps`` then says what it cannot write)."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, bool | np.bool_):  # before int: a bool is an int
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj) if np.isfinite(obj) else None
    return obj


def dumps(obj: Any) -> str:
    """What a ``--json`` option prints: :func:`jsonable` of ``obj``, indented by 2, strict (no NaN, no inf)."""
    return json.dumps(jsonable(obj), indent=2, allow_nan=False)


def add_log(parser: argparse.ArgumentParser, *, optional: bool = True, default: str = "the bundled sample flight",
            what: str = "flight log: a file or a rosbag2 directory") -> None:
    """The positional ``LOG`` of a command on one flight (``args.log``); ``optional``: without it, ``default``."""
    if optional:
        parser.add_argument("log", nargs="?", metavar="LOG", help=f"{what} (default: {default})")
    else:
        parser.add_argument("log", metavar="LOG", help=what)


def add_topics(parser: argparse.ArgumentParser) -> None:
    """``--topics FILE``: the TOML topic map a log is read with (``args.topics``, ``None``: by its format)."""
    parser.add_argument("--topics", metavar="FILE", help="TOML topic map (see README)")


def add_profile(parser: argparse.ArgumentParser, *, set_metavar: str = "KEY=VALUE",
                set_help: str = "override a parameter (repeatable)") -> None:
    """``--profile NAME|FILE`` (default ``paper``) and repeatable ``--set KEY=VALUE`` (``args.profile``,
    ``args.set``: a list or ``None``); the parameters they mean are ``replay.params.load_params(args.profile,
    args.set)`` (the replay layer's, which this one does not import)."""
    parser.add_argument("--profile", default="paper", help="parameter profile: a name or a TOML file (default: paper)")
    parser.add_argument("--set", action="append", metavar=set_metavar, help=set_help)


def subcommands_epilog(prog: str, commands: Mapping[str, str]) -> str:
    """A ``--help`` epilog listing sub-commands (name -> what it does), one line each, for a command whose
    sub-commands are dispatched before argparse sees them (use ``argparse.RawDescriptionHelpFormatter``)."""
    width = max(map(len, commands))
    lines = [f"  {name:<{width}}  {what}" for name, what in commands.items()]
    return "\n".join(["sub-commands:", *lines, "", f"'{prog} COMMAND --help' shows a sub-command's options."])


def add_debug(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--debug", action="store_true", help="show a traceback on errors")


def add_ignore_quality(parser: argparse.ArgumentParser) -> None:
    """``--ignore-quality``: analyse a log that fails a unit/frame quality check (refused by default,
    :func:`palletrone_logs.quality.gate`), its failed checks then warnings of the report."""
    parser.add_argument("--ignore-quality", action="store_true",
                        help="analyse the log even when it fails a unit/frame quality check (g units, FLU, deg/s, "
                             "xyzw quaternion, ENU pose, thrust in grams...); the failed checks become warnings")


def run(prog: str, parser: argparse.ArgumentParser, handler: Callable[[argparse.Namespace], int],
        argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, call ``handler(args)``, and turn our errors into one line on stderr and an exit status.

    The handler runs with one BLAS thread (``threadpoolctl``): the commands parallelise by themselves (the review's
    comparison beside its logging, batch's processes), and OpenBLAS's own threads, which spin while they wait for
    work, took ~7 % of a 10-minute review's CPU on a 2-core machine (issue 13) for products of (N, 6) arrays that
    one thread does as fast."""
    from threadpoolctl import threadpool_limits

    args = parser.parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            return handler(args)
    except PalletroneError as err:
        if debug:
            traceback.print_exc()
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return EXIT_OK
    except Exception as err:  # a bug of ours: still one line unless --debug
        if debug:
            traceback.print_exc()
        print(f"{prog}: internal error: {type(err).__name__}: {err} (run with --debug for a traceback)",
              file=sys.stderr)
        return EXIT_INPUT
