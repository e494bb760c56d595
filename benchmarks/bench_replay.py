"""Benchmark: the closed-loop simulator (numba vs the Python reference) and the offline estimator (vectorized vs a
per-sample loop of the same blocks), on a 10-minute 1 kHz flight.

What is measured (all in one process, ``--repeat`` times each; the table shows medians)
----------------------------------------------------------------------------------------
(a) Simulator, ``replay.sim.simulate`` with the ``paper`` profile and a scenario's human wrench (``--scenario``,
    evaluated periodically over ``--minutes``) and sensor noise:

    * ``numba``: a ``--minutes`` run (600 000 samples for 10 minutes), split into ``prepare`` (controller
      discretization, inputs, sensor noise drawn up front: ``replay.sim.prepare``), the compiled loop writing into
      a fresh log buffer (what ``simulate`` does; the first touch of the ~330 MB buffers is in it), the same loop into
      an already-touched buffer (the loop's own speed), ``simulate(engine="numba")`` end to end, and the same call
      once in each of ``--fresh-processes`` new Python processes (after their imports and loading the compiled
      loop: what a command-line run pays, all its memory fresh);
    * ``python``: ``simulate(engine="python")`` on the first ``--python-seconds`` of the same inputs, scaled to the
      long run by its sample count (the reference is ~1 ms per sample, so the long run itself would take ~10 min).

    The numba loop is compiled (or loaded from numba's cache) before timing; that time is reported. The two engines
    are compared on the short run (max deviation relative to each signal's largest magnitude).

(b) Estimator, ``replay.estimate.estimate(log, params)`` on the ``--minutes`` flight, built with the numba simulator
    and ``replay.simlog.to_flight_log`` (in memory, no file), against a per-sample Python loop over the same blocks
    (``TranslationalDob.step``, ``RotationalDob.step``, ``phri_wrench``, ``AdmittanceBlock.step``) on the first
    ``--slice-seconds`` of the same inputs, scaled by sample count. ``estimate`` is timed whole (it also derives the
    applied wrench from ``wrench_cmd``, builds the table and compares with the on-board estimates); the loop is
    timed alone, its inputs prepared beforehand (so the ratio favours the loop). The loop's outputs are checked
    against ``estimate``'s table on the slice.

(c) Memory, each in a new process, its own peak resident size (``VmHWM``: :mod:`benchmarks.rss`) and wall time:
    ``palletrone-replay simulate SCENARIO --duration 60*MINUTES -o F.mcap`` (``--cli-runs`` times: simulate, the
    flight log, the MCAP writer) and ``simulate()`` alone (the runs of (a) in new processes). With
    ``--baseline-tree PATH`` (another checkout, e.g. ``git worktree add /tmp/old HEAD``) the same runs import that
    tree's code, alternately with ours (the first calls of (a) alternate with the baseline's), and the table gives
    ours / baseline.

Targets shown beside the numbers: numba >= 1 M steps/s; estimate <= 0.5 s and >= 100x the per-sample loop; the
command's peak RSS (median) <= ``--max-rss-mib`` (1536 MiB, issue 12's "1.5 GB" for 10 minutes). Exit status 1, with
a ``FAIL:`` line, when that bound is exceeded.

Usage::

    .venv/bin/python benchmarks/bench_replay.py --markdown benchmarks/out/replay.md
    .venv/bin/python benchmarks/bench_replay.py --memory-only --baseline-tree /tmp/old   # (c) only, beside old code
    .venv/bin/python benchmarks/bench_replay.py --minutes 1 --repeat 3      # quicker
    .venv/bin/python benchmarks/bench_replay.py --baseline-tree /tmp/old --readme   # rewrite the README's block
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks._common import Provenance, machine_line, median_time, output_options, parser, write_table  # noqa: E402
from replay.params import Params, load_profile  # noqa: E402
from replay.scenarios import SCENARIOS, get_scenario  # noqa: E402
from replay.sim import SimResult, SimSetup, prepare, simulate  # noqa: E402

FloatArray = NDArray[np.float64]
PACKAGES = ("palletrone_logs", "replay")  # what the benchmark exercises (the code fingerprint covers these)
README_BLOCK = "bench-replay"


def _inputs(params: Params, scenario: str, seconds: float) -> dict[str, Any]:
    """The scenario's human wrench (and external force), repeated with the scenario's period, for ``seconds``."""
    sc = get_scenario(scenario)
    n = round(seconds * params.loop.rate_hz)
    t: FloatArray = np.asarray((np.arange(n) * params.loop.dt) % sc.duration, dtype=np.float64)
    return {
        "human": sc.human(t),
        "cargo": sc.cargo,
        "cargo_events": sc.cargo_events,
        "external": None if sc.external is None else sc.external(t),
        "pulley": sc.pulley,
    }


def _max_rel(a: SimResult, b: SimResult) -> float:
    return max(
        float(np.max(np.abs(a.signals[k] - v)) / max(1.0, float(np.max(np.abs(v))))) for k, v in b.signals.items()
    )


# -- (a) simulator -----------------------------------------------------------------------------------------------------


def bench_simulator(params: Params, args: argparse.Namespace) -> tuple[list[dict[str, Any]], SimResult, dict[str, Any]]:
    from replay import fastsim

    t0 = time.perf_counter()
    fastsim.warm_up()
    compile_s = time.perf_counter() - t0

    seconds = 60.0 * args.minutes
    kw = _inputs(params, args.scenario, seconds)
    n = round(seconds * params.loop.rate_hz)

    t_prep, _, setup = median_time(lambda: prepare(params, seconds, seed=args.seed, **kw), args.repeat)
    assert isinstance(setup, SimSetup)
    loop: Any = fastsim._closed_loop
    touched = fastsim.log_buffers(n, setup.plant.pose_every)
    for buf in touched:
        buf.fill(0.0)

    def kernel(out: tuple[FloatArray, FloatArray] | None) -> None:
        buffers = fastsim.log_buffers(n, setup.plant.pose_every) if out is None else out
        loop(*fastsim.kernel_inputs(setup)[0], *buffers)

    t_fresh, _, _ = median_time(lambda: kernel(None), args.repeat)
    t_warm, _, _ = median_time(lambda: kernel(touched), args.repeat)
    t_sim, sim_times, result = median_time(
        lambda: simulate(params, seconds, seed=args.seed, engine="numba", **kw), args.repeat
    )
    first_times = []
    for _ in range(args.fresh_processes):  # alternately with the baseline's, when there is one
        first_times.append(_first_call_in_new_process(args))
        if args.baseline_tree is not None:
            _first_call_in_new_process(args, args.baseline_tree)

    n_py = round(args.python_seconds * params.loop.rate_hz)
    kw_py = {**kw, "human": kw["human"][:n_py], "external": None if kw["external"] is None else kw["external"][:n_py]}
    t_py, _, py = median_time(
        lambda: simulate(params, args.python_seconds, seed=args.seed, engine="python", **kw_py), args.repeat
    )
    nb_short = simulate(params, args.python_seconds, seed=args.seed, engine="numba", **kw_py)
    py_rate = n_py / t_py
    rows = [
        {"what": "numba: prepare (controller, inputs, noise)", "samples": n, "s": t_prep},
        {"what": "numba: compiled loop, fresh log buffer", "samples": n, "s": t_fresh},
        {"what": "numba: compiled loop, touched log buffer", "samples": n, "s": t_warm},
        {"what": "numba: simulate() end to end", "samples": n, "s": t_sim},
        *([{"what": f"numba: simulate() end to end, first call in a new process (median of {len(first_times)})",
            "samples": n, "s": statistics.median(first_times)}] if first_times else []),
        {"what": f"python: simulate() on {args.python_seconds:g} s", "samples": n_py, "s": t_py},
        {"what": f"python: scaled to {args.minutes:g} min", "samples": n, "s": n / py_rate, "scaled": True},
    ]
    for r in rows:
        r["steps_per_s"] = r["samples"] / r["s"]
        r["vs_python"] = r["steps_per_s"] / py_rate
    info = {
        "compile_s": compile_s,
        "max_rel_dev": _max_rel(nb_short, py),
        "sim_times": sim_times,
        "first_times": first_times,
        "log_mb": sum(b.nbytes for b in touched) / 1e6,
    }
    return rows, result, info


def _first_call_in_new_process(args: argparse.Namespace, tree: Path | None = None) -> float:
    """Seconds of one ``simulate()`` (the same run) in a new Python process, after its imports and loading the
    compiled loop: what a command-line run pays, the process's memory all fresh. ``tree``: the checkout whose code
    it imports (ours by default); the run (with the process's peak RSS) is kept in :data:`_RUNS`."""
    from benchmarks.rss import run_code

    code = (
        "import sys, time; sys.path.insert(0, sys.argv[1]); from benchmarks.bench_replay import _inputs; "
        "from replay import fastsim; from replay.params import load_profile; from replay.sim import simulate; "
        "fastsim.warm_up(); p = load_profile('paper'); s = 60.0 * float(sys.argv[2]); "
        "kw = _inputs(p, sys.argv[3], s); t0 = time.perf_counter(); "
        "simulate(p, s, seed=int(sys.argv[4]), engine='numba', **kw); print(time.perf_counter() - t0)"
    )
    root = Path(tree or ROOT).resolve()
    run = run_code(code, [str(root), str(args.minutes), args.scenario, str(args.seed)], tree=root)
    if run.returncode != 0:
        raise SystemExit(f"simulate() in a new process ({root}) failed: {run.stderr}")
    _RUNS.setdefault(("simulate()", str(root)), []).append(run)
    return float(run.stdout.strip().splitlines()[-1])


_RUNS: dict[tuple[str, str], list[Any]] = {}
MAX_RSS_MIB = 1536.0  # issue 12: simulate of 10 minutes <= 1.5 GB peak RSS


def bench_memory(args: argparse.Namespace) -> tuple[list[str], float]:
    """(c): ``palletrone-replay simulate`` to MCAP and ``simulate()`` alone in new processes, ours and (with
    ``--baseline-tree``) the baseline's alternately; the table's lines and our command's median peak in MiB."""
    import tempfile

    from benchmarks.rss import run_entry

    trees = [("ours", ROOT.resolve())] + ([("baseline", args.baseline_tree.resolve())] if args.baseline_tree else [])
    seconds = 60.0 * args.minutes
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        for i in range(args.cli_runs):
            for label, tree in trees:
                out = Path(tmp) / f"{label}{i}.mcap"
                run = run_entry("replay.cli:main", ["simulate", args.scenario, "--duration", f"{seconds:g}",
                                                    "--seed", str(args.seed), "-o", str(out)],
                                tree=tree, prog="palletrone-replay")  # fmt: skip
                if run.returncode != 0:
                    raise SystemExit(f"palletrone-replay simulate ({tree}) failed: {run.stderr}")
                run.stdout = f"{out.stat().st_size / 2**20:.0f} MiB"
                out.unlink()
                _RUNS.setdefault(("cli", str(tree)), []).append(run)
    if args.memory_only:  # otherwise they ran in (a), ours and the baseline's alternately
        for _ in range(args.fresh_processes):
            for _label, tree in trees:
                _first_call_in_new_process(args, tree)
    lines = [
        "",
        f"**(c) memory**, each run in a new process: peak RSS (VmHWM of the process) and wall time, medians (target: "
        f"the command <= {args.max_rss_mib:g} MiB)",
        "",
        "| run | code | peak RSS | every run | time | every run |",
        "|---|---|---:|---|---:|---|",
    ]
    ours = float("nan")
    medians: dict[tuple[str, str], tuple[float, float]] = {}
    what = {"cli": f"`palletrone-replay simulate {args.scenario} --duration {seconds:g} -o F.mcap`",
            "simulate()": "`simulate()` alone (imports, compiled loop loaded, the run; time: the call only)"}
    for kind in ("cli", "simulate()"):
        for label, tree in trees:
            runs = _RUNS.get((kind, str(tree)), [])
            if not runs:
                continue
            peak = statistics.median(r.peak_mib for r in runs)
            secs = [r.seconds for r in runs] if kind == "cli" else [float(r.stdout.strip().splitlines()[-1])
                                                                   for r in runs]
            mark = ""
            if kind == "cli" and label == "ours":
                ours, mark = peak, " ✓" if peak <= args.max_rss_mib else " ✗"
            medians[(kind, label)] = (peak, statistics.median(secs))
            size = f" ({runs[0].stdout})" if kind == "cli" else ""
            lines.append(f"| {what[kind]}{size} | {label} (`{tree}`) | {peak:.0f} MiB{mark} | "
                         f"{', '.join(f'{r.peak_mib:.0f}' for r in runs)} | {_fmt_s(statistics.median(secs))} | "
                         f"{', '.join(_fmt_s(x) for x in secs)} |")
    ratios = [f"{label}: peak RSS {medians[(kind, 'ours')][0] / medians[(kind, 'baseline')][0]:.2f}x, time "
              f"{medians[(kind, 'ours')][1] / medians[(kind, 'baseline')][1]:.2f}x"
              for kind, label in (("cli", "the command"), ("simulate()", "`simulate()` alone"))
              if (kind, "ours") in medians and (kind, "baseline") in medians]
    if ratios:
        lines += ["", f"Ours / baseline (ratios of the medians, runs alternating): {'; '.join(ratios)}."]
    return lines, ours


# -- (b) estimator -----------------------------------------------------------------------------------------------------


def _held_yaw(log: Any, t: NDArray[np.int64]) -> FloatArray:
    from palletrone_logs.frames import quat_to_yaw

    pose = log["pose"]
    yaw = quat_to_yaw(pose.columns("qw", "qx", "qy", "qz"))
    idx = np.clip(np.searchsorted(np.asarray(pose.t_ns), t, side="right") - 1, 0, len(yaw) - 1)
    out: FloatArray = yaw[idx]
    return out


def per_sample_loop(params: Params, f_imu: FloatArray, gyro: FloatArray, wrench_cmd: FloatArray, yaw: FloatArray,
                    origin: FloatArray) -> FloatArray:  # fmt: skip
    """The estimator's pipeline stepped one sample at a time — the applied wrench through inverse and forward
    allocation (one sample late, as on board), both DOBs, Eq. (8), the admittance — exactly what ``estimate`` does
    vectorized: (N, 14) = e_f (3), e_t (3), w_hat (4), reference (4)."""
    from replay.blocks.admittance import AdmittanceBlock
    from replay.blocks.allocation import Allocator
    from replay.blocks.dob import RotationalDob, TranslationalDob
    from replay.blocks.wrench import phri_wrench
    from replay.controller import nominal_applied_wrench

    tdob, rdob = TranslationalDob.from_params(params), RotationalDob.from_params(params)
    adm = AdmittanceBlock.from_params(params)
    alloc = Allocator.from_geometry(params.vehicle.rotors)
    arm = params.nominal.handle_arm
    s_t, s_r, s_a = tdob.initial_state(), rdob.initial_state(), adm.initial_state(origin)
    applied = nominal_applied_wrench(params)
    out = np.empty((f_imu.shape[0], 14))
    for k in range(f_imu.shape[0]):
        s_t, e_f = tdob.step(s_t, TranslationalDob.inputs(f_imu[k], applied[:3]))
        s_r, e_t = rdob.step(s_r, RotationalDob.inputs(gyro[k], applied[3:]))
        w_hat = phri_wrench(e_f, e_t, arm)
        s_a, ref = adm.step(s_a, np.concatenate([w_hat, yaw[k : k + 1]]))
        out[k, :3], out[k, 3:6], out[k, 6:10], out[k, 10:] = e_f, e_t, w_hat, ref[:4]
        res = alloc.inverse(wrench_cmd[k])
        applied = alloc.forward(res.thrust[0], res.tilt[0])  # what acts from the next sample on
    return out


def bench_estimator(params: Params, result: SimResult, args: argparse.Namespace) -> tuple[list[dict[str, Any]], dict]:  # type: ignore[type-arg]
    from replay.estimate import COLUMNS, estimate
    from replay.simlog import to_flight_log

    t0 = time.perf_counter()
    log = to_flight_log(result, params, name=args.scenario)
    build_s = time.perf_counter() - t0
    n = len(log["imu"])
    # the estimator part: DOBs, Eq. (8), admittance, the applied wrench through the allocation; no comparison
    t_est, est_times, est_only = median_time(lambda: estimate(log, params, compare=False), args.repeat)
    t_full, _, est = median_time(lambda: estimate(log, params), args.repeat)  # plus the deviation from on-board

    m = min(n, round(args.slice_seconds * params.loop.rate_hz))
    imu = log["imu"]
    t_ns = np.asarray(imu.t_ns)[:m]
    f_imu, gyro = imu.columns("accel_x", "accel_y", "accel_z")[:m], imu.columns("gyro_x", "gyro_y", "gyro_z")[:m]
    wrench_cmd = log["wrench_cmd"].columns("fx", "fy", "fz", "tx", "ty", "tz")[:m]
    yaw = _held_yaw(log, t_ns)
    origin = np.asarray(log["reference"].columns("x", "y", "z", "yaw")[0], dtype=float)
    t_loop, _, looped = median_time(lambda: per_sample_loop(params, f_imu, gyro, wrench_cmd, yaw, origin), args.repeat)
    table = est_only.table[list(COLUMNS[1:])].to_numpy()[:m]
    dev = float(np.max(np.abs(looped - table)) / max(1.0, float(np.max(np.abs(table)))))
    loop_scaled = t_loop * n / m
    rows = [
        {"what": "estimate(log, params, compare=False): the estimator part, vectorized", "samples": n, "s": t_est},
        {"what": "estimate(log, params): with the deviation from on-board", "samples": n, "s": t_full},
        {"what": f"per-sample .step loop on {args.slice_seconds:g} s", "samples": m, "s": t_loop},
        {"what": f"per-sample .step loop scaled to {args.minutes:g} min", "samples": n, "s": loop_scaled},
    ]
    rows[-1]["scaled"] = True
    for r in rows:
        r["samples_per_s"] = r["samples"] / r["s"]
        r["speedup"] = loop_scaled / r["s"] if r in rows[:2] else 1.0
    info = {"build_log_s": build_s, "loop_vs_table_max_rel": dev, "estimate_times": est_times,
            "max_rel_deviation_onboard": est.max_rel_deviation}  # fmt: skip
    return rows, info


# -- report ------------------------------------------------------------------------------------------------------------


def _fmt_s(x: float) -> str:
    return f"{x * 1e3:.1f} ms" if x < 1.0 else f"{x:.2f} s"


def title(args: argparse.Namespace, prov: Provenance) -> str:
    what = "memory only" if args.memory_only else f"medians of {args.repeat}"
    return "\n".join([
        f"#### Replay benchmark: {args.minutes:g} min at 1 kHz, scenario `{args.scenario}` (paper profile, seed "
        f"{args.seed}), {what}",
        "",
        prov.line(),
        "",
        f"{machine_line()}.",
        "",
    ])


def markdown(args: argparse.Namespace, sim: list[dict[str, Any]], sim_info: dict[str, Any],
             est: list[dict[str, Any]], est_info: dict[str, Any]) -> str:  # fmt: skip
    lines = [
        f"numba loop compiled or loaded from the cache in {sim_info['compile_s']:.2f} s before timing.",
        "",
        "**(a) closed-loop simulator** (target: numba >= 1 M steps/s)",
        "",
        "| run | samples | time | steps/s | vs python |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in sim:
        t = _fmt_s(r["s"]) + (" (scaled)" if r.get("scaled") else "")
        lines.append(f"| {r['what']} | {r['samples']:,} | {t} | {r['steps_per_s'] / 1e6:.3f} M | "
                     f"{r['vs_python']:,.0f}x |")  # fmt: skip
    first = ", ".join(f"{x:.2f}" for x in sim_info["sim_times"])
    fresh = ", ".join(f"{x:.2f}" for x in sim_info["first_times"])
    lines += [
        "",
        f"numba `simulate()` end to end, every repeat: {first} s (a first call touches fresh memory for its ~"
        f"{sim_info['log_mb']:.0f} MB log; later ones reuse the memory of the released result)"
        + (f"; the first call in each of {len(sim_info['first_times'])} new processes: {fresh} s." if fresh else "."),
        "",
        f"numba vs python on the {args.python_seconds:g} s run: max deviation {sim_info['max_rel_dev']:.1e} "
        "(relative to each signal's largest magnitude).",
        "",
        "**(b) estimator** (targets: estimate <= 0.5 s and >= 100x the per-sample loop)",
        "",
        "| run | samples | time | samples/s | speed-up |",
        "|---|---:|---:|---:|---:|",
    ]
    for r in est:
        t = _fmt_s(r["s"]) + (" (scaled)" if r.get("scaled") else "")
        sp = f"{r['speedup']:,.0f}x" if r in est[:2] else ""
        lines.append(f"| {r['what']} | {r['samples']:,} | {t} | {r['samples_per_s'] / 1e6:.3f} M | {sp} |")
    lines += [
        "",
        f"Flight log built from the simulation in {est_info['build_log_s']:.2f} s (not timed above). The loop "
        f"matches estimate's table on the slice to {est_info['loop_vs_table_max_rel']:.1e}; estimate's max relative "
        f"deviation from the on-board estimates: {est_info['max_rel_deviation_onboard']:.1e}.",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the long run (default 10)")
    ap.add_argument("--python-seconds", type=float, default=2.0, help="length of the Python reference run (2)")
    ap.add_argument("--slice-seconds", type=float, default=10.0, help="samples of the per-sample estimator loop (10)")
    ap.add_argument("--repeat", type=int, default=3, help="repeats of every measurement, median shown (3)")
    ap.add_argument("--scenario", default="exp3-cargo", choices=sorted(SCENARIOS), help="human wrench (exp3-cargo)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fresh-processes", type=int, default=5,
                    help="new processes timing a first simulate() call each (5; 0 skips)")  # fmt: skip
    output_options(ap)
    ap.add_argument("--baseline-tree", type=Path, metavar="PATH",
                    help="also measure (c) importing this checkout's code (e.g. a worktree of an older commit)")
    ap.add_argument("--cli-runs", type=int, default=1, help="runs of the simulate command per tree in (c) (1)")
    ap.add_argument("--memory-only", action="store_true", help="only (c), the memory runs")
    ap.add_argument("--max-rss-mib", type=float, default=MAX_RSS_MIB,
                    help=f"bound on the simulate command's peak RSS (default {MAX_RSS_MIB:g} MiB)")
    argv = sys.argv[1:] if argv is None else list(argv)
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.cli_runs < 1:
        ap.error("--repeat and --cli-runs must be >= 1")
    prov = Provenance.start(__file__, argv, PACKAGES, baseline=args.baseline_tree)
    params = load_profile("paper")
    text = ""
    if not args.memory_only:
        print(f"simulating {args.minutes:g} min ({args.repeat} repeats) ...", file=sys.stderr)
        sim, result, sim_info = bench_simulator(params, args)
        print("estimating ...", file=sys.stderr)
        est, est_info = bench_estimator(params, result, args)
        del result
        text = markdown(args, sim, sim_info, est, est_info)
    print("memory (new processes) ...", file=sys.stderr)
    mem_lines, peak = bench_memory(args)
    prov.finish()
    text = title(args, prov) + text + "\n".join(mem_lines) + "\n"
    write_table(text, args, README_BLOCK)
    if peak > args.max_rss_mib:
        print(f"FAIL: palletrone-replay simulate of {args.minutes:g} min peaked at {peak:.0f} MiB RSS (median of "
              f"{args.cli_runs}), over the bound of {args.max_rss_mib:g} MiB", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
