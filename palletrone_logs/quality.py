"""The quality report of a flight log: per stream counts, rates, time anomalies, non-finite values, sanity checks.

Definitions (per stream, on the stamps in file order):

* ``rate_hz``: 1 / median of the positive stamp differences.
* ``gaps``: differences larger than 5 × the median (and at least 1 ms); ``max_gap_s`` the largest difference.
* ``non_monotonic``: stamps smaller than their predecessor; ``duplicates``: stamps equal to their predecessor.
* ``clock_jumps``: differences of more than 1 s forward or any backward step of more than 10 × the median — the
  signature of a clock reset or a stamp source change rather than lost samples.
* ``nan`` / ``inf``: counts over all channels.
* ``absent``: the canonical streams the log does not have (a note, not a warning: a partial log is valid, and the
  commands that need a stream refuse with an error naming it).
* Sanity: ``imu`` while still (gyro norm < 0.05 rad/s) must show a specific force magnitude ≈ g (within 15 %) and
  point up, i.e. ``accel_z < 0`` in body FRD (a positive value means an FLU body or a sign error; a magnitude ≈ 1
  means g units); ``pose`` quaternions must have unit norm (within 1e-3).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .model import FlightLog, Stream
from .schema import STREAMS

G = 9.80665


@dataclass
class StreamQuality:
    count: int
    rate_hz: float | None
    t_start_ns: int | None
    t_end_ns: int | None
    gaps: int = 0
    max_gap_s: float = 0.0
    non_monotonic: int = 0
    duplicates: int = 0
    clock_jumps: int = 0
    nan: int = 0
    inf: int = 0
    warnings: list[str] = field(default_factory=list)


@dataclass
class QualityReport:
    source_file: str
    format: str
    profile: str
    streams: dict[str, StreamQuality]
    warnings: list[str]
    notes: list[str]
    absent: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.warnings and all(not s.warnings for s in self.streams.values())

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["ok"] = self.ok
        return d


def rate_hz(t_ns: np.ndarray[Any, np.dtype[np.int64]]) -> float | None:
    if len(t_ns) < 2:
        return None
    dt = np.diff(t_ns)
    pos = dt[dt > 0]
    if pos.size == 0:
        return None
    return float(1e9 / np.median(pos))


def stream_quality(s: Stream) -> StreamQuality:
    t = np.asarray(s.t_ns)
    n = len(t)
    q = StreamQuality(n, rate_hz(t), int(t.min()) if n else None, int(t.max()) if n else None)
    data = np.asarray(s.data)
    q.nan = int(np.isnan(data).sum())
    q.inf = int(np.isinf(data).sum())
    if q.nan:
        q.warnings.append(f"{q.nan} NaN values")
    if q.inf:
        q.warnings.append(f"{q.inf} infinite values")
    if n >= 2:
        dt = np.diff(t)
        med = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
        q.non_monotonic = int(np.sum(dt < 0))
        q.duplicates = int(np.sum(dt == 0))
        q.max_gap_s = float(dt.max()) * 1e-9
        if med > 0:
            q.gaps = int(np.sum(dt > max(5 * med, 1e6)))
            q.clock_jumps = int(np.sum(dt > 1e9) + np.sum(dt < -10 * med))
        for name, count in (("non-monotonic stamps", q.non_monotonic), ("duplicate stamps", q.duplicates),
                            ("gaps", q.gaps), ("clock jumps", q.clock_jumps)):
            if count:
                q.warnings.append(f"{count} {name}")
    q.warnings.extend(sanity(s))
    return q


def sanity(s: Stream) -> list[str]:
    """Checks that catch wrong frames or units."""
    out: list[str] = []
    if s.name == "imu" and s.has("accel_x", "accel_y", "accel_z") and len(s):
        acc = s.columns("accel_x", "accel_y", "accel_z")
        still = np.ones(len(s), dtype=bool)
        if s.has("gyro_x", "gyro_y", "gyro_z"):
            still = np.linalg.norm(s.columns("gyro_x", "gyro_y", "gyro_z"), axis=1) < 0.05
        acc = acc[still & np.all(np.isfinite(acc), axis=1)]
        if len(acc) >= 10:
            mag = float(np.median(np.linalg.norm(acc, axis=1)))
            az = float(np.median(acc[:, 2]))
            if abs(mag - G) > 0.15 * G:
                hint = " (looks like g units, not m/s²)" if abs(mag - 1.0) < 0.15 else ""
                out.append(f"specific force while still is {mag:.2f} m/s², expected ≈ {G:.2f}{hint}")
            elif az > 0:
                out.append(f"specific force while still points down (accel_z = {az:+.2f} m/s²); body FRD expects "
                           f"≈ -g — is the source FLU?")
    if s.name == "pose" and s.has("qw", "qx", "qy", "qz") and len(s):
        qn = np.linalg.norm(s.columns("qw", "qx", "qy", "qz"), axis=1)
        fin = np.isfinite(qn)
        bad = int(np.sum(np.abs(qn[fin] - 1.0) > 1e-3))
        if bad:
            out.append(f"{bad} quaternions with norm ≠ 1 (e.g. {float(qn[fin][np.abs(qn[fin] - 1) > 1e-3][0]):.4f})")
    return out


def quality_report(log: FlightLog) -> QualityReport:
    streams = {name: stream_quality(s) for name, s in log.items()}
    warnings: list[str] = []
    if log.message_count == 0:
        warnings.append("no messages")
    absent = [name for name in STREAMS if name not in log]
    return QualityReport(log.metadata.source_file, log.metadata.format, log.metadata.profile, streams, warnings,
                         list(log.metadata.notes), absent)
