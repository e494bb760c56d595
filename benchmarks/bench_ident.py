"""Benchmark: ``palletrone-ident`` on 10-minute 1 kHz flights (issue 4, section 4).

What is measured
----------------
Flights: ``--flights`` (default 8) simulated ``--minutes`` (default 10) at 1 kHz with the ``paper`` profile, the
``--scenario``'s human wrench repeated with its period (as in ``bench_replay.py``; ``ident-excitation`` by default:
vertical, roll and yaw excitation, cargo placed at 6 s), seeds 0, 1, ...; ``imu`` and ``wrench_cmd`` at 1 kHz, the
other streams at 200 Hz, compressed MCAP (what ``sample_logs/make_samples.py`` writes), ~145 MB each. They are written
once into ``--out-dir`` and reused.

(a) Identification of one flight, ``ident.cli.identify(log, params)`` (what ``palletrone-ident LOG`` computes after
    loading), in ``--repeat`` fresh Python processes, each: import the modules (timed), ``palletrone_logs.load`` the
    first flight (timed), then ``identify`` twice (the first call, which also imports what identification imports
    lazily and touches fresh memory, and a second call). The table shows the medians. Target: identify <= 3 s.
    ``--profile`` prints a cProfile of one identification instead.

(b) Batch, ``palletrone-ident batch DIR -o OUT --force --jobs N`` on the flights, as a user runs it (a fresh process:
    imports, hashing, loading, identification, the table and the trend plot), ``--jobs 1`` and ``--jobs 2``
    alternating, ``--repeat`` times each; wall times, medians, and the ratio of the medians (and of each pair).
    Target: jobs 2 >= 1.7x faster than jobs 1. The two tables are checked equal.

The machine may be shared: beside every run the table gives the CPU time other processes used during it (from
``/proc/stat`` minus this benchmark's own children) and the 1-minute load average at its end.

BLAS: numpy's OpenBLAS starts one thread per CPU; on a machine shared with other work its threads spin and compete
with the process's own thread (on this 2-CPU machine under load, ``identify`` took 2.3 CPU-s with them and 1.0 with
one). ``batch --jobs N`` starts its workers with one BLAS thread each; ``--blas-threads 1`` sets it for every measured
process, for a like-for-like comparison.

Usage::

    .venv/bin/python benchmarks/bench_ident.py --markdown benchmarks/out/ident.md
    .venv/bin/python benchmarks/bench_ident.py --profile            # where identify spends its time
    .venv/bin/python benchmarks/bench_ident.py --flights 4 --minutes 2 --repeat 1   # quicker
    .venv/bin/python benchmarks/bench_ident.py --readme       # rewrite the README's bench-ident block
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from benchmarks._common import Provenance, file_note, output_options, parser, write_table  # noqa: E402

PY = sys.executable
PACKAGES = ("palletrone_logs", "replay", "ident")  # what the benchmark exercises (the code fingerprint covers these)
README_BLOCK = "bench-ident"
GENERATED: set[Path] = set()  # the flights this run wrote (the others were cached in --out-dir)

CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from palletrone_logs import load
from replay.params import load_profile
from ident.cli import identify
t1 = time.perf_counter()
log = load(sys.argv[1])
t2 = time.perf_counter()
params = load_profile("paper")
times, cpu = [], []
for _ in range(2):
    t, c = time.perf_counter(), time.process_time()
    rep = identify(log, params)
    times.append(time.perf_counter() - t)
    cpu.append(time.process_time() - c)
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1, "identify_first_s": times[0],
                  "identify_second_s": times[1], "identify_first_cpu_s": cpu[0], "identify_second_cpu_s": cpu[1],
                  "samples": len(log["imu"]),
                  "segments": [[s["t_start_s"], s["mass_kg"]] for s in rep["mass_segments"]]}))
"""


def make_flights(args: argparse.Namespace) -> list[Path]:
    """The benchmark's flights in ``--out-dir`` (simulated and written once)."""
    from bench_replay import _inputs

    from palletrone_logs.writers import write
    from replay.params import load_profile
    from replay.sim import simulate
    from replay.simlog import to_flight_log

    params = load_profile("paper")
    d = args.out_dir
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for seed in range(args.flights):
        p = d / f"{args.scenario}-{args.minutes:g}min-seed{seed}.mcap"
        if not p.exists():
            print(f"simulating {p.name} ...", file=sys.stderr)
            seconds = 60.0 * args.minutes
            result = simulate(params, seconds, seed=seed, engine="numba", **_inputs(params, args.scenario, seconds))
            log = to_flight_log(result, params, name=args.scenario, aux_rate_hz=200)
            del result
            write(log, p, compress=True)
            GENERATED.add(p)
        paths.append(p)
    return paths


def _busy_s() -> float:
    """CPU seconds all processes of the machine have used (``/proc/stat``), NaN where there is none."""
    try:
        f = Path("/proc/stat").read_text().split("\n")[0].split()[1:]
    except OSError:
        return float("nan")
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(x) for x in f[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def _group_cpu_s(pgid: int) -> dict[int, float]:
    """CPU seconds (user + system) of every live process in group ``pgid``."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        f = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "
        if int(f[2]) == pgid:  # pgrp
            out[int(d.name)] = (int(f[11]) + int(f[12])) / tick  # utime + stime (its own, not its children's)
    return out


def timed_run(cmd: list[str]) -> dict[str, Any]:
    """Run ``cmd`` in a process group of its own; wall time, the group's CPU time (sampled every 0.1 s, so the
    worker processes count too), other processes' CPU time meanwhile, the load average at the end."""
    b0 = _busy_s()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    seen: dict[int, float] = {}
    while proc.poll() is None:
        for pid, cpu in _group_cpu_s(proc.pid).items():
            seen[pid] = max(seen.get(pid, 0.0), cpu)
        time.sleep(0.1)
    wall = time.perf_counter() - t0
    stdout, stderr = proc.communicate()
    ours = sum(seen.values())  # the main process and its workers as last seen (the last 0.1 s may be missing)
    if proc.returncode != 0:
        raise SystemExit(f"failed ({proc.returncode}): {' '.join(cmd)}\n{stderr[-2000:]}")
    return {"wall_s": wall, "cpu_s": ours, "others_cpu_s": max(0.0, _busy_s() - b0 - ours),
            "load1": os.getloadavg()[0], "stdout": stdout}


def bench_identify(flight: Path, repeat: int) -> list[dict[str, Any]]:
    runs = []
    for _ in range(repeat):
        r = timed_run([PY, "-c", CHILD, str(flight)])
        runs.append({**json.loads(r["stdout"]), **{k: r[k] for k in ("others_cpu_s", "load1", "wall_s")}})
    return runs


def bench_batch(flights: list[Path], repeat: int, tmp: Path) -> list[dict[str, Any]]:
    import pandas as pd

    d = tmp / "flights"  # exactly these flights (the cache directory may hold others)
    d.mkdir()
    for f in flights:
        (d / f.name).symlink_to(f)
    rows = []
    for i in range(repeat):
        for jobs in (1, 2):
            out = tmp / f"jobs{jobs}.parquet"
            r = timed_run([PY, "-m", "ident.cli", "batch", str(d), "-o", str(out), "--force", "--jobs", str(jobs)])
            rows.append({"repeat": i, "jobs": jobs, **r})
    one, two = pd.read_parquet(tmp / "jobs1.parquet"), pd.read_parquet(tmp / "jobs2.parquet")
    pd.testing.assert_frame_equal(one, two)
    if len(set(one["file"])) != len(flights) or one["error"].notna().any():
        raise SystemExit(f"the batch table is not one good result per flight:\n{one[['file', 'error']]}")
    return rows


def markdown(args: argparse.Namespace, flights: list[Path], ident: list[dict[str, Any]],
             batch: list[dict[str, Any]], prov: Provenance) -> str:
    def med(rows: list[dict[str, Any]], key: str) -> float:
        return statistics.median(r[key] for r in rows)

    mb = flights[0].stat().st_size / 1e6
    new = sum(f in GENERATED for f in flights)
    written = ("all written by this run" if new == len(flights) else
               f"{new} written by this run, the others cached" if new else
               f"cached in `{args.out_dir}`, the first {file_note(flights[0], False).removeprefix('cached, ')}")
    lines = [
        f"#### Identification benchmark: {args.minutes:g} min at 1 kHz, scenario `{args.scenario}` (paper profile), "
        f"medians of {args.repeat}",
        "",
        prov.line(),
        "",
        f"Python {platform.python_version()}, {os.cpu_count()} CPUs. Flights: {60 * args.minutes * 1000:,.0f} IMU "
        f"samples each, compressed MCAP of {mb:.0f} MB ({args.flights} flights, seeds 0-{args.flights - 1}, "
        f"{written}). "
        f"BLAS threads: {os.environ.get('OPENBLAS_NUM_THREADS', 'default (one per CPU)')} in the measured processes"
        " (`batch --jobs 2` gives its workers one each).",
    ]
    if ident:
        lines += [
            "",
            f"**(a) one flight (seed 0), "
            f"{'in each of ' + str(len(ident)) + ' fresh processes' if len(ident) > 1 else 'in a fresh process'}** "
            "(target: identify <= 3 s)",
            "",
            "| step | median wall | all runs | others' CPU during the process | load avg at its end |",
            "|---|---:|---|---:|---:|",
        ]
        for key, what in (("import_s", "import palletrone_logs, replay, ident"), ("load_s", "`load(flight)`"),
                          ("identify_first_s", "`identify(log, params)`, first call"),
                          ("identify_second_s", "`identify(log, params)`, second call")):
            allr = ", ".join(f"{r[key]:.2f}" for r in ident)
            others = ", ".join(f"{r['others_cpu_s']:.0f}" for r in ident)
            loads = ", ".join(f"{r['load1']:.1f}" for r in ident)
            lines.append(f"| {what} | {med(ident, key):.2f} s | {allr} | {others} CPU-s | {loads} |")
        c1, c2 = med(ident, "identify_first_cpu_s"), med(ident, "identify_second_cpu_s")
        lines += ["", f"CPU time of `identify` (the process's own): first call {c1:.2f} s, second {c2:.2f} s "
                      "(medians)."]
    if batch:
        j1 = [r for r in batch if r["jobs"] == 1]
        j2 = [r for r in batch if r["jobs"] == 2]
        pairs = ", ".join(f"{a['wall_s'] / b['wall_s']:.2f}" for a, b in zip(j1, j2, strict=True))
        lines += [
            "",
            f"**(b) `palletrone-ident batch` of {args.flights} flights, `--force`** (target: `--jobs 2` >= 1.7x "
            "faster than `--jobs 1`); runs alternate jobs 1, jobs 2",
            "",
            "| jobs | median wall | all runs | CPU (ours) | cores we got (CPU / wall) | others' CPU during the runs | "
            "load avg at the end |",
            "|---:|---:|---|---:|---|---|---|",
        ]
        for jobs, rows in ((1, j1), (2, j2)):
            walls = ", ".join(f"{r['wall_s']:.1f}" for r in rows)
            others = ", ".join(f"{r['others_cpu_s']:.0f}" for r in rows)
            loads = ", ".join(f"{r['load1']:.1f}" for r in rows)
            cores = ", ".join(f"{r['cpu_s'] / r['wall_s']:.2f}" for r in rows)
            lines.append(f"| {jobs} | {med(rows, 'wall_s'):.1f} s | {walls} | {med(rows, 'cpu_s'):.1f} CPU-s | "
                         f"{cores} | {others} CPU-s | {loads} |")
        lines += [
            "",
            f"Speed-up jobs 2 / jobs 1: **{med(j1, 'wall_s') / med(j2, 'wall_s'):.2f}x** (ratio of the medians); per "
            f"pair: {pairs}. Both tables equal.",
        ]
    lines.append("")
    return "\n".join(lines)


def profile(flight: Path) -> None:
    import cProfile
    import pstats

    from ident.cli import identify
    from palletrone_logs import load
    from replay.params import load_profile

    log, params = load(flight), load_profile("paper")
    identify(log, params)
    pr = cProfile.Profile()
    pr.enable()
    identify(log, params)
    pr.disable()
    pstats.Stats(pr).sort_stats("cumulative").print_stats(30)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of each flight (default 10)")
    ap.add_argument("--flights", type=int, default=8, help="flights in the batch (default 8)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats of every measurement, median shown (3)")
    ap.add_argument("--scenario", default="ident-excitation", help="human wrench (ident-excitation)")
    ap.add_argument("--out-dir", type=Path, default=HERE / "out" / "ident_flights", help="where the flights are kept")
    output_options(ap)
    ap.add_argument("--profile", action="store_true", help="print a cProfile of identify on the first flight")
    ap.add_argument("--only", choices=["identify", "batch"], help="run only (a) or only (b)")
    ap.add_argument("--blas-threads", type=int, help="set OPENBLAS_NUM_THREADS / OMP_NUM_THREADS for every measured "
                                                     "process (default: as the environment has them)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.flights < 1:
        ap.error("--repeat and --flights must be >= 1")
    prov = Provenance.start(__file__, argv, PACKAGES)
    flights = make_flights(args)
    if args.blas_threads:
        for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ[k] = str(args.blas_threads)
    if args.profile:
        profile(flights[0])
        return 0
    ident: list[dict[str, Any]] = []
    if args.only != "batch":
        print("identifying one flight ...", file=sys.stderr)
        ident = bench_identify(flights[0], args.repeat)
    batch: list[dict[str, Any]] = []
    if args.only != "identify":
        print(f"batch of {len(flights)} flights, jobs 1 and 2, {args.repeat} times ...", file=sys.stderr)
        with tempfile.TemporaryDirectory() as tmp:
            batch = bench_batch(flights, args.repeat, Path(tmp))
    prov.finish()
    text = markdown(args, flights, ident, batch, prov)
    write_table(text, args, README_BLOCK)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
