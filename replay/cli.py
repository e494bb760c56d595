"""``palletrone-replay``: simulate the paper's experiments, replay the estimators over a flight, re-simulate a flight
with other parameters, and analyse stability.

Commands (``--help`` lists them)::

    palletrone-replay simulate SCENARIO -o FILE [--format mcap|db3|bag] [--seed N] [--duration S] [--set K=V ...]
    palletrone-replay simulate random --seed N -o FILE [--format mcap|db3|bag] [--layout project|generic]
    palletrone-replay estimate LOG [--topics F] [--set K=V ...] [-o OUT.parquet | --json]
    palletrone-replay whatif LOG --set K=V ... [-o OUT] [--json]
    palletrone-replay analyze [--set K=V ...] [--json] [--plots DIR]

Every command takes ``--profile NAME|FILE`` (default ``paper``) and ``--set key=value`` overrides. ``estimate`` and
``whatif`` report physical figures, so a log failing a unit/frame quality check is refused (one line naming the file
and the check, exit 2) unless ``--ignore-quality`` (then the failed checks are warnings).

The regression on recorded flights needs the identification, so it is ``palletrone-ident regress`` (``ident``);
``palletrone-replay regress`` only says so (one line, exit 2): this layer never imports a higher one.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from palletrone_logs import clikit, load
from palletrone_logs.errors import OutputError
from palletrone_logs.outputs import check_output
from palletrone_logs.samples import default_flight
from replay.params import ParameterError, Params, apply_overrides, load_params, load_profile

PROG = "palletrone-replay"
MAX_DURATION_S = 3600.0
"""Longest ``simulate --duration``: an hour at the control rate (3.6 million steps at 1 kHz), beyond any flight."""


def _params(args: argparse.Namespace, extra: Sequence[str] = ()) -> Params:
    return load_params(args.profile, [*extra, *(args.set or [])])


def number(low: float, *, low_open: bool = False, high: float = math.inf, unit: str = "") -> Callable[[str], float]:
    """argparse ``type`` of a numeric option: a finite float >= ``low`` (> ``low`` when ``low_open``) and <= ``high``.
    A nan, inf or out-of-range value is a usage error naming the option (argparse adds "argument --NAME:")."""
    what = (f"a finite number{f' of {unit}' if unit else ''} {'>' if low_open else '>='} {low:g}"
            + (f" and <= {high:g}" if math.isfinite(high) else ""))

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not math.isfinite(value) or not (value > low if low_open else value >= low) or value > high:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}")
        return value

    return parse


def count(text: str) -> int:
    """argparse ``type`` of an integer option >= 0 (a noise seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def _gate(log: Any, params: Params, args: argparse.Namespace) -> list[str]:
    """The quality gate of the replays (:func:`palletrone_logs.quality.gate`): a log failing a unit/frame check is
    refused (exit 2, one line naming the file and the check) unless ``--ignore-quality``: then its warnings."""
    from palletrone_logs.quality import gate

    return gate(log, nominal_mass_kg=params.nominal.mass, ignore=args.ignore_quality)


def _common(p: argparse.ArgumentParser) -> None:
    clikit.add_profile(p)
    clikit.add_debug(p)


def build_parser() -> argparse.ArgumentParser:
    from replay.scenarios import SCENARIOS

    parser = argparse.ArgumentParser(prog=PROG, description=__doc__.split("\n\n")[0] if __doc__ else None,
                                     epilog=f"'regress' moved to {MOVED['regress']} (it needs the identification).")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")

    p = sub.add_parser("simulate", help="simulate a scenario (or a random flight) into a log")
    p.add_argument("scenario", choices=[*SCENARIOS, "random"],
                   help="a scenario, or 'random': a flight drawn from documented ranges by --seed "
                        "(replay.randomflight)")
    p.add_argument("-o", "--output", required=True, help="output log (.mcap, .db3 or .bag)")
    p.add_argument("--format", choices=["mcap", "db3", "bag"],
                   help="output format (default: by the suffix; for 'random' without one, the draw's)")
    p.add_argument("--layout", choices=["project", "generic"],
                   help="'random' only: the project's topics (NED/FRD) or generic ROS 2 ones (ENU/FLU, with a topic "
                        "map beside the log); default: the draw's")
    p.add_argument("--seed", type=count, default=0, help="sensor-noise seed; for 'random' the flight's (default 0)")
    p.add_argument("--duration", type=number(0.0, low_open=True, high=MAX_DURATION_S, unit="seconds"),
                   help=f"seconds, at most {MAX_DURATION_S:g} (default: the scenario's own)")
    p.add_argument("--compress", action="store_true", help="compressed chunks (MCAP zstd, ROS 1 lz4)")
    p.add_argument("--log-rate", type=number(0.0, low_open=True, unit="Hz"), metavar="HZ",
                   help="keep imu and wrench_cmd at the control rate and log the other streams at HZ (smaller files)")
    _common(p)

    p = sub.add_parser("estimate", help="replay DOB, Eq. 8 wrench and admittance over a log")
    clikit.add_log(p)
    clikit.add_topics(p)
    out = p.add_mutually_exclusive_group()
    out.add_argument("-o", "--output", help="write the estimates as OUT.parquet (or .csv)")
    out.add_argument("--json", action="store_true", help="summary and deviation as JSON")
    clikit.add_ignore_quality(p)
    _common(p)

    p = sub.add_parser("whatif", help="re-simulate a flight with changed parameters")
    clikit.add_log(p, optional=False)
    clikit.add_topics(p)
    p.add_argument("-o", "--output", help="the re-simulated flight: .mcap/.db3/.bag (a log) or .parquet/.csv "
                                          "(trajectories side by side)")
    p.add_argument("--json", action="store_true", help="the comparison as JSON")
    p.add_argument("--seed", type=count, default=0, help="sensor-noise seed (default 0)")
    clikit.add_ignore_quality(p)
    _common(p)

    p = sub.add_parser("analyze", help="Eq. 10-14, Fig. 5: stability and payload limits")
    p.add_argument("--json", action="store_true")
    p.add_argument("--plots", metavar="DIR", help="write the Fig. 5 PNG plots into DIR")
    _common(p)
    return parser


# ---------------------------------------------------------------------------------------------------------------------


def cmd_simulate(args: argparse.Namespace) -> int:
    from palletrone_logs.writers import write
    from replay.scenarios import get_scenario
    from replay.simlog import run_scenario, to_flight_log

    if args.scenario == "random":
        return cmd_simulate_random(args)
    if args.layout is not None:
        raise ParameterError("--layout is an option of 'simulate random' (a scenario is written in the project's "
                             "topics)")
    out = Path(args.output)
    fmt = args.format or out.suffix.lower().lstrip(".")
    if fmt not in ("mcap", "db3", "bag"):
        raise OutputError(out, f"simulate writes .mcap, .db3 or .bag (got {out.suffix or 'no suffix'!r}); "
                               f"or give --format")
    if out.suffix.lower().lstrip(".") != fmt:
        out = out.with_name(out.name + f".{fmt}")
    check_output(out, inputs=[args.profile])  # before the simulation: never a directory, never an input
    sc = get_scenario(args.scenario)
    params = _params(args, sc.overrides)
    rate = params.loop.rate_hz
    if args.duration is not None and round(args.duration * rate) < 1:  # > 0 and finite: checked by argparse
        raise ParameterError(f"--duration {args.duration:g} s is shorter than one control step ({1 / rate:g} s at "
                             f"loop.rate_hz = {rate:g} Hz)")
    if args.log_rate is not None and not 0 < args.log_rate <= rate:
        raise ParameterError(f"--log-rate must be in (0, {rate:g}] Hz (loop.rate_hz), got {args.log_rate:g}")
    result = run_scenario(sc, params, seed=args.seed, duration=args.duration)
    steps = result.t.shape[0]
    notes = (f"scenario {sc.name}: {sc.description}", f"seed {args.seed}", *(f"{k}: {v}" for k, v in sc.notes.items()),
             *(f"--set {s}" for s in args.set or []))
    log = to_flight_log(result, params, name=sc.name, notes=notes, aux_rate_hz=args.log_rate)
    del result  # the log holds what is written: the simulation's ~0.45 GB (10 minutes) is released before writing
    write(log, out, compress=args.compress, inputs=[args.profile])
    print(f"wrote {out}: {sc.name}, {steps} control steps ({steps / params.loop.rate_hz:.1f}"
          f" s at {params.loop.rate_hz:g} Hz), {log.message_count} samples in {len(log)} streams")
    return clikit.EXIT_OK


def cmd_simulate_random(args: argparse.Namespace) -> int:
    """``simulate random``: draw the flight of ``--seed``, print every draw, simulate it and write it."""
    from replay.randomflight import describe, write_random

    if args.log_rate is not None:
        raise ParameterError("--log-rate: a random flight draws its log rates (see replay.randomflight)")
    files = write_random(args.seed, args.output, duration=args.duration, base=load_profile(args.profile),
                         layout=args.layout, fmt=args.format, overrides=args.set or [], compress=args.compress,
                         inputs=[args.profile])
    spec = files.spec
    print(f"wrote {files.log}: random flight {spec.seed}, {spec.duration_s:.2f} s at {spec.timing.loop_rate_hz:g} "
          f"Hz, {files.messages} samples")
    if files.topics is not None:
        print(f"wrote {files.topics}: its topic map (load the flight with --topics {files.topics})")
    print(describe(spec))
    return clikit.EXIT_OK


def cmd_estimate(args: argparse.Namespace) -> int:
    from replay.estimate import estimate, summary

    path = Path(args.log) if args.log else default_flight()
    inputs = [path, args.topics, args.profile]
    if args.output:
        if Path(args.output).suffix.lower() not in (".parquet", ".csv"):
            raise OutputError(Path(args.output), "estimate writes .parquet or .csv")
        check_output(args.output, inputs=inputs)
    log = load(path, args.topics)
    params = _params(args)
    quality = _gate(log, params, args)
    res = estimate(log, params)
    res.warnings[:0] = quality
    if args.output:
        from palletrone_logs.tabular import write_parquet
        from palletrone_logs.writers import atomic_path

        target = Path(args.output)
        with atomic_path(target, inputs=inputs) as tmp:
            if target.suffix.lower() == ".parquet":
                write_parquet(res.table, tmp)
            else:
                res.table.to_csv(tmp, index=False)
        print(f"wrote {target}: {len(res.table)} rows ({', '.join(res.table.columns)})",
              file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(clikit.dumps(summary(res)))
    elif not args.output:
        print(format_estimate(path, res))
    return clikit.EXIT_OK


def format_estimate(path: Path, res: Any) -> str:
    tab = res.table
    lines = [f"{path}: {len(tab)} samples, applied wrench from {res.wrench_source}"]
    lines.append(f"  {'channel':<10}{'mean':>10}{'std':>10}{'min':>10}{'max':>10}")
    for c in tab.columns[1:]:
        col = tab[c]
        lines.append(f"  {c:<10}{col.mean():>10.3f}{col.std():>10.3f}{col.min():>10.3f}{col.max():>10.3f}")
    if res.deviation:
        lines.append("  deviation from the on-board values (max |replay - on-board|; relative to max |on-board|):")
        for c, d in res.deviation.items():
            lines.append(f"    {c:<10} max_abs {d['max_abs']:.3g}  max_rel {d['max_rel']:.3g}")
    else:
        lines.append("  the log has no on-board estimates to compare with")
    for w in res.warnings:
        lines.append(f"  warning: {w}")
    return "\n".join(lines)


def cmd_whatif(args: argparse.Namespace) -> int:
    from replay.whatif import check_output_suffix, whatif

    if not args.set:
        raise OutputError(Path(args.log), "whatif needs at least one --set KEY=VALUE to change")
    inputs = [args.log, args.topics, args.profile]
    if args.output:  # before the re-simulation
        check_output_suffix(Path(args.output))
        check_output(args.output, inputs=inputs)
    log = load(Path(args.log), args.topics)
    base = load_profile(args.profile)
    quality = _gate(log, base, args)
    res = whatif(log, base, apply_overrides(base, args.set), seed=args.seed)
    if quality:
        res.report["warnings"] = [*quality, *res.report.get("warnings", [])]
    if args.output:
        res.write(Path(args.output), inputs=inputs)
        print(f"wrote {args.output}", file=sys.stderr if args.json else sys.stdout)
    print(clikit.dumps(res.report) if args.json else
          "\n".join([res.format(), *(f"  warning: {w}" for w in res.report.get("warnings", []))]))
    return clikit.EXIT_OK


def cmd_analyze(args: argparse.Namespace) -> int:
    from replay.analysis import analyze, plot_figure5

    params = _params(args)
    res = analyze(params)
    paths = plot_figure5(res, args.plots) if args.plots else []
    if args.json:
        slim = {k: v for k, v in res.items() if k != "bode"}
        print(clikit.dumps(slim))
    else:
        sg = res["small_gain"]
        print(f"profile {params.profile}: horizontal loop, m_bar = {params.nominal.mass} kg, "
              f"m_max = {params.nominal.max_mass_ratio * params.nominal.mass:.3f} kg")
        print(f"  small gain (Eq. 14): ||S_h||inf = {sg['S_inf']:.4f} at {sg['omega_peak']:.3g} rad/s, "
              f"1/||Delta_t||inf = {sg['inv_delta_inf']:.4f} -> {'holds' if sg['stable'] else 'VIOLATED'}")
        for q, d in res["small_gain_by_cutoff"].items():
            verdict = "holds" if d["stable"] else "violated"
            print(f"    Q cut-off {q:g} rad/s: ||S_h||inf = {d['S_inf']:.4f} -> {verdict}")
        capped = " (search cap reached)" if res["poles_capped"] else ""
        print(f"  exact closed-loop poles stable up to a payload of {res['poles_stable_up_to_kg']:.1f} kg{capped}; "
              f"over m_bar..m_max: {'stable' if res['poles_stable_m_max'] else 'UNSTABLE'}")
        print(f"  thrust-limited payload: {res['thrust_limited_payload_kg']:.2f} kg")
    for pth in paths:
        print(f"wrote {pth}", file=sys.stderr if args.json else sys.stdout)
    return clikit.EXIT_OK


HANDLERS = {"simulate": cmd_simulate, "estimate": cmd_estimate, "whatif": cmd_whatif, "analyze": cmd_analyze}


def handle(args: argparse.Namespace) -> int:
    return HANDLERS[args.command](args)


MOVED = {"regress": "palletrone-ident regress"}
"""Sub-commands that moved to another command (they need a higher layer): each prints where, and exits 2."""


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in MOVED:
        print(f"{PROG}: error: '{args[0]}' moved: run {MOVED[args[0]]} {' '.join(args[1:]) or '...'}".rstrip(),
              file=sys.stderr)
        return clikit.EXIT_INPUT
    return clikit.run(PROG, build_parser(), handle, args)


if __name__ == "__main__":
    sys.exit(main())
