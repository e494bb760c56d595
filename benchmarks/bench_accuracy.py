"""Benchmark: the accuracy of the whole analysis on random flights (issue 16, section 3).

What is measured
----------------
Flights: ``--flights`` (default 200) random flights (``replay.randomflight``), seeds ``--seed`` (default 0),
``--seed`` + 1, …, each ``--duration`` s (default 30: the draw's U(20, 60) s replaced, every other draw as the seed
gives it; 200 flights take ~10 minutes on 2 cores), written as drawn (the project's or the generic ROS 2 layout;
MCAP, rosbag2 sqlite3 or ROS 1) into a temporary directory and loaded back. On each: ``ident.report.identify_flight``
and ``ident.compare.compare_flight`` (every default estimator) over one ``replay.flight.FlightAnalysis`` — what
``palletrone-ident`` and ``palletrone-ident compare`` run — then scored against the flight's truth (its
``FlightSpec`` and truth streams, read only here). The figures, their targets and the rule for a *warned* miss are in
``benchmarks/_accuracy.py`` (shared with ``tests/ident/test_accuracy.py``, which runs 20 of these flights with the
same thresholds). The DOB is compared with a textbook DOB written in ``_accuracy.py`` from the paper alone.

Output: a table per figure (p50 / p95 / max or counts, target met or not, the failing seeds and which of them have a
miss the product did not warn about), the breakdown per flight class (what the flight contains, how it was timed,
written), the human-force RMSE per estimator and class with the winners, and every failing flight — to stdout and
``--markdown``; the README's block (``--readme``) gets all but the failing flights.

Usage::

    .venv/bin/python benchmarks/bench_accuracy.py --flights 200 --seed 0 --markdown benchmarks/out/accuracy.md
    .venv/bin/python benchmarks/bench_accuracy.py --flights 20 --jobs 2          # quicker
    .venv/bin/python benchmarks/bench_accuracy.py --readme --markdown benchmarks/out/accuracy.md   # and the README
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

for _k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):  # one BLAS thread per worker process
    os.environ.setdefault(_k, "1")

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._accuracy import DURATION_S, markdown, run_flights, summarize  # noqa: E402
from benchmarks._common import Provenance, add_readme_option, write_readme  # noqa: E402

PACKAGES = ("palletrone_logs", "replay", "ident")  # what the benchmark exercises (the code fingerprint covers these)
README_BLOCK = "bench-accuracy"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--flights", type=int, default=200, help="how many random flights (200)")
    ap.add_argument("--seed", type=int, default=0, help="the first flight's seed; the others follow (0)")
    ap.add_argument("--duration", type=float, default=DURATION_S, help=f"s, every flight's length ({DURATION_S:g})")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    ap.add_argument("--json", type=Path, help="also write every flight's scores to this file")
    ap.add_argument("--markdown", type=Path, help="also write every table to this file")
    ap.add_argument("--quiet", action="store_true", help="no line per flight")
    add_readme_option(ap)
    args = ap.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    prov = Provenance.start(__file__, argv, PACKAGES)
    t = time.perf_counter()
    seeds = range(args.seed, args.seed + args.flights)
    scores = run_flights(seeds, args.duration, args.jobs, progress=not args.quiet)
    wall = time.perf_counter() - t
    prov.finish()
    title = (f"#### Accuracy benchmark: {args.flights} random flights (seeds {args.seed}-{args.seed + args.flights - 1}"
             f", {args.duration:g} s each), the paper profile")
    header = (f"{title}\n\n{prov.line()}\n\n{wall / 60:.1f} min wall on {os.cpu_count()} CPUs ({args.jobs} workers), "
              f"{platform.machine()}, Python {platform.python_version()}.")
    text = markdown(scores, header)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([s.to_json() for s in scores], indent=1), encoding="utf-8")
    if args.markdown:  # every table
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text, encoding="utf-8")
    if args.readme is not None:  # the figures and the classes
        write_readme(args.readme, README_BLOCK, markdown(scores, header, compact=True))
    s = summarize(scores)
    missed = [f for f, ok in s.ok.items() if not ok]
    print(f"{s.flights} flights in {wall:.0f} s; targets not met: {', '.join(missed) or 'none'}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
