"""``palletrone-ident regress``: the command line over :func:`ident.regress.workflow.run_regress` (usage in
:mod:`ident.regress`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from palletrone_logs import clikit

from .baseline import FlightOutcome
from .figures import PROG
from .workflow import DEFAULT_BASELINES, run_regress


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Replay, identify and compare flights against baselines.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="flight logs, or directories of them")
    p.add_argument("--baselines", default=str(DEFAULT_BASELINES), metavar="DIR",
                   help="where the baselines are, one <file name>.json per flight (default: ./baselines)")
    p.add_argument("--update", action="store_true", help="rewrite the baselines from this run and show the diff")
    p.add_argument("--junit", metavar="OUT.xml", help="also write a JUnit XML report (one test case per flight)")
    clikit.add_topics(p)
    clikit.add_profile(p)
    clikit.add_debug(p)
    return p


def _show(o: FlightOutcome) -> None:
    print(o.text(), flush=True)
    if o.status in ("error", "no-baseline"):
        print(f"{PROG}: error: {o.error}", file=sys.stderr)


def handle(args: argparse.Namespace) -> int:
    res = run_regress(args.paths, args.baselines, update=args.update, junit=args.junit, topics=args.topics,
                      profile=args.profile, overrides=args.set or [], on_outcome=_show)
    print(res.line(args.junit))
    return res.status


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
