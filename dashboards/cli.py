"""``palletrone-review``: the post-flight review in the Rerun viewer (the main job).

    palletrone-review [LOG ...] [--topics F] [--profile NAME] [--set [FLIGHT:]K=V ...] [-o OUT.rrd]
                      [--spawn | --connect URL | --serve-web [--bind ADDR] [--web-port N] [--grpc-port N]]
                      [--screenshot OUT.png] [--blueprint Review|Estimators|Identification|Actuators|Flights|Diff]
                      [--align start|takeoff|push|cargo|offset:NAME=S[,NAME=S...]] [--flight-profile NAME=PROFILE]
                      [--json] [--no-compare] [--no-progress] [--debug]

Without LOG the bundled sample flight (``exp3-cargo``) is reviewed. Headless by default: writes ``OUT.rrd`` (default
``review.rrd``), prints the summary and how to open it. ``--spawn`` opens the native viewer on it (on a machine without
a display it says so and exits 1, the ``.rrd`` still written); ``--connect URL`` also streams to a running viewer;
``--serve-web`` serves it to the web viewer (127.0.0.1 unless ``--bind``) until Ctrl-C; ``--screenshot`` renders the
web viewer in headless Chromium into a PNG.

Several LOGs (or a directory: every flight log in it, found as ``palletrone-ident batch`` finds them) make one
multi-flight review (:mod:`dashboards.flights`): each flight under ``flights/<name>/``, aligned by ``--align``, the
Flights blueprint first, and the ``diff`` of the flights (``--json`` prints it as JSON on stdout, the rest of the
output then going to stderr). ``--set FLIGHT:KEY=VALUE`` and ``--flight-profile FLIGHT=PROFILE`` set one flight's
parameters.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from palletrone_logs import OutputError, clikit, load
from palletrone_logs.outputs import check_output
from palletrone_logs.samples import default_flight
from replay.params import load_params, load_profile

# Rerun's Rust logger prints lines of its own (a full disk: two ERRORs and a WARN) beside the one line we print for
# the same failure. It reads RUST_LOG when rerun is first imported, so this comes before that import; a RUST_LOG the
# user set wins (RUST_LOG=warn brings Rerun's lines back).
os.environ.setdefault("RUST_LOG", "off")

from .blueprints import BLUEPRINTS, FLIGHTS_TABS, blueprint_name
from .errors import FlightNameError, UnknownBlueprintError, ViewerError
from .review import progress_bar, review_log, write_review

PROG = "palletrone-review"


def port(text: str) -> int:
    """argparse ``type`` of a TCP port, 1-65535 (a usage error naming the option otherwise)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a port number 1-65535, got {text!r}") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"must be a port number 1-65535, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Post-flight review of a Palletrone flight in the Rerun viewer.")
    p.add_argument("log", nargs="*", help="flight log(s) or directories of them (default: the bundled sample flight "
                   "exp3-cargo); several make one multi-flight review")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map")
    p.add_argument("--profile", default="paper", help="parameter profile (default: paper)")
    p.add_argument("--set", action="append", metavar="[FLIGHT:]KEY=VALUE", help="override a parameter (repeatable; "
                   "FLIGHT: for that flight only)")
    p.add_argument("--flight-profile", action="append", metavar="FLIGHT=PROFILE",
                   help="the parameter profile of one flight of a multi-flight review (repeatable)")
    p.add_argument("--align", metavar="MODE", help="flight_time zero of each flight: start (default), takeoff, push, "
                   "cargo, or offset:NAME=SECONDS[,NAME=SECONDS...]")
    p.add_argument("--json", action="store_true", help="print the flights' diff as JSON on stdout (the summary then "
                   "goes to stderr)")
    p.add_argument("-o", "--output", default="review.rrd", metavar="OUT.rrd", help="recording to write "
                   "(default: review.rrd)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--spawn", action="store_true", help="open the native Rerun viewer on the recording")
    mode.add_argument("--connect", metavar="URL", help="also stream to a running viewer, e.g. "
                      "rerun+http://127.0.0.1:9876/proxy")
    mode.add_argument("--serve-web", action="store_true", help="serve the recording to the web viewer until Ctrl-C")
    p.add_argument("--bind", default="127.0.0.1", help="address --serve-web binds to (default: 127.0.0.1)")
    p.add_argument("--web-port", type=port, default=9090, help="--serve-web page port (default: 9090)")
    p.add_argument("--grpc-port", type=port, default=9876, help="--serve-web data port (default: 9876)")
    p.add_argument("--screenshot", metavar="OUT.png", help="render the review in headless Chromium into a PNG")
    p.add_argument("--blueprint", help=f"layout shown first: {', '.join(BLUEPRINTS)} (default Review); with several "
                   f"flights also {', '.join(FLIGHTS_TABS)} (default Flights)")
    p.add_argument("--no-compare", action="store_true", help="DOB replay only (skip the estimator comparison)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    clikit.add_debug(p)
    return p


def flight_paths(logs: Sequence[str], warnings: list[str]) -> list[Path]:
    """The flight logs the LOG arguments name: one LOG that is a file (or a rosbag2 directory) is itself, as ever;
    directories are searched as ``palletrone-ident batch`` searches them (:func:`ident.batch.find_logs`)."""
    if not logs:
        return [default_flight()]
    if len(logs) == 1 and not (Path(logs[0]).is_dir() and not (Path(logs[0]) / "metadata.yaml").is_file()):
        return [Path(logs[0])]
    from palletrone_logs.discover import find_logs

    found = find_logs(logs, warnings=warnings)
    if not found:
        raise FlightNameError(f"no flight logs found in {', '.join(logs)}")
    return found


def _flight_scoped(args: argparse.Namespace) -> bool:
    return bool(args.flight_profile) or any(":" in s.partition("=")[0] for s in args.set or [])


def handle(args: argparse.Namespace) -> int:
    warnings: list[str] = []
    paths = flight_paths(args.log, warnings)
    for w in warnings:
        print(f"{PROG}: warning: {w}", file=sys.stderr)
    multi = len(paths) > 1
    if multi and (args.blueprint or "Flights").strip().lower() in (t.lower() for t in FLIGHTS_TABS):
        active = next(t for t in FLIGHTS_TABS if t.lower() == (args.blueprint or "Flights").strip().lower())
    elif multi and args.blueprint and args.blueprint.strip().lower() not in (k.lower() for k in BLUEPRINTS):
        raise UnknownBlueprintError(f"unknown blueprint {args.blueprint!r}; choose one of "
                                    f"{', '.join([*FLIGHTS_TABS, *BLUEPRINTS])}")
    else:
        active = blueprint_name(args.blueprint or "Review")
    from .flights import parse_align

    align = parse_align(args.align) if args.align else None
    if args.bind != "127.0.0.1" and not args.serve_web:
        raise ViewerError("--bind only applies to --serve-web")
    if args.serve_web:  # before the review is computed: a busy port is an error now, not after minutes of work
        from .viewer import check_port_free, is_loopback

        if args.web_port == args.grpc_port:
            raise ViewerError(f"--web-port and --grpc-port are both {args.web_port}; give them different ports")
        check_port_free(args.bind, args.grpc_port, "--grpc-port")
        check_port_free(args.bind, args.web_port, "--web-port")
        if not is_loopback(args.bind):
            print(f"{PROG}: warning: --bind {args.bind} is not a loopback address: the flight is then visible on the "
                  f"network to anyone who can reach this machine (ports {args.web_port} and {args.grpc_port})",
                  file=sys.stderr)
    if args.connect:
        from .viewer import check_viewer_url

        check_viewer_url(args.connect)
    spawn_problem = None
    if args.spawn:
        from .viewer import display_problem

        spawn_problem = display_problem()
        if spawn_problem:
            print(f"{PROG}: --spawn: {spawn_problem}; the review is written to {args.output} but no viewer will "
                  f"open. Open it on a machine with a display (rerun {args.output}) or use --serve-web.",
                  file=sys.stderr)
    inputs = [*paths, args.topics, args.profile]
    check_output(args.output, inputs=inputs)  # before the work: never a directory, never the input itself
    if args.screenshot:
        if Path(args.screenshot).resolve() == Path(args.output).resolve():
            raise OutputError(Path(args.screenshot), "is also the -o recording; give the screenshot another name")
        check_output(args.screenshot, inputs=inputs)
    if multi:
        summary, n_series, diff = _review_flights(args, paths, align, active, inputs)
    else:
        summary, n_series, diff = _review_one(args, paths[0], align, active, inputs)
    out = Path(args.output)
    text = sys.stderr if args.json else sys.stdout
    if args.json:
        print(clikit.dumps(diff))
    print(summary, file=text)
    size = out.stat().st_size / 2**20
    print(f"wrote {out} ({n_series} time series, {size:.1f} MiB); open it with: rerun {out}", file=text)
    if args.connect:
        print(f"streamed to the viewer at {args.connect}", file=text)
    status = clikit.EXIT_OK
    if args.screenshot:
        from .viewer import screenshot

        png = screenshot(out, Path(args.screenshot))
        print(f"wrote {png} (the {active} blueprint in the web viewer, headless Chromium)", file=text)
    if args.spawn:
        if spawn_problem:
            status = clikit.EXIT_FAIL
        else:
            from .viewer import spawn_viewer

            spawn_viewer(out)
            print(f"opened the Rerun viewer on {out}", file=text)
    if args.serve_web:
        from .viewer import serve_forever

        return serve_forever(out, args.bind, args.web_port, args.grpc_port)
    return status


def _review_one(args: argparse.Namespace, path: Path, align: Any, active: str,
                inputs: list[Any]) -> tuple[str, int, dict[str, Any]]:
    """Today's single review of ``path`` (``--align`` moves its flight_time zero); (summary, series, diff)."""
    from .flights import flight_figures, flight_names, flight_zero, flights_diff, params_for

    name = flight_names([path])[0]
    if _flight_scoped(args):
        params = params_for([name], load_profile(args.profile), args.set or [], args.flight_profile or [])[name]
    else:
        params = load_params(args.profile, args.set)
    bar = progress_bar(False if args.no_progress else None, desc=PROG)
    try:
        bar.set_postfix_str(f"loading {path.name}")
        log = load(path, args.topics)
        bar.update(1)
        data = review_log(log, params, compare=not args.no_compare, strict=args.debug, progress=bar)
        zero, problem = (None, None) if align is None else flight_zero(data, align, name)
        if problem:
            print(f"{PROG}: warning: {problem}", file=sys.stderr)
        result = write_review(data, args.output, active=active, connect=args.connect, progress=bar, inputs=inputs,
                              flight_zero_ns=zero)
    finally:
        bar.close()
    diff: dict[str, Any] = {}
    if args.json:
        from .flights import Align, flight_colors

        a = align or Align()
        diff = flights_diff([flight_figures(name, flight_colors(1)[0], data, zero or (log.t_start_ns or 0), a,
                                            problem)])
    return result.summary, len(result.counts), diff


def _review_flights(args: argparse.Namespace, paths: list[Path], align: Any, active: str,
                    inputs: list[Any]) -> tuple[str, int, dict[str, Any]]:
    """The multi-flight review of ``paths`` (:func:`dashboards.flights.write_flights`); (summary, series, diff)."""
    from .flights import Align, flight_names, params_for, write_flights
    from .review import STEPS

    names = flight_names(paths)
    a = align or Align()
    a.check_names(names)
    params = params_for(names, load_profile(args.profile), args.set or [], args.flight_profile or [])
    bar = progress_bar(False if args.no_progress else None, desc=PROG)
    if hasattr(bar, "total"):
        bar.total = STEPS * len(paths)

    def analyse(name: str) -> Any:
        def compute(log: Any) -> Any:
            bar.set_postfix_str(f"{name}: analysing")
            return review_log(log, params[name], compare=not args.no_compare, strict=args.debug, progress=bar)
        return compute

    try:
        flights = []
        for p, n in zip(paths, names, strict=True):  # every log loaded first: a file that cannot be read fails now
            bar.set_postfix_str(f"loading {p.name}")
            flights.append((n, load(p, args.topics), analyse(n)))
            bar.update(1)
        result = write_flights(flights, args.output, align=a, active=active, connect=args.connect, inputs=inputs,
                               progress=bar)
    finally:
        bar.close()
    return result.summary, len(result.counts), result.diff


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
