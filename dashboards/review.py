"""The review pipeline as importable functions: load a flight, compute what it shows (:mod:`dashboards.data`), log it
(:mod:`dashboards.record`; entity tree: :mod:`dashboards.entities`) with its default blueprint
(:mod:`dashboards.blueprints`) to an ``.rrd`` file, a running viewer, or stdout (the Rerun importer).

>>> from dashboards.review import review_file
>>> result = review_file("flight.mcap", "review.rrd")     # doctest: +SKIP
>>> print(result.summary)                                 # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr

from palletrone_logs import FlightLog, OutputError, load
from palletrone_logs.atomic import atomic_path
from replay.params import Params

from .blueprints import blueprint, blueprint_name
from .data import ReviewData, prepare
from .entities import normalise_root
from .record import log_review
from .summary import summary_markdown, summary_text

APPLICATION_ID = "palletrone-review"
STEPS = 7  # progress steps: load, quality, estimators, identification, signals, estimators+ident, scene


@dataclass
class ReviewResult:
    """``data``: what was computed; ``counts``: samples sent per time-series entity; ``summary``: the terminal text;
    ``out``: the ``.rrd`` written (``None`` for stdout / a viewer only)."""

    data: ReviewData
    counts: dict[str, int]
    summary: str
    out: Path | None


class _NoProgress:
    def set_postfix_str(self, s: str) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(enabled: bool | None, desc: str = "review") -> Any:
    """A tqdm bar on stderr over the pipeline's steps (``None``: only when stderr is a terminal)."""
    if enabled is False:
        return _NoProgress()
    from tqdm import tqdm

    return tqdm(total=STEPS, desc=desc, unit="step", disable=None if enabled is None else not enabled, leave=False)


def recording_stream(recording_id: str | None = None, application_id: str = APPLICATION_ID) -> rr.RecordingStream:
    return rr.RecordingStream(application_id, recording_id=recording_id)


def log_to(rec: rr.RecordingStream, data: ReviewData, *, root: str = "", progress: Any = None,
           flight_zero_ns: int | None = None) -> ReviewResult:
    """Log ``data`` into ``rec`` (whose sink is already set); the caller flushes. ``flight_zero_ns``: see
    :func:`dashboards.record.log_review`."""
    counts = log_review(rec, data, root=root, summary=lambda: summary_markdown(data), progress=progress,
                        flight_zero_ns=flight_zero_ns)
    return ReviewResult(data, counts, summary_text(data), None)


@contextlib.contextmanager
def _closing(rec: rr.RecordingStream, timeout_s: float = 1e38) -> Iterator[rr.RecordingStream]:
    try:
        yield rec
    finally:
        rec.flush(timeout_sec=timeout_s)
        rec.disconnect()


def _space_left(target: Path) -> str:
    """What the file system holding ``target`` has left, for an error message."""
    import shutil

    try:
        free = shutil.disk_usage(target.parent if str(target.parent) else ".").free
    except OSError:
        return "is the disk full?"
    return f"{free / 2**20:.1f} MiB free on its file system" + (" (the disk is full)" if free < 2**20 else "")


def has_parameters(data: ReviewData) -> bool:
    """Whether the log stores its own parameters (PX4 ULog), shown by the Identification tab."""
    from palletrone_logs.ulog_meta import ulog_metadata

    return ulog_metadata(data.log.metadata) is not None


def write_review(data: ReviewData, out: str | Path, *, active: str = "Review", connect: str | None = None,
                 recording_id: str | None = None, progress: Any = None,
                 inputs: Iterable[str | Path | None] = (), flight_zero_ns: int | None = None) -> ReviewResult:
    """Write the review of ``data`` to ``out`` (``.rrd``; written under a temporary name, renamed when complete;
    an existing directory or one of ``inputs`` is refused), with the ``active`` blueprint as the recording's default;
    also stream it to the viewer at ``connect``. ``flight_zero_ns``: ``flight_time`` zero on the log's clock (default:
    its first sample; ``--align``)."""
    target = Path(out)
    bp = blueprint(blueprint_name(active), replayed_reference="reference" not in data.log,
                   parameters=has_parameters(data))
    with atomic_path(target, inputs=inputs) as tmp:
        rec = recording_stream(recording_id)
        sinks: list[Any] = [rr.FileSink(str(tmp))]
        if connect:
            sinks.append(rr.GrpcSink(connect))
        try:
            rec.set_sinks(*sinks, default_blueprint=bp)  # the one blueprint store: never also send_blueprint
            with _closing(rec, 60.0 if connect else 1e38):  # a viewer that went away must not hang us
                if data.log.metadata.source_file:
                    rec.send_recording_name(Path(data.log.metadata.source_file).name)
                result = log_to(rec, data, progress=progress, flight_zero_ns=flight_zero_ns)
        except RuntimeError as err:  # Rerun's file sink failed (a full disk, the file gone): no partial .rrd
            if not any(k in str(err) for k in ("File-writer", "Failed to write", "os error")):
                raise
            raise OutputError(target, f"cannot write the recording: Rerun's file writer stopped ({err}); "
                                      f"{_space_left(target)}") from err
    result.out = target
    return result


def stream_to_stdout(data: ReviewData, *, recording_id: str | None, application_id: str | None,
                     entity_path_prefix: str | None = None, active: str = "Review") -> ReviewResult:
    """The Rerun external-importer output: the review (and its default blueprint) as an RRD stream on stdout."""
    root = normalise_root(entity_path_prefix)
    rec = recording_stream(recording_id, application_id or APPLICATION_ID)
    rec.stdout(default_blueprint=blueprint(blueprint_name(active), root=root, parameters=has_parameters(data),
                                           replayed_reference="reference" not in data.log))
    with _closing(rec):
        return log_to(rec, data, root=root)


def review_log(log: FlightLog, params: Params, *, compare: bool = True, strict: bool = False,
               progress: Any = None) -> ReviewData:
    return prepare(log, params, compare=compare, strict=strict, progress=progress)


def review_file(path: str | Path, out: str | Path, *, params: Params | None = None, topics: str | None = None,
                active: str = "Review", compare: bool = True, progress: bool | None = False) -> ReviewResult:
    """Load ``path`` and write its review to ``out``; the library entry point behind ``palletrone-review``."""
    from replay.params import load_profile

    bar = progress_bar(progress)
    try:
        bar.set_postfix_str("loading")
        log = load(path, topics)
        bar.update(1)
        data = review_log(log, params or load_profile("paper"), compare=compare, progress=bar)
        return write_review(data, out, active=active, progress=bar)
    finally:
        bar.close()
