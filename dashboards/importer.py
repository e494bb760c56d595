"""``rerun-importer-palletrone``: a Rerun external importer running the review pipeline on a flight log.

The Rerun viewer (``rerun flight.mcap``, drag and drop, File → Open) runs every executable on PATH named
``rerun-importer-*`` with the file path and its recommended settings::

    rerun-importer-palletrone FILE [--application-id ID] [--opened-application-id ID] --recording-id ID
                              [--opened-recording-id ID] [--entity-path-prefix PATH] [--static] [--timeless]
                              [--time_sequence T=V] [--time_duration_nanos T=V] [--time_timestamp_nanos T=V]
                              [--sequence T=V] [--time T=V]

A log we can read is reviewed and streamed to stdout as RRD (``rr.stdout()``) into the recommended recording, under
``--entity-path-prefix`` when given, with the review's blueprint as its default. A file we cannot handle (not a log
format we read, or a log without any stream we review) exits at once with
``rr.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE`` (66) so that other importers get their turn (also a table or bag
whose topics do not map onto a flight); a file of a format we read whose content is broken exits 2 with one line on
stderr.
Time arguments are accepted and ignored: a flight brings its own ``flight_time`` and ``log_time`` timelines.
Nothing but RRD is ever written to stdout.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import rerun as rr

from palletrone_logs import detect, load
from palletrone_logs.errors import (
    CorruptLogError,
    LogNotFoundError,
    MappingError,
    PalletroneError,
    SchemaError,
    UnknownFormatError,
    UnknownMessageTypeError,
)

INCOMPATIBLE = rr.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE
REVIEWED_STREAMS = ("imu", "pose", "actuators", "wrench_cmd", "onboard_estimate", "human_wrench_truth")
PROG = "rerun-importer-palletrone"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Rerun external importer: the Palletrone flight review.")
    p.add_argument("filepath")
    p.add_argument("--application-id")
    p.add_argument("--opened-application-id")
    p.add_argument("--recording-id")
    p.add_argument("--opened-recording-id")
    p.add_argument("--entity-path-prefix")
    p.add_argument("--static", action="store_true")
    p.add_argument("--timeless", action="store_true")
    for flag in ("--time_sequence", "--time_duration_nanos", "--time_timestamp_nanos", "--sequence", "--time"):
        p.add_argument(flag, action="append", default=[])
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args, _unknown = build_parser().parse_known_args(argv)  # tolerate flags newer viewers may add
    try:
        detect(args.filepath)
    except (UnknownFormatError, LogNotFoundError):
        return INCOMPATIBLE
    except PalletroneError as err:  # e.g. an empty file: not ours to import
        print(f"{PROG}: {err}", file=sys.stderr)
        return INCOMPATIBLE
    from replay.params import load_profile

    from .review import review_log, stream_to_stdout

    try:
        log = load(args.filepath)
    except (UnknownFormatError, MappingError, UnknownMessageTypeError, SchemaError) as err:
        # a table or bag whose content is not a flight we can map: another importer's file
        print(f"{PROG}: {err}; not ours to import", file=sys.stderr)
        return INCOMPATIBLE
    except CorruptLogError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    if not any(name in log and len(log[name]) for name in REVIEWED_STREAMS):
        print(f"{PROG}: {args.filepath}: no Palletrone streams ({', '.join(REVIEWED_STREAMS)}); not ours to import",
              file=sys.stderr)
        return INCOMPATIBLE
    try:
        data = review_log(log, load_profile("paper"))
        result = stream_to_stdout(data, recording_id=args.recording_id, application_id=args.application_id,
                                  entity_path_prefix=args.entity_path_prefix)
    except PalletroneError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    print(result.summary, file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
