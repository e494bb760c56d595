"""``palletrone-logs``: inspect, validate, convert and export flight logs.

Commands::

    palletrone-logs info LOG [--topics F] [--json]
    palletrone-logs validate LOG [--topics F] [--json] [--strict]
    palletrone-logs convert LOG -o OUT.{mcap,db3,bag,ulg,csv,parquet} [--topics F]
    palletrone-logs export LOG --stream NAME -o OUT.{parquet,csv} [--topics F]

Without LOG, ``info`` and ``validate`` use the bundled default flight.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from . import clikit
from .model import FlightLog
from .outputs import check_output
from .quality import QualityReport, quality_report
from .readers import load
from .samples import default_flight
from .ulog import ulog_metadata

PROG = "palletrone-logs"


def info_dict(log: FlightLog) -> dict[str, Any]:
    """The ``info --json`` object: ``{"streams": {name: {"count", "rate_hz", "t_start_ns", "t_end_ns", "channels"}}}``
    plus the file, format, profile, loader notes and the log's own attributes (``LogMetadata.attributes``)."""
    from .quality import rate_hz

    streams = {}
    for name, s in log.items():
        streams[name] = {
            "count": len(s),
            "rate_hz": rate_hz(s.t_ns),
            "t_start_ns": int(s.t_ns.min()) if len(s) else None,
            "t_end_ns": int(s.t_ns.max()) if len(s) else None,
            "channels": list(s.channels),
            "topic": s.provenance.topic,
            "time_source": s.provenance.time_source,
        }
    out = {"file": log.metadata.source_file, "format": log.metadata.format, "profile": log.metadata.profile,
           "message_count": log.message_count, "streams": streams, "notes": list(log.metadata.notes),
           "attributes": dict(log.metadata.attributes)}
    um = ulog_metadata(log.metadata)
    if um is not None:  # a PX4 log: its vehicle, software, parameters and dropouts, decoded
        out["ulog"] = {"vehicle": um.vehicle, "info": um.info, "start_utc": um.start_utc,
                       "parameters": um.parameters,
                       "parameter_changes": [{"t_ns": t, "name": n, "value": v} for t, n, v in um.parameter_changes],
                       "dropouts": [{"t_ns": t, "duration_s": d} for t, d in um.dropouts]}
    return out


def format_info(log: FlightLog) -> str:
    d = info_dict(log)
    lines = [f"{d['file']}  ({d['format']}, profile {d['profile']})"]
    if not d["streams"]:
        lines.append("  no messages")
    else:
        t0 = log.t_start_ns or 0
        t1 = log.t_end_ns or 0
        lines.append(f"  {log.message_count} samples over {(t1 - t0) * 1e-9:.2f} s")
        lines.append(f"  {'stream':<20}{'count':>9}{'rate Hz':>10}{'start s':>10}{'end s':>10}  channels")
        for name, s in d["streams"].items():
            rate = f"{s['rate_hz']:.1f}" if s["rate_hz"] else "-"
            st = (s["t_start_ns"] - t0) * 1e-9 if s["t_start_ns"] is not None else float("nan")
            en = (s["t_end_ns"] - t0) * 1e-9 if s["t_end_ns"] is not None else float("nan")
            lines.append(f"  {name:<20}{s['count']:>9}{rate:>10}{st:>10.2f}{en:>10.2f}  {' '.join(s['channels'])}")
    for note in d["notes"]:
        lines.append(f"  note: {note}")
    um = ulog_metadata(log.metadata)
    if um is not None:
        lines.append(f"  vehicle: {um.vehicle}")
        if um.start_utc:
            off = um.info.get("time_ref_utc")
            lines.append(f"  start: {um.start_utc}" + (f" (local time UTC{off / 3600:+g} h)" if off else ""))
        lines.append(f"  parameters: {len(um.parameters)}, {len(um.parameter_changes)} changed during the flight"
                     + (f" ({', '.join(dict.fromkeys(n for _t, n, _v in um.parameter_changes))})"
                        if um.parameter_changes else ""))
        if um.dropouts:
            lines.append(f"  logger dropouts: {len(um.dropouts)}, {sum(d for _t, d in um.dropouts):.3f} s lost")
    for key, value in d["attributes"].items():
        if um is not None and key.startswith("ulog."):
            continue  # shown above; all of it in --json
        lines.append(f"  attribute {key}: {value if len(value) <= 60 else f'{len(value)} characters (--json)'}")
    return "\n".join(lines)


def format_validate(rep: QualityReport) -> str:
    lines = [f"{rep.source_file}  ({rep.format}, profile {rep.profile})"]
    if not rep.streams:
        lines.append("  no messages")
    hdr = f"  {'stream':<20}{'count':>9}{'rate Hz':>10}{'gaps':>6}{'max gap s':>11}{'non-mono':>10}{'dup':>6}"
    hdr += f"{'jumps':>7}{'NaN':>7}{'inf':>5}"
    if rep.streams:
        lines.append(hdr)
    for name, q in rep.streams.items():
        rate = f"{q.rate_hz:.1f}" if q.rate_hz else "-"
        lines.append(f"  {name:<20}{q.count:>9}{rate:>10}{q.gaps:>6}{q.max_gap_s:>11.3f}{q.non_monotonic:>10}"
                     f"{q.duplicates:>6}{q.clock_jumps:>7}{q.nan:>7}{q.inf:>5}")
    for name, q in rep.streams.items():
        for w in q.warnings:
            lines.append(f"  warning: {name}: {w}")
    for w in rep.warnings:
        lines.append(f"  warning: {w}")
    for n in rep.notes:
        lines.append(f"  note: {n}")
    if rep.absent and rep.streams:
        lines.append(f"  absent streams: {', '.join(rep.absent)}")
    lines.append("  OK" if rep.ok else "  issues found (see warnings)")
    return "\n".join(lines)


def _log_arg(p: argparse.ArgumentParser, optional: bool = True) -> None:
    clikit.add_log(p, optional=optional)
    clikit.add_topics(p)
    clikit.add_debug(p)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Inspect, validate, convert and export flight logs.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands")
    p = sub.add_parser("info", help="streams with count, rate, start/end, channels")
    _log_arg(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p = sub.add_parser("validate", help="quality report: rates, gaps, NaN, frames, units")
    _log_arg(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--strict", action="store_true", help="exit 1 when the report has warnings")
    p = sub.add_parser("convert", help="write the log in another format (by its suffix)")
    _log_arg(p, optional=False)
    p.add_argument("-o", "--output", required=True, help="OUT.mcap, OUT.db3, OUT.bag, OUT.ulg, OUT.csv or OUT.parquet")
    p = sub.add_parser("export", help="one stream as a table (t_ns and its channels)")
    _log_arg(p, optional=False)
    p.add_argument("--stream", required=True, help="stream name, e.g. imu")
    p.add_argument("-o", "--output", required=True, help="OUT.parquet or OUT.csv")
    return parser


def handle(args: argparse.Namespace) -> int:
    path = Path(args.log) if args.log else default_flight()
    if args.command in ("convert", "export"):  # before the work: never a directory, never the input itself
        check_output(args.output, inputs=[path, args.topics])
    log = load(path, args.topics)
    if args.command == "info":
        print(clikit.dumps(info_dict(log)) if args.json else format_info(log))
        return clikit.EXIT_OK
    if args.command == "validate":
        rep = quality_report(log)
        print(clikit.dumps(rep.to_dict()) if args.json else format_validate(rep))
        return clikit.EXIT_FAIL if (args.strict and not rep.ok) else clikit.EXIT_OK
    if args.command == "convert":
        from .writers import write

        out = write(log, args.output, inputs=[path, args.topics])
        print(f"wrote {out} ({log.message_count} samples in {len(log)} streams)")
        return clikit.EXIT_OK
    if args.command == "export":
        from .tabular import export_stream

        out = export_stream(log, args.stream, args.output, inputs=[path, args.topics])
        print(f"wrote {out} ({len(log[args.stream])} rows of {args.stream})")
        return clikit.EXIT_OK
    raise AssertionError(args.command)


def main(argv: Sequence[str] | None = None) -> int:
    return clikit.run(PROG, build_parser(), handle, argv)


if __name__ == "__main__":
    sys.exit(main())
