"""``palletrone-review``: the post-flight review in the Rerun viewer (the main job).

    palletrone-review [LOG] [--topics F] [--profile NAME] [--set K=V ...] [-o OUT.rrd]
                      [--spawn | --connect URL | --serve-web [--bind ADDR] [--web-port N] [--grpc-port N]]
                      [--screenshot OUT.png] [--blueprint Review|Estimators|Identification|Actuators]
                      [--no-compare] [--no-progress] [--debug]

Without LOG the bundled sample flight (``exp3-cargo``) is reviewed. Headless by default: writes ``OUT.rrd`` (default
``review.rrd``), prints the summary and how to open it. ``--spawn`` opens the native viewer on it (on a machine without
a display it says so and exits 1, the ``.rrd`` still written); ``--connect URL`` also streams to a running viewer;
``--serve-web`` serves it to the web viewer (127.0.0.1 unless ``--bind``) until Ctrl-C; ``--screenshot`` renders the
web viewer in headless Chromium into a PNG.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from palletrone_logs import OutputError, clikit, load
from palletrone_logs.outputs import check_output
from palletrone_logs.samples import default_flight
from replay.params import apply_overrides, load_profile

# Rerun's Rust logger prints lines of its own (a full disk: two ERRORs and a WARN) beside the one line we print for
# the same failure. It reads RUST_LOG when rerun is first imported, so this comes before that import; a RUST_LOG the
# user set wins (RUST_LOG=warn brings Rerun's lines back).
os.environ.setdefault("RUST_LOG", "off")

from .blueprints import BLUEPRINTS, blueprint_name
from .errors import ViewerError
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
    p.add_argument("log", nargs="?", help="flight log (default: the bundled sample flight exp3-cargo)")
    p.add_argument("--topics", metavar="FILE", help="TOML topic map")
    p.add_argument("--profile", default="paper", help="parameter profile (default: paper)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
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
    p.add_argument("--blueprint", default="Review", help=f"layout shown first: {', '.join(BLUEPRINTS)}")
    p.add_argument("--no-compare", action="store_true", help="DOB replay only (skip the estimator comparison)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    clikit.add_debug(p)
    return p


def handle(args: argparse.Namespace) -> int:
    active = blueprint_name(args.blueprint)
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
    path = Path(args.log) if args.log else default_flight()
    inputs = [path, args.topics, args.profile]
    check_output(args.output, inputs=inputs)  # before the work: never a directory, never the input itself
    if args.screenshot:
        if Path(args.screenshot).resolve() == Path(args.output).resolve():
            raise OutputError(Path(args.screenshot), "is also the -o recording; give the screenshot another name")
        check_output(args.screenshot, inputs=inputs)
    params = apply_overrides(load_profile(args.profile), args.set or [])
    bar = progress_bar(False if args.no_progress else None, desc=PROG)
    try:
        bar.set_postfix_str(f"loading {path.name}")
        log = load(path, args.topics)
        bar.update(1)
        data = review_log(log, params, compare=not args.no_compare, strict=args.debug, progress=bar)
        result = write_review(data, args.output, active=active, connect=args.connect, progress=bar, inputs=inputs)
    finally:
        bar.close()
    out = Path(args.output)
    print(result.summary)
    size = out.stat().st_size / 2**20
    print(f"wrote {out} ({len(result.counts)} time series, {size:.1f} MiB); open it with: rerun {out}")
    if args.connect:
        print(f"streamed to the viewer at {args.connect}")
    status = clikit.EXIT_OK
    if args.screenshot:
        from .viewer import screenshot

        png = screenshot(out, Path(args.screenshot))
        print(f"wrote {png} (the {active} blueprint in the web viewer, headless Chromium)")
    if args.spawn:
        if spawn_problem:
            status = clikit.EXIT_FAIL
        else:
            from .viewer import spawn_viewer

            spawn_viewer(out)
            print(f"opened the Rerun viewer on {out}")
    if args.serve_web:
        from .viewer import serve_forever

        return serve_forever(out, args.bind, args.web_port, args.grpc_port)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
