"""Benchmark: logging a 10-minute 1 kHz flight to Rerun, columnar against per-row, and ``palletrone-review`` end to end.

What is measured (``--repeat`` times each; the tables show medians)
--------------------------------------------------------------------
The flight: scenario ``exp3-cargo`` (paper profile, seed 0) simulated closed loop for ``--minutes`` (the scenario's
human wrench repeated with its period), every stream at the 1 kHz control rate (``replay.simlog.to_flight_log``
without ``aux_rate_hz``: ``imu``, ``actuators``, ``wrench_cmd``, ``wrench_cmd_raw``, ``onboard_estimate``,
``reference``, ``human_wrench_truth`` at 1 kHz; ``pose``/``velocity`` at the camera's 200 Hz, ``mass_truth`` 100 Hz,
``battery`` 10 Hz). It is written once as MCAP with ``palletrone_logs.writers.write`` and cached in ``--out-dir``.

(a) Logging to ``.rrd``, in this process, on the log loaded from that file:

    * ``columnar``: every canonical stream's channel groups with ``rr.send_columns`` (what ``palletrone-review``
      does for ``signals/…``: ``dashboards.record.log_stream``) to a ``FileSink``, timed until the file is flushed
      and closed; also the whole review (signals, estimators, identification, 3D scene) on precomputed analysis;
    * ``per-row``: the same entities, one ``rr.log(path, rr.Scalars(row))`` per sample with ``set_time`` on both
      timelines, on the first ``--slice-seconds`` of every stream, scaled to the full flight by sample count (the full
      flight per row would take minutes). The columnar logging of that same slice is timed beside it.

(b) ``palletrone-review FILE -o OUT.rrd --no-progress`` end to end in a fresh process (imports, load, quality
    report, DOB replay, the estimator comparison when ``ident.compare`` provides it, identification, logging), and
    the same with ``--no-compare`` (the DOB replay only).

(c) Memory: the peak resident size (``VmHWM``, the process's own: :mod:`benchmarks.rss`) of each run of (b) with the
    comparison, and, with ``--baseline-tree PATH`` (another checkout, e.g. ``git worktree add /tmp/old HEAD``), of
    the same command importing that tree's code, run alternately with ours (same flight, same machine).

Targets: (a) columnar <= 5 s and per-row (scaled) / columnar >= 50x; (b) <= 15 s (issue 13; a ``FAIL:`` line when
exceeded); (c) the review's peak RSS (median of the runs) <= ``--max-rss-mib`` (1024 MiB, issue 12's "1 GB" for the
10-minute flight). Exit status 1, with a ``FAIL:`` line, when (c) is exceeded.

Usage::

    .venv/bin/python benchmarks/bench_review.py --markdown benchmarks/out/review.md
    .venv/bin/python benchmarks/bench_review.py --baseline-tree /tmp/old      # memory and time beside older code
    .venv/bin/python benchmarks/bench_review.py --minutes 1 --repeat 3      # quicker
    .venv/bin/python benchmarks/bench_review.py --baseline-tree /tmp/old --readme   # rewrite the README's block
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import rerun as rr  # noqa: E402

from benchmarks._common import LAYERS, Provenance, add_readme_option, file_note, write_table  # noqa: E402
from palletrone_logs import FlightLog, load  # noqa: E402
from palletrone_logs.schema import STREAMS  # noqa: E402
from replay.params import Params, load_profile  # noqa: E402

PACKAGES = LAYERS  # the review exercises the whole product (the code fingerprint covers it)
README_BLOCK = "bench-review"


def make_flight(params: Params, minutes: float, seed: int) -> FlightLog:
    from replay.scenarios import get_scenario
    from replay.sim import simulate
    from replay.simlog import to_flight_log

    sc = get_scenario("exp3-cargo")
    seconds = 60.0 * minutes
    n = round(seconds * params.loop.rate_hz)
    t = (np.arange(n) * params.loop.dt) % sc.duration
    res = simulate(params, seconds, human=sc.human(t), cargo=sc.cargo, cargo_events=sc.cargo_events, seed=seed,
                   engine="numba")
    return to_flight_log(res, params, name=f"exp3-cargo-{minutes:g}min")


def ensure_flight(out_dir: Path, params: Params, minutes: float, seed: int) -> tuple[Path, bool]:
    """The flight's MCAP in ``out_dir`` and whether this call wrote it (else it was cached there)."""
    from palletrone_logs.writers import write

    path = out_dir / f"review_flight_{minutes:g}min_seed{seed}.mcap"
    if path.exists():
        return path, False
    print(f"writing {path} …", file=sys.stderr)
    write(make_flight(params, minutes, seed), path)
    return path, True


def _median(fn: Callable[[], Any], repeat: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def _slice(log: FlightLog, seconds: float) -> FlightLog:
    from palletrone_logs.model import Stream

    t0 = log.t_start_ns or 0
    out = []
    for s in log.values():
        keep = np.asarray(s.t_ns) < t0 + round(seconds * 1e9)
        out.append(Stream(s.name, np.asarray(s.t_ns)[keep], np.asarray(s.data)[keep], s.channels, s.provenance))
    return FlightLog(out, log.metadata)


def columnar(log: FlightLog, params: Params, out: Path) -> int:
    """Every stream to ``out`` with send_columns (dashboards.record.log_stream); returns the scalar count."""
    from dashboards.record import Clock, Paths, log_stream

    rec = rr.RecordingStream("bench-review")
    rec.set_sinks(rr.FileSink(str(out)))
    clock, paths = Clock(log.t_start_ns or 0), Paths("")
    for s in log.values():
        log_stream(rec, clock, paths, s, params)
    rec.flush()
    rec.disconnect()
    return sum(s.data.size for s in log.values())


def per_row(log: FlightLog, out: Path) -> int:
    """The same channel groups, one rr.log per sample (both timelines set per row)."""
    from dashboards.record import GROUP_NAMES

    rec = rr.RecordingStream("bench-review-rows")
    rec.set_sinks(rr.FileSink(str(out)))
    t0 = log.t_start_ns or 0
    rows = 0
    for s in log.values():
        groups = [(g, n) for g, n in zip(STREAMS[s.name].groups, GROUP_NAMES[s.name], strict=True)
                  if g[0] in s.channels]
        cols = [(f"/signals/{s.name}/{n}", s.columns(*g)) for g, n in groups]
        for i, t in enumerate(np.asarray(s.t_ns).tolist()):
            rec.set_time("flight_time", duration=np.timedelta64(t - t0, "ns"))
            rec.set_time("log_time", timestamp=np.datetime64(t, "ns"))
            for path, v in cols:
                rec.log(path, rr.Scalars(v[i]))
            rows += 1
    rec.flush()
    rec.disconnect()
    return rows


def review_logging(log: FlightLog, params: Params, out: Path) -> None:
    """The whole review's logging (signals, estimators, identification, scene) on precomputed analysis."""
    from dashboards.review import write_review

    write_review(_DATA[0], out)


_DATA: list[Any] = []


def end_to_end(path: Path, out: Path, *extra: str, tree: Path | None = None) -> float:
    """Seconds of ``palletrone-review`` on ``path`` in a new process importing ``tree``'s code (ours by default);
    the run (time, peak RSS) is kept in :data:`_RUNS` under the tree and the arguments."""
    from benchmarks.rss import run_entry

    run = run_entry("dashboards.cli:main", [str(path), "-o", str(out), "--no-progress", *extra],
                    tree=tree or ROOT, prog="palletrone-review")
    if run.returncode != 0:
        raise SystemExit(f"palletrone-review ({tree or ROOT}) failed: {run.stderr}")
    if not extra and tree is None:  # the run with the comparison
        _LAST_SUMMARY[:] = [run.stdout]
    _RUNS.setdefault((str(tree or ROOT), extra), []).append(run)
    return run.seconds


_LAST_SUMMARY: list[str] = []
_RUNS: dict[tuple[str, tuple[str, ...]], list[Any]] = {}


def _mark(ok: bool) -> str:
    return "✓" if ok else "✗"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--slice-seconds", type=float, default=2.0)
    ap.add_argument("--out-dir", type=Path, default=ROOT / "benchmarks" / "out")
    ap.add_argument("--markdown", type=Path)
    add_readme_option(ap)
    ap.add_argument("--baseline-tree", type=Path, metavar="PATH",
                    help="also run (b) with the comparison importing this checkout's code, for memory and time")
    ap.add_argument("--max-rss-mib", type=float, default=MAX_RSS_MIB,
                    help=f"bound on the review's peak RSS (default {MAX_RSS_MIB:g} MiB)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    prov = Provenance.start(__file__, argv, PACKAGES, baseline=args.baseline_tree)
    params = load_profile("paper")
    path, generated = ensure_flight(args.out_dir, params, args.minutes, args.seed)
    log = load(path)
    n_samples = sum(len(s) for s in log.values())
    n_scalars = sum(s.data.size for s in log.values())
    head = _slice(log, args.slice_seconds)
    head_samples = sum(len(s) for s in head.values())
    from dashboards.review import review_log

    t0 = time.perf_counter()
    _DATA.append(review_log(log, params))
    analysis_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="bench-review-", dir=args.out_dir) as tmp:
        d = Path(tmp)
        # warm-up (lazy imports inside rerun / pandas) on the slice, not timed
        columnar(head, params, d / "warm.rrd")
        t_col, col_times = _median(lambda: columnar(log, params, d / "col.rrd"), args.repeat)
        size = (d / "col.rrd").stat().st_size / 2**20
        t_review, review_times = _median(lambda: review_logging(log, params, d / "review.rrd"), args.repeat)
        t_col_head, _ = _median(lambda: columnar(head, params, d / "col_head.rrd"), args.repeat)
        t_row_head, row_times = _median(lambda: per_row(head, d / "rows_head.rrd"), args.repeat)
        t_row_scaled = t_row_head * n_samples / head_samples
        e2e_times = []
        for _ in range(args.repeat):  # ours and the baseline's alternately: the same machine conditions
            e2e_times.append(end_to_end(path, d / "e2e.rrd"))
            if args.baseline_tree is not None:
                end_to_end(path, d / "e2e_base.rrd", tree=args.baseline_tree)
        t_e2e = statistics.median(e2e_times)
        t_e2e_dob, e2e_dob_times = _median(lambda: end_to_end(path, d / "e2e_dob.rrd", "--no-compare"), args.repeat)
    ratio = t_row_scaled / t_col
    load_avg = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    mem_lines, peak = memory_table(args, path)
    prov.finish()
    lines = [
        f"#### Review benchmark: {args.minutes:g} min flight (exp3-cargo, seed {args.seed}, every stream at 1 kHz), "
        f"medians of {args.repeat}",
        "",
        prov.line(),
        "",
        f"Python {platform.python_version()}, rerun-sdk {rr.__version__}, {os.cpu_count()} CPUs, load average at the "
        f"end {load_avg:.2f}. Flight: {path.name}, {n_samples:,} samples, {n_scalars:,} scalars "
        f"({path.stat().st_size / 2**20:.0f} MiB MCAP, {file_note(path, generated)}).",
        "",
        "| run | samples | time | samples/s | target |",
        "|---|---:|---:|---:|---|",
        f"| (a) every stream, `send_columns` to .rrd ({size:.0f} MiB) | {n_samples:,} | {t_col:.2f} s | "
        f"{n_samples / t_col / 1e6:.2f} M | <= 5 s {_mark(t_col <= 5.0)} |",
        f"| (a) whole review logging (signals, estimators, ident, 3D) | | {t_review:.2f} s | | |",
        f"| (a) per-row `rr.log` on the first {args.slice_seconds:g} s | {head_samples:,} | {t_row_head:.2f} s | "
        f"{head_samples / t_row_head / 1e6:.3f} M | |",
        f"| (a) per-row scaled to the flight | {n_samples:,} | {t_row_scaled:.1f} s (scaled) | | |",
        f"| (a) `send_columns` on the same {args.slice_seconds:g} s | {head_samples:,} | {t_col_head:.3f} s | | |",
        f"| (a) per-row (scaled) / columnar | | **{ratio:.0f}x** | | >= 50x {_mark(ratio >= 50)} |",
        f"| (b) `palletrone-review` end to end | {n_samples:,} | {t_e2e:.1f} s | | <= {MAX_E2E_S:g} s "
        f"{_mark(t_e2e <= MAX_E2E_S)} |",
        f"| (b) the same with `--no-compare` (DOB only) | {n_samples:,} | {t_e2e_dob:.1f} s | | |",
        "",
        f"Every repeat: columnar {', '.join(f'{x:.2f}' for x in col_times)} s; review logging "
        f"{', '.join(f'{x:.2f}' for x in review_times)} s; per-row slice {', '.join(f'{x:.2f}' for x in row_times)} s;"
        f" end to end {', '.join(f'{x:.1f}' for x in e2e_times)} s, with --no-compare "
        f"{', '.join(f'{x:.1f}' for x in e2e_dob_times)} s. The review's analysis (quality report, DOB "
        f"replay, comparison, identification) took {analysis_s:.1f} s in this process (not in (a)).",
    ]
    comparison = [ln for ln in (_LAST_SUMMARY[0] if _LAST_SUMMARY else "").splitlines() if ln.startswith("estimators")]
    if comparison:
        lines.append(f"End to end ran with: {comparison[0]}")
    lines += mem_lines
    text = "\n".join(lines) + "\n"
    write_table(text, args, README_BLOCK)
    if t_e2e > MAX_E2E_S:
        print(f"FAIL: palletrone-review on the {args.minutes:g}-minute flight took {t_e2e:.1f} s end to end (median "
              f"of {args.repeat}), over the target of {MAX_E2E_S:g} s", file=sys.stderr)
    if peak > args.max_rss_mib:
        print(f"FAIL: palletrone-review on the {args.minutes:g}-minute flight peaked at {peak:.0f} MiB RSS (median "
              f"of {args.repeat}), over the bound of {args.max_rss_mib:g} MiB", file=sys.stderr)
        return 1
    return 0


MAX_RSS_MIB = 1024.0  # issue 12: the 10-minute review <= 1 GB peak RSS
MAX_E2E_S = 15.0  # issue 13: the 10-minute review end to end <= 15 s


def memory_table(args: argparse.Namespace, path: Path) -> tuple[list[str], float]:
    """(c): peak RSS and time of the end-to-end runs with the comparison, ours and the baseline's; and our median
    peak in MiB."""
    rows = [("ours", ROOT)] + ([("baseline", args.baseline_tree)] if args.baseline_tree is not None else [])
    out = ["", f"**(c) memory** of `palletrone-review` end to end (with the comparison), peak RSS (VmHWM of the "
               f"process), median of {args.repeat} (target: <= {args.max_rss_mib:g} MiB)", "",
           "| code | peak RSS | every run | time | every run |", "|---|---:|---|---:|---|"]
    ours = float("nan")
    medians: dict[str, tuple[float, float]] = {}
    for label, tree in rows:
        runs = _RUNS.get((str(tree), ()), [])
        if not runs:
            continue
        peak = statistics.median(r.peak_mib for r in runs)
        medians[label] = (peak, statistics.median(r.seconds for r in runs))
        ours = peak if label == "ours" else ours
        mark = f" {_mark(peak <= args.max_rss_mib)}" if label == "ours" else ""
        out.append(f"| {label} (`{tree}`) | {peak:.0f} MiB{mark} | {', '.join(f'{r.peak_mib:.0f}' for r in runs)} | "
                   f"{statistics.median(r.seconds for r in runs):.1f} s | "
                   f"{', '.join(f'{r.seconds:.1f}' for r in runs)} |")
    if "ours" in medians and "baseline" in medians:
        (p0, t0), (p1, t1) = medians["ours"], medians["baseline"]
        out += ["", f"Ours / baseline (ratios of the medians, runs alternating): peak RSS {p0 / p1:.2f}x, time "
                    f"{t0 / t1:.2f}x."]
    return out, ours


if __name__ == "__main__":
    sys.exit(main())
