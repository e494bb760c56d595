"""The quality report of a flight log: per stream counts, rates, time anomalies, non-finite values, sanity checks.

Definitions (per stream, on the stamps in file order):

* ``rate_hz``: 1 / median of the positive stamp differences.
* ``gaps``: differences larger than 5 × the median (and at least 1 ms); ``max_gap_s`` the largest difference.
* ``non_monotonic``: stamps smaller than their predecessor; ``duplicates``: stamps equal to their predecessor.
* ``clock_jumps``: differences of more than 1 s forward or any backward step of more than 10 × the median — the
  signature of a clock reset or a stamp source change rather than lost samples.
* ``nan`` / ``inf``: counts over all channels.
* logger dropouts: a warning when the log says its logger lost data (PX4 ULog dropout messages).
* ``absent``: the canonical streams the log does not have (a note, not a warning: a partial log is valid, and the
  commands that need a stream refuse with an error naming it).
* Sanity: ``imu`` while still (gyro norm < 0.05 rad/s) must show a specific force magnitude ≈ g (within 15 %) and
  point up, i.e. ``accel_z < 0`` in body FRD (a positive value means an FLU body or a sign error; a magnitude ≈ 1
  means g units); ``pose`` quaternions must have unit norm (within 1e-3).

Unit and frame checks (:func:`frame_checks`; each failure is a :class:`FrameCheck` with the name below, and a warning
of the stream it names). They catch the mistakes that parse fine but mean something else, and they *gate* every
analysis (:func:`gate`): identification, the estimator comparison, the batch, the replay. Each needs the streams it
compares and enough signal; without them it is silent (a check that cannot decide never fails a log):

* ``accel_units``, ``accel_frame``, ``quat_norm``: the sanity checks above.
* ``gyro_units`` (magnitude): the 99th percentile of the gyro norm above 10 rad/s (573 deg/s) — no cart is steered
  that fast; deg/s read as rad/s is.
* ``gyro_units``, ``quat_order``, ``attitude_frame`` (gyro against the attitude's rate): the body rate
  ``2 vec(q* dq/dt)`` of the ``pose`` quaternions, on a uniform grid at the pose rate over the time both streams
  cover (at least 2 s), and the gyro on the same grid, both smoothed by a 0.25 s moving average applied twice (a
  ~2 Hz low-pass: the pose's own noise differentiated stays out) and trimmed by 0.5 s at each end. Four explanations
  are scored by ``R² = 1 - Σ|gyro - pred|² / Σ|gyro|²``: as logged (``pred = rate``), gyro in deg/s (``pred =
  57.3 rate``), the quaternion stored (x, y, z, w) instead of (w, x, y, z) (the rate of the reordered quaternion), and
  a body frame flipped by 180° about x, i.e. FLU read as FRD, in the pose or in the IMU (``pred = (r_x, -r_y,
  -r_z)``: what an ENU/FLU pose declared NED does). A log fails when the explanation "as logged" scores below 0.5
  while another scores at least 0.8 with a predicted rate of at least 0.02 rad/s RMS (a flight that does not rotate
  cannot tell).
* ``attitude_gravity``: while the IMU is still (gyro norm < 0.05 rad/s, specific force within 15 % of g), the
  specific force the attitude predicts, ``R^T (0, 0, -g)``, against the measured one: a median angle above 30°
  (at least 50 such samples). A level vehicle whose quaternion is stored xyzw appears tilted by its yaw.
* ``position_frame``: the pose's vertical acceleration (second difference of ``z``) against the IMU's
  ``(R f)_z + g``, both band-passed alike (a 0.25 s moving average twice, minus a 1 s one twice), over at least 4 s
  with at least 0.1 m/s² RMS of the IMU's: a correlation of -0.6 or lower means ``z`` grows upwards (an ENU
  position declared NED). Not run when the IMU fails its own checks.
* ``thrust_units``: with ``wrench_cmd``, the median of the summed rotor thrusts over the commanded force's norm,
  over samples where the command exceeds 0.2 m̄ g and the thrust is positive (at least 20): outside [1/3, 3] fails
  (≈ 102 means grams, ≈ 0.102 kgf; 1.00-1.01 on every sample flight and on the lab's motor run-up). Without
  ``wrench_cmd``: the median summed thrust while the IMU is still, over m̄ g, above 20 fails (grams); kgf cannot be
  told from a ground run there (the identification's plausibility bounds catch the mass it would give). ``m̄`` is
  the nominal mass given (the analyses pass their profile's; :data:`NOMINAL_MASS_KG` otherwise).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .errors import LogError
from .framechecks import DEG, NOMINAL_MASS_KG, STILL_GYRO, FrameCheck, G, cross_checks
from .model import FlightLog, Stream
from .schema import STREAMS

__all__ = [  # the checks across streams (palletrone_logs.framechecks) are importable from here as before
    "DEG",
    "NOMINAL_MASS_KG",
    "STILL_GYRO",
    "FrameCheck",
    "G",
    "QualityGateError",
    "QualityReport",
    "StreamQuality",
    "frame_checks",
    "gate",
    "logger_dropouts",
    "quality_report",
    "rate_hz",
    "sanity",
    "stream_checks",
    "stream_quality",
]


class QualityGateError(LogError, ValueError):
    """A log failed a check that catches wrong units or frames; an analysis refuses it (see :func:`gate`)."""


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
    frame_checks: list[dict[str, str]] = field(default_factory=list)  # the failed unit/frame checks (name, stream,
    # message): what gates the analyses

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
    """Checks of one stream that catch wrong frames or units (their messages; see :func:`stream_checks`)."""
    return [c.message for c in stream_checks(s)]


def stream_checks(s: Stream) -> list[FrameCheck]:
    """The unit and frame checks of one stream (``accel_units``, ``accel_frame``, ``quat_norm``, ``gyro_units`` by
    magnitude; see the module docstring) that fail."""
    out: list[FrameCheck] = []
    if s.name == "imu" and s.has("accel_x", "accel_y", "accel_z") and len(s):
        acc = s.columns("accel_x", "accel_y", "accel_z")
        still = np.ones(len(s), dtype=bool)
        if s.has("gyro_x", "gyro_y", "gyro_z"):
            still = np.linalg.norm(s.columns("gyro_x", "gyro_y", "gyro_z"), axis=1) < STILL_GYRO
        acc = acc[still & np.all(np.isfinite(acc), axis=1)]
        if len(acc) >= 10:
            mag = float(np.median(np.linalg.norm(acc, axis=1)))
            az = float(np.median(acc[:, 2]))
            if abs(mag - G) > 0.15 * G:
                hint = " (looks like g units, not m/s²)" if abs(mag - 1.0) < 0.15 else ""
                out.append(FrameCheck("accel_units", s.name,
                                      f"specific force while still is {mag:.2f} m/s², expected ≈ {G:.2f}{hint}"))
            elif az > 0:
                out.append(FrameCheck("accel_frame", s.name,
                                      f"specific force while still points down (accel_z = {az:+.2f} m/s²); body FRD "
                                      f"expects ≈ -g — is the source FLU?"))
    if s.name == "imu" and s.has("gyro_x", "gyro_y", "gyro_z") and len(s):
        gn = np.linalg.norm(s.columns("gyro_x", "gyro_y", "gyro_z"), axis=1)
        gn = gn[np.isfinite(gn)]
        if len(gn) >= 10:
            p99 = float(np.percentile(gn, 99))
            if p99 > 10.0:
                out.append(FrameCheck("gyro_units", s.name,
                                      f"gyro rates implausible for this vehicle: 99 % of them up to {p99:.1f} rad/s "
                                      f"(> 10 rad/s; {p99 / DEG:.2f} rad/s if they are deg/s) — is the gyro in deg/s?"))
    if s.name == "pose" and s.has("qw", "qx", "qy", "qz") and len(s):
        qn = np.linalg.norm(s.columns("qw", "qx", "qy", "qz"), axis=1)
        fin = np.isfinite(qn)
        bad = int(np.sum(np.abs(qn[fin] - 1.0) > 1e-3))
        if bad:
            out.append(FrameCheck("quat_norm", s.name, f"{bad} quaternions with norm ≠ 1 (e.g. "
                                                       f"{float(qn[fin][np.abs(qn[fin] - 1) > 1e-3][0]):.4f})"))
    return out


# -- checks across streams -----------------------------------------------------------------------------------------


def frame_checks(log: FlightLog, nominal_mass_kg: float | None = None) -> list[FrameCheck]:
    """Every unit and frame check of ``log`` that fails (see the module docstring), one stream's first, then those
    across streams. ``nominal_mass_kg``: m̄ for the hover-thrust check (default :data:`NOMINAL_MASS_KG`)."""
    own = [c for s in log.values() for c in stream_checks(s)]
    return own + cross_checks(log, nominal_mass_kg, own)


def gate(log: FlightLog, *, nominal_mass_kg: float | None = None, ignore: bool = False) -> list[str]:
    """The analyses' quality gate: the failed unit/frame checks of ``log`` (:func:`frame_checks`) refuse it with a
    :class:`QualityGateError` naming the file and the first failed check; with ``ignore`` they are returned instead,
    as warnings for the analysis' report. A log that passes gives ``[]``."""
    failed = frame_checks(log, nominal_mass_kg)
    if not failed:
        return []
    if not ignore:
        first = failed[0]
        others = [n for n in dict.fromkeys(c.name for c in failed[1:]) if n != first.name]
        more = f" (also failed: {', '.join(others)})" if others else ""
        raise QualityGateError(log.metadata.source_file or None,
                               f"quality check {first.name} failed — {first}{more} — so it is not analysed, its "
                               f"figures would be wrong (--ignore-quality runs it anyway, with a warning)")
    return [f"quality check {c.name} failed, figures may be wrong: {c}" for c in failed]


def logger_dropouts(log: FlightLog) -> list[str]:
    """A warning when the logger itself says it lost data (a PX4 ULog's dropout messages,
    :func:`palletrone_logs.ulog.ulog_metadata`), ``[]`` otherwise."""
    from .ulog_meta import ulog_metadata

    um = ulog_metadata(log.metadata)
    if um is None or not um.dropouts:
        return []
    t0 = log.t_start_ns or 0
    total = sum(d for _t, d in um.dropouts)
    worst = max(um.dropouts, key=lambda x: x[1])
    return [f"the logger dropped data {len(um.dropouts)} times, {total:.3f} s in all (longest {worst[1]:.3f} s at "
            f"{(worst[0] - t0) * 1e-9:.2f} s)"]


def quality_report(log: FlightLog, nominal_mass_kg: float | None = None) -> QualityReport:
    """The quality report of ``log`` (module docstring); ``nominal_mass_kg`` for the hover-thrust check."""
    streams = {name: stream_quality(s) for name, s in log.items()}
    own = [c for s in log.values() for c in stream_checks(s)]
    cross = cross_checks(log, nominal_mass_kg, own)
    for c in cross:
        if c.stream in streams:
            streams[c.stream].warnings.append(c.message)
    failed = own + cross
    warnings: list[str] = []
    if log.message_count == 0:
        warnings.append("no messages")
    warnings.extend(logger_dropouts(log))
    absent = [name for name in STREAMS if name not in log]
    return QualityReport(log.metadata.source_file, log.metadata.format, log.metadata.profile, streams, warnings,
                         list(log.metadata.notes), absent, [asdict(c) for c in failed])
