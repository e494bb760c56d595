"""``palletrone-ident batch``: the command line over :func:`ident.batch.workflow.run_batch` (usage in
:mod:`ident.batch`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from palletrone_logs import clikit

from . import journal
from .workflow import PROG, run_batch


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Identify every flight under PATHs into one table (one row "
                                                       "per flight and mass segment) with a trend plot beside it.")
    p.add_argument("paths", nargs="+", metavar="PATH", help="log files or directories (searched recursively)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.parquet", help="the table (Parquet)")
    p.add_argument("--review", metavar="OUT.rrd", help="also write the table as a Rerun recording: every figure "
                                                       "against the flight's start time, failed flights marked")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=int, metavar="N", help="local worker processes (default 1: this process; "
                                                             "0: one per CPU)")
    where.add_argument("--dask-scheduler", metavar="ADDRESS", help="run on an existing Dask cluster, e.g. "
                                                                   "tcp://10.0.0.5:8786")
    p.add_argument("--force", action="store_true", help="recompute flights already in the output")
    clikit.add_topics(p)
    clikit.add_profile(p)
    p.add_argument("--lock-wait", type=float, default=None, metavar="SECONDS",
                   help="when another batch is writing the same table, wait this long for it to finish (default "
                        f"{journal.LOCK_WAIT_S:g}; 0: refuse at once)")
    clikit.add_ignore_quality(p)
    clikit.add_debug(p)
    return p


def handle(args: argparse.Namespace) -> int:
    res = run_batch(args.paths, args.output, jobs=args.jobs, dask_scheduler=args.dask_scheduler, force=args.force,
                    topics=args.topics, profile=args.profile, overrides=args.set or [], lock_wait=args.lock_wait,
                    ignore_quality=args.ignore_quality, debug=args.debug, review=args.review)
    if res.status != clikit.EXIT_OK:
        return res.status  # interrupted: said on stderr, nothing written
    for err in res.errors:
        print(f"{PROG}: failed: {err}", file=sys.stderr)
    print(res.summary.line(res.output, res.trend, res.review))
    return clikit.EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
