"""What every console script of the project shares: error handling and ``--debug``.

A user sees one line naming the file and the problem, never a traceback, unless ``--debug`` is given.
Exit status: 0 success, 1 a check failed (e.g. a regression), 2 unusable input or bad usage, 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import traceback
from collections.abc import Callable, Sequence

from .errors import PalletroneError

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_INPUT = 2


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
    """Parse ``argv``, call ``handler(args)``, and turn our errors into one line on stderr and an exit status."""
    args = parser.parse_args(argv)
    debug = bool(getattr(args, "debug", False))
    try:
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
