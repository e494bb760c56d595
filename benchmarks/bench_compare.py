"""Benchmark: ``palletrone-ident compare`` with the four estimators (dob, kf, ukf, momentum) on a 10-minute 1 kHz
flight, beside the filterpy (and plain-Python) per-step references.

What is measured (one process, ``--repeat`` times each; medians shown)
----------------------------------------------------------------------
* The flight: ``replay.sim.simulate(engine="numba")`` of ``--scenario``'s human wrench repeated over ``--minutes``
  (as ``bench_replay.py`` builds it), turned into a log by ``replay.simlog.to_flight_log`` (in memory; not timed).
* ``compare_flight(log, params, ("dob", "kf", "ukf", "momentum"))`` end to end (inputs, the four estimators, every
  metric, the disturbance search; the numba loops compiled or loaded from the cache before the first run — that time
  is shown apart), and each estimator's own time from its report entry.
* The references, on short windows of the same flight, scaled to the long run by sample count (stated as such): the
  KF with ``filterpy.kalman.KalmanFilter`` stepped per sample (6 axes), the UKF with
  ``filterpy.kalman.UnscentedKalmanFilter`` (same model functions, same sigma points), the momentum observer
  stepped in Python. Their outputs are compared with the fast paths on the same windows (KF after the filterpy
  covariance has converged, UKF relative to each state's largest magnitude).

Target: compare with all four estimators <= 30 s on the 10-minute flight.

Usage::

    .venv/bin/python benchmarks/bench_compare.py --markdown benchmarks/out/compare.md
    .venv/bin/python benchmarks/bench_compare.py --minutes 1 --repeat 1      # quicker
    .venv/bin/python benchmarks/bench_compare.py --readme      # rewrite the README's bench-compare block
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, machine_line, median_time, output_options, parser, write_table  # noqa: E402
from ident.compare import compare_flight  # noqa: E402
from ident.estimators import FlightInputs, momentum, ukf, warm_up  # noqa: E402
from ident.estimators import kf as kfm  # noqa: E402
from palletrone_logs import FlightLog  # noqa: E402
from replay.params import Params, load_profile  # noqa: E402
from replay.scenarios import SCENARIOS, get_scenario  # noqa: E402
from replay.sim import simulate  # noqa: E402
from replay.simlog import to_flight_log  # noqa: E402

FOUR = ("dob", "kf", "ukf", "momentum")
PACKAGES = ("palletrone_logs", "replay", "ident")  # what the benchmark exercises (the code fingerprint covers these)
README_BLOCK = "bench-compare"


def flight(params: Params, scenario: str, minutes: float, seed: int) -> FlightLog:
    """The scenario's human wrench (and external force) repeated with its period for ``minutes``, simulated."""
    sc = get_scenario(scenario)
    seconds = 60.0 * minutes
    n = round(seconds * params.loop.rate_hz)
    t = (np.arange(n) * params.loop.dt) % sc.duration
    res = simulate(params, seconds, human=sc.human(t), cargo=sc.cargo, cargo_events=sc.cargo_events,
                   external=None if sc.external is None else sc.external(t), pulley=sc.pulley, seed=seed,
                   engine="numba")
    return to_flight_log(res, params, name=scenario, aux_rate_hz=200.0)


CPU_TIMES: list[float] = []  # process CPU time of each timed call (the machine may be shared)


def _median(fn: Any, repeat: int) -> tuple[float, list[float], Any]:
    return median_time(fn, repeat, CPU_TIMES)


def references(log: FlightLog, params: Params, args: argparse.Namespace) -> list[dict[str, Any]]:
    """Fast path vs reference on short windows of the flight: per-step times and the deviations."""
    inp = FlightInputs(log, params)
    n = inp.n
    rows = []
    # KF: the fast path on the whole flight, filterpy on a window (the six axes of kf-res-dob)
    t_fast, _, fast = _median(lambda: kfm.kf_estimate(inp, "residual", "dob", "fast"), args.repeat)
    k = round(args.kf_seconds / inp.dt)
    win = FlightInputs(log_window(log, inp.t_ns[k - 1]), params)
    t_ref, _, ref = _median(lambda: kfm.kf_estimate(win, "residual", "dob", "filterpy"), args.repeat)
    settle = round(3.0 / inp.dt)
    dev = float(np.max(np.abs(fast.wrench[settle:k] - ref.wrench[settle:])))
    rows.append({"what": "KF (6 axes)", "fast_us": 1e6 * t_fast / n, "ref_us": 1e6 * t_ref / k, "ref_samples": k,
                 "ref": "filterpy KalmanFilter", "dev": f"{dev:.1e} N max after 3 s"})
    # UKF: the compiled loop on the whole flight, filterpy on a window
    su = ukf.setup(inp)
    t_fast, _, X = _median(lambda: ukf.run_numba(su), args.repeat)
    k = round(args.ukf_seconds / inp.dt)
    t_ref, _, Xr = _median(lambda: ukf.run_filterpy(su.window(k)), 1)
    scale = np.maximum(np.abs(Xr).max(axis=0), 1e-3)
    dev = float(np.max(np.abs(X[:k] - Xr) / scale))
    rows.append({"what": "UKF (18 states)", "fast_us": 1e6 * t_fast / n, "ref_us": 1e6 * t_ref / k, "ref_samples": k,
                 "ref": "filterpy UnscentedKalmanFilter", "dev": f"{dev:.1e} relative max"})
    # momentum observer: the compiled loop vs the same recursion in Python
    t_fast, _, mf = _median(lambda: momentum.momentum_estimate(inp, "numba"), args.repeat)
    k = round(args.python_seconds / inp.dt)
    win = FlightInputs(log_window(log, inp.t_ns[k - 1]), params)
    t_ref, _, mr = _median(lambda: momentum.momentum_estimate(win, "python"), 1)
    dev = float(np.max(np.abs(mf.wrench[:k] - mr.wrench)))
    rows.append({"what": "momentum observer", "fast_us": 1e6 * t_fast / n, "ref_us": 1e6 * t_ref / k,
                 "ref_samples": k, "ref": "Python loop", "dev": f"{dev:.1e} N max"})
    for r in rows:
        r["ref_scaled_s"] = r["ref_us"] * n * 1e-6
        r["speedup"] = r["ref_us"] / r["fast_us"]
    return rows


def log_window(log: FlightLog, t_end_ns: int) -> FlightLog:
    """The log cut at ``t_end_ns`` (every stream)."""
    from palletrone_logs import Stream

    out = []
    for s in log.values():
        keep = np.asarray(s.t_ns) <= t_end_ns
        out.append(Stream(s.name, np.asarray(s.t_ns)[keep], s.data[keep], s.channels, s.provenance))
    return FlightLog(out, log.metadata)


def markdown(args: argparse.Namespace, n: int, compile_s: float, times: list[float], cpu: list[float],
             rep: dict[str, Any], refs: list[dict[str, Any]], prov: Provenance) -> str:
    med = statistics.median(times)
    lines = [
        f"#### Compare benchmark: {args.minutes:g} min at 1 kHz ({n:,} IMU samples), scenario `{args.scenario}` "
        f"(paper profile, seed {args.seed}), medians of {args.repeat}",
        "",
        prov.line(),
        "",
        f"{machine_line()}. numba loops compiled or loaded from the cache in {compile_s:.2f} s before timing.",
        "",
        f"**`compare_flight` with dob, kf, ukf, momentum: {med:.2f} s** (target <= 30 s; every run: "
        + ", ".join(f"{x:.2f}" for x in times) + " s; process CPU time, median "
        f"{statistics.median(cpu):.2f} s)",
        "",
        "| estimator | own time (the last run) | µs/sample |",
        "|---|---:|---:|",
    ]
    for name in FOUR:
        e = rep["estimators"][name]
        lines.append(f"| {name} | {e['seconds']:.2f} s | {e['us_per_sample']:.2f} |")
    lines += [
        "",
        f"**fast paths vs the references** (fast path: the whole flight, median of {args.repeat}; reference: the "
        "first window of the flight, median of "
        f"{args.repeat} for the KF and 1 for the UKF and the observer, scaled to the whole flight by sample count)",
        "",
        "| estimator | fast µs/sample | reference | reference µs/sample (window) | reference scaled to the flight "
        "| speed-up | fast vs reference |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    for r in refs:
        lines.append(f"| {r['what']} | {r['fast_us']:.2f} | {r['ref']} | {r['ref_us']:.1f} ({r['ref_samples']:,} "
                     f"samples) | {r['ref_scaled_s']:,.0f} s (scaled) | {r['speedup']:,.0f}x | {r['dev']} |")
    lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the flight (default 10)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats, median shown (3)")
    ap.add_argument("--kf-seconds", type=float, default=5.0, help="filterpy KF window (5 s)")
    ap.add_argument("--ukf-seconds", type=float, default=0.5, help="filterpy UKF window (0.5 s)")
    ap.add_argument("--python-seconds", type=float, default=5.0, help="Python momentum-observer window (5 s)")
    ap.add_argument("--scenario", default="exp3-cargo", choices=sorted(SCENARIOS))
    ap.add_argument("--seed", type=int, default=0)
    output_options(ap)
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    prov = Provenance.start(__file__, argv, PACKAGES)
    params = load_profile("paper")
    print(f"simulating {args.minutes:g} min ...", file=sys.stderr)
    log = flight(params, args.scenario, args.minutes, args.seed)
    t0 = time.perf_counter()
    warm_up()
    compile_s = time.perf_counter() - t0
    print("comparing ...", file=sys.stderr)
    _, times, res = _median(lambda: compare_flight(log, params, FOUR), args.repeat)
    cpu = list(CPU_TIMES)
    print("references ...", file=sys.stderr)
    refs = references(log, params, args)
    prov.finish()
    text = markdown(args, len(log["imu"]), compile_s, times, cpu, res.report, refs, prov)
    write_table(text, args, README_BLOCK)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
