"""Long mutation-fuzzing run over every log reader (the short one is ``tests/fuzz/test_fuzz_readers.py``).

What is run
-----------
The seed files of :func:`tests.fuzz.harness.seeds.build_seeds` (ROS 2 MCAP plain/zstd/lz4/without index, ROS 1 MCAP,
JSON MCAP, rosbag2 sqlite3, ROS 1 bags plain/bz2/lz4, the long CSV and Parquet tables, three real lab bags, and four
decompression bombs of ``--bomb-mib`` MiB), and ``--cases`` seeded mutations of them (truncation, bit/byte flips,
zeroed runs, absurd length/offset/count fields found by format-aware walkers, chunk size claims, splices, wrong
suffixes, tiny and garbage files, bad CSV cells). Each case runs in its own forked child with ``RLIMIT_AS`` = its
size + ``--as-headroom-mib`` and a ``--timeout``; it loads the file and builds the quality report, the
``info``/``validate`` output and a 20 Hz ``to_frame``. Case ``i`` is a pure function of ``(--seed, i)``: a failure is
reproduced with ``--only I``.

Figures: cases, loaded, refused with one of our errors, crashes (anything else), hangs (killed at the bound), memory
(peak-RSS growth over ``--mem-bound-mib``, or a ``MemoryError`` anywhere), max and median time per case (the child's
own time), max peak-RSS growth per case (``VmHWM`` at the end minus ``VmRSS`` at the start of the child).

Usage::

    .venv/bin/python benchmarks/fuzz_readers.py --cases 10000 --markdown benchmarks/out/fuzz_readers.md
    .venv/bin/python benchmarks/fuzz_readers.py --seed 1 --only 4711          # reproduce one case, traceback shown
    .venv/bin/python benchmarks/fuzz_readers.py --cases 10000 --readme        # rewrite the README's bench-fuzz block
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, output_options, write_readme  # noqa: E402
from tests.fuzz import harness as h  # noqa: E402

PACKAGES = ("palletrone_logs",)  # the readers (the code fingerprint covers these)
README_BLOCK = "bench-fuzz"


def readme_block(args: argparse.Namespace, prov: Provenance, n_seeds: int, table: str,
                 per_seed: dict[str, dict[str, float]]) -> str:
    """The README's block: title, provenance, the figures, and which seed files the largest memory growth came from."""
    by_growth = sorted(per_seed.items(), key=lambda kv: -kv[1]["max_rss_growth_mib"])
    top, rest = by_growth[:3], max((v["max_rss_growth_mib"] for _n, v in by_growth[3:]), default=0.0)
    growth = ("Largest peak-RSS growth per case, by seed file: "
              + ", ".join(f"{n} {v['max_rss_growth_mib']:.0f} MiB" for n, v in top)
              + f"; every other seed file at most {rest:.0f} MiB.")
    return "\n".join([
        f"#### Reader fuzzing: {args.cases} cases, seed {args.seed}, {args.workers} workers",
        "",
        prov.line(),
        "",
        f"{n_seeds} seed files, bombs of {args.bomb_mib} MiB; a case counts as a hang after {args.timeout:g} s and as "
        f"over the memory bound above {args.mem_bound_mib} MiB of peak-RSS growth.",
        "",
        table,
        "",
        growth,
        "",
    ])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds per case before it counts as a hang")
    ap.add_argument("--mem-bound-mib", type=int, default=512, help="peak-RSS growth per case that counts as a failure")
    ap.add_argument("--as-headroom-mib", type=int, default=2048, help="address space a child may add (RLIMIT_AS)")
    ap.add_argument("--bomb-mib", type=int, default=128, help="real uncompressed size of the bomb seeds")
    ap.add_argument("--out-dir", type=Path, default=ROOT / "benchmarks" / "out" / "fuzz")
    output_options(ap, "write the figures table here")
    ap.add_argument("--json", type=Path, help="write figures, error classes and failures here")
    ap.add_argument("--only", type=int, help="run case ONLY in this process and show its outcome")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    prov = Provenance.start(__file__, argv, PACKAGES)

    t0 = time.perf_counter()
    seeds = h.build_seeds(args.out_dir / "seeds", bomb_mib=args.bomb_mib)
    pool = {n: p.read_bytes() for n, p in seeds.items()}
    print(f"{len(seeds)} seeds in {time.perf_counter() - t0:.1f} s: "
          + ", ".join(f"{n} ({len(b) // 1024} KiB)" for n, b in sorted(pool.items())))
    if args.only is not None:
        import traceback

        case = h.case_at(pool, args.only, args.seed)
        path = args.out_dir / f"only{case.suffix}"
        path.write_bytes(case.data)
        print(f"case {case.index}: {case.seed} {case.mutator} ({case.detail}) -> {path}")
        try:
            print("ok:", h.exercise(path))
        except Exception as err:
            traceback.print_exception(err)
        return 0
    h.warm_up(seeds.values())

    def progress(done: int, o: h.Outcome) -> None:
        if o.status in ("crash", "hang", "memory"):
            print(f"  FAIL #{o.index} {o.seed} {o.mutator} ({o.detail}): {o.status} {o.error} {o.message[:160]}",
                  flush=True)
        if done % 500 == 0:
            print(f"  {done}/{args.cases} cases, {time.perf_counter() - t_run:.0f} s", flush=True)

    t_run = time.perf_counter()
    rep = h.run(h.cases(pool, args.cases, args.seed), args.out_dir / "work", workers=args.workers,
                timeout_s=args.timeout, mem_bound=args.mem_bound_mib * h.MIB,
                as_headroom=args.as_headroom_mib * h.MIB, progress=progress)
    table = h.markdown(rep)
    print(table)
    print("our errors:", dict(rep.error_classes().most_common()))
    print("outcomes per mutator:")
    per: dict[str, Counter[str]] = {}
    for o in rep.outcomes:
        per.setdefault(o.mutator, Counter())[o.status] += 1
    for m, c in sorted(per.items()):
        print(f"  {m:<14} {dict(c)}")
    per_seed = {n: {"cases": sum(o.seed == n for o in rep.outcomes),
                    "max_s": round(max((o.seconds for o in rep.outcomes if o.seed == n), default=0.0), 3),
                    "max_rss_growth_mib": round(max((o.rss_growth for o in rep.outcomes if o.seed == n),
                                                    default=0) / h.MIB, 1)} for n in sorted(pool)}
    print("per seed file:")
    for n, v in per_seed.items():
        print(f"  {n:<18} {v}")
    slow = sorted(rep.outcomes, key=lambda o: -o.seconds)[:5]
    print("slowest:", [(o.index, o.seed, o.mutator, round(o.seconds, 2)) for o in slow])
    big = sorted(rep.outcomes, key=lambda o: -o.rss_growth)[:5]
    print("largest peak-RSS growth:", [(o.index, o.seed, o.mutator, o.rss_growth // h.MIB) for o in big])
    if rep.failures:
        print(rep.describe_failures(50))
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(f"Seed {args.seed}, {len(seeds)} seed files, bombs of {args.bomb_mib} MiB.\n\n"
                                 f"{table}\n")
    prov.finish()
    if args.readme is not None:
        write_readme(args.readme, README_BLOCK, readme_block(args, prov, len(seeds), table, per_seed))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"figures": rep.figures(), "errors": dict(rep.error_classes()),
                                         "per_mutator": {m: dict(c) for m, c in per.items()},
                                         "per_seed": per_seed,
                                         "failures": [o.__dict__ for o in rep.failures]}, indent=2))
    return 1 if rep.failures else 0


if __name__ == "__main__":
    sys.exit(main())
