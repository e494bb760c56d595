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
from .frames import quat_mul, rotate
from .model import FlightLog, Stream
from .schema import STREAMS

G = 9.80665
NOMINAL_MASS_KG = 7.635
"""The Palletrone's nominal mass m̄ (Table I), for the hover-thrust check when no profile gives one (``validate``)."""
STILL_GYRO = 0.05  # rad/s: gyro norm below which the vehicle counts as still
DEG = 180.0 / np.pi

FloatArray = np.ndarray[Any, np.dtype[np.float64]]
IntArray = np.ndarray[Any, np.dtype[np.int64]]


@dataclass(frozen=True)
class FrameCheck:
    """A failed unit or frame check: ``name`` (see the module docstring), the ``stream`` it is about, ``message``."""

    name: str
    stream: str
    message: str

    def __str__(self) -> str:
        return f"{self.stream}: {self.message}"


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


def _clean(s: Stream, channels: tuple[str, ...]) -> tuple[IntArray, FloatArray]:
    """Stamps (M,) and channels (M, k) of ``s`` with the rows that are finite and later than every earlier one."""
    t = np.asarray(s.t_ns, dtype=np.int64)
    idx = [s.channels.index(c) for c in channels]
    contiguous = idx == list(range(idx[0], idx[0] + len(idx)))
    x = np.asarray(s.data[:, idx[0]:idx[0] + len(idx)] if contiguous else s.data[:, idx], dtype=float)  # a view when
    # the channels are adjacent: nothing is copied for a clean stream
    ok = np.isfinite(x).all(axis=1)
    if not ok.all():
        t, x = t[ok], x[ok]
    if len(t) > 1 and not bool(np.all(t[1:] > t[:-1])):
        keep = np.concatenate([[True], t[1:] > np.maximum.accumulate(t)[:-1]])
        t, x = t[keep], x[keep]
    return t, x


class _Flight:
    """A log with its cleaned columns computed once for all the checks across streams."""

    def __init__(self, log: FlightLog) -> None:
        self.log = log
        self._memo: dict[tuple[str, tuple[str, ...]], tuple[IntArray, FloatArray]] = {}

    def has(self, name: str, *channels: str) -> bool:
        return name in self.log and self.log[name].has(*channels)

    def clean(self, name: str, channels: tuple[str, ...]) -> tuple[IntArray, FloatArray]:
        """:func:`_clean` of stream ``name``, once."""
        key = (name, channels)
        if key not in self._memo:
            self._memo[key] = _clean(self.log[name], channels)
        return self._memo[key]


IMU6 = ("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z")
QUAT = ("qw", "qx", "qy", "qz")


def _interp(t_src: IntArray, x: FloatArray, t: IntArray) -> FloatArray:
    """Linear interpolation of ``x`` (M, k) stamped ``t_src`` (M,) ns (increasing) onto ``t`` (N,) ns."""
    base = int(t_src[0])
    ts = (t_src - base).astype(float)
    tt = (t - base).astype(float)
    return np.column_stack([np.interp(tt, ts, x[:, j]) for j in range(x.shape[1])])


def _smooth(x: FloatArray, n: int) -> FloatArray:
    """Centred moving average of ``n`` samples along axis 0 of ``x`` (N, k), applied twice (a triangular window); the
    edges average what there is."""
    if n <= 1 or len(x) == 0:
        return x
    for _ in range(2):
        c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
        i = np.arange(len(x))
        lo = np.clip(i - n // 2, 0, len(x))
        hi = np.clip(i - n // 2 + n, 0, len(x))
        x = (c[hi] - c[lo]) / (hi - lo)[:, None]
    return x


def _grid(t0: int, t1: int, step_ns: int) -> IntArray:
    step = max(int(step_ns), 1_000_000)  # at most 1 kHz
    step = max(step, (t1 - t0) // 500_000 + 1)  # at most 500 000 points
    return np.arange(t0, t1, step, dtype=np.int64)


def _unit_quats(t: IntArray, q: FloatArray) -> tuple[IntArray, FloatArray]:
    """The quaternions (M, 4) of norm within 10 % of 1, normalised, with the sign of each chosen continuous."""
    n = np.linalg.norm(q, axis=1)
    ok = np.abs(n - 1.0) < 0.1
    t, q = t[ok], q[ok] / n[ok, None]
    if len(q) > 1:
        flip = np.sum(q[1:] * q[:-1], axis=1) < 0
        sign = np.concatenate([[1.0], np.where(np.cumsum(flip) % 2 == 1, -1.0, 1.0)])
        q = q * sign[:, None]
    return t, q


def _body_rate(q: FloatArray, dt_s: float) -> FloatArray:
    """Body angular rate (N, 3) rad/s of the body→world quaternions ``q`` (N, 4) on a uniform grid of step ``dt_s``:
    ``2 vec(q* dq/dt)``."""
    dq = np.gradient(q, dt_s, axis=0)
    return 2.0 * quat_mul(q * np.array([1.0, -1.0, -1.0, -1.0]), dq)[:, 1:]


def _r2(y: FloatArray, pred: FloatArray) -> float:
    den = float(np.sum(y**2))
    return 1.0 - float(np.sum((y - pred) ** 2)) / den if den > 0 else float("-inf")


def _attitude_rate_check(fl: _Flight) -> FrameCheck | None:
    """``gyro_units`` / ``quat_order`` / ``attitude_frame``: the gyro against the attitude's rate (module docstring)."""
    if not (fl.has("pose", *QUAT) and fl.has("imu", "gyro_x", "gyro_y", "gyro_z")):
        return None
    tq, q = _unit_quats(*fl.clean("pose", QUAT))
    if fl.has("imu", *IMU6):  # the same cleaned columns as the other checks
        tg, x = fl.clean("imu", IMU6)
        g = x[:, 3:]
    else:
        tg, g = fl.clean("imu", ("gyro_x", "gyro_y", "gyro_z"))
    if len(tq) < 50 or len(tg) < 50:
        return None
    t0, t1 = max(int(tq[0]), int(tg[0])), min(int(tq[-1]), int(tg[-1]))
    if t1 - t0 < 2_000_000_000:
        return None
    grid = _grid(t0, t1, int(np.median(np.diff(tq))))
    if len(grid) < 50:
        return None
    dt = float(grid[1] - grid[0]) * 1e-9
    n = max(1, round(0.25 / dt))
    trim = slice(round(0.5 / dt), len(grid) - round(0.5 / dt))
    qg = _interp(tq, q, grid)
    qg = qg / np.linalg.norm(qg, axis=1, keepdims=True)
    gyro = _smooth(_interp(tg, g, grid), n)[trim]
    rate = _smooth(_body_rate(qg, dt), n)[trim]
    rate_xyzw = _smooth(_body_rate(qg[:, [3, 0, 1, 2]], dt), n)[trim]
    if len(gyro) < 20:
        return None
    flip = np.array([1.0, -1.0, -1.0])
    scores = {"as logged": (_r2(gyro, rate), rate),
              "deg": (_r2(gyro, DEG * rate), rate),
              "xyzw": (_r2(gyro, rate_xyzw), rate_xyzw),
              "flip": (_r2(gyro, rate * flip), rate)}
    asis = scores["as logged"][0]
    best = max((k for k in scores if k != "as logged"), key=lambda k: scores[k][0])
    r2, pred = scores[best]
    if not (asis < 0.5 and r2 >= 0.8 and float(np.sqrt(np.mean(pred**2))) >= 0.02):
        return None
    fit = f"R² {r2:.2f} against {asis:.2f} as logged"
    if best == "deg":
        return FrameCheck("gyro_units", "imu", f"the gyro reads 57.3 × the attitude's rate ({fit}): it looks like "
                                               f"deg/s, not rad/s")
    if best == "xyzw":
        return FrameCheck("quat_order", "pose", f"the attitude's rate matches the gyro only with the quaternion read "
                                                f"as (x, y, z, w) ({fit}): is it stored xyzw, not wxyz?")
    return FrameCheck("attitude_frame", "pose", f"the gyro matches the attitude's rate only with its y and z reversed "
                                                f"({fit}): an FLU/ENU source declared FRD/NED (the pose, e.g. an "
                                                f"ENU pose declared NED, or the imu)?")


def _still_imu(fl: _Flight) -> tuple[IntArray, FloatArray] | None:
    """Stamps and specific force (M, 3) of the IMU samples while still with a magnitude within 15 % of g."""
    if not fl.has("imu", *IMU6):
        return None
    t, x = fl.clean("imu", IMU6)
    acc = x[:, :3]
    mag = np.linalg.norm(acc, axis=1)
    still = (np.linalg.norm(x[:, 3:], axis=1) < STILL_GYRO) & (np.abs(mag - G) < 0.15 * G)
    return t[still], acc[still]


def _attitude_gravity_check(fl: _Flight) -> FrameCheck | None:
    """``attitude_gravity``: the specific force the attitude predicts while still against the IMU's."""
    if not fl.has("pose", *QUAT):
        return None
    still = _still_imu(fl)
    if still is None:
        return None
    ti, acc = still
    tq, q = _unit_quats(*fl.clean("pose", QUAT))
    if len(tq) < 2 or len(ti) < 50:
        return None
    k = np.clip(np.searchsorted(tq, ti), 1, len(tq) - 1)
    k = np.where(np.abs(tq[k - 1] - ti) < np.abs(tq[k] - ti), k - 1, k)  # the nearest pose sample
    near = np.abs(tq[k] - ti) < 100_000_000  # within 0.1 s
    if near.sum() < 50:
        return None
    qk = q[k[near]]
    pred = rotate(qk * np.array([1.0, -1.0, -1.0, -1.0]), np.tile([0.0, 0.0, -1.0], (len(qk), 1)))
    a = acc[near] / np.linalg.norm(acc[near], axis=1, keepdims=True)
    angle = float(np.degrees(np.median(np.arccos(np.clip(np.sum(a * pred, axis=1), -1.0, 1.0)))))
    if angle <= 30.0:
        return None
    return FrameCheck("attitude_gravity", "pose", f"while still, the specific force the attitude predicts is "
                                                  f"{angle:.0f}° away from the IMU's (median; ≤ 30° expected): "
                                                  f"a quaternion stored xyzw, or a pose or imu frame declared "
                                                  f"wrongly?")


def _position_frame_check(fl: _Flight, imu_ok: bool) -> FrameCheck | None:
    """``position_frame``: the pose's vertical acceleration against the IMU's (``imu_ok``: the IMU passed its own
    checks)."""
    if not (imu_ok and fl.has("pose", "z", *QUAT) and fl.has("imu", *IMU6)):
        return None
    tp, pz = fl.clean("pose", ("z", *QUAT))
    ti, x = fl.clean("imu", IMU6)
    acc = x[:, :3]
    if len(tp) < 50 or len(ti) < 50:
        return None
    t0, t1 = max(int(tp[0]), int(ti[0])), min(int(tp[-1]), int(ti[-1]))
    if t1 - t0 < 4_000_000_000:
        return None
    grid = _grid(t0, t1, int(np.median(np.diff(tp))))
    if len(grid) < 50:
        return None
    dt = float(grid[1] - grid[0]) * 1e-9
    p = _interp(tp, pz, grid)
    q = p[:, 1:] / np.linalg.norm(p[:, 1:], axis=1, keepdims=True)
    a_down = rotate(q, _interp(ti, acc, grid))[:, 2] + G
    zdd = np.gradient(np.gradient(p[:, 0], dt), dt)
    lo, hi = max(1, round(0.25 / dt)), max(2, round(1.0 / dt))
    trim = slice(round(1.0 / dt), len(grid) - round(1.0 / dt))

    def band(x: FloatArray) -> FloatArray:
        x2 = x[:, None]
        out: FloatArray = (_smooth(x2, lo) - _smooth(x2, hi))[trim, 0]
        return out

    zb, ab = band(zdd), band(a_down)
    if len(zb) < 20 or float(np.sqrt(np.mean(ab**2))) < 0.1 or float(np.std(zb)) == 0.0:
        return None
    r = float(np.corrcoef(zb, ab)[0, 1])
    if not r <= -0.6:
        return None
    return FrameCheck("position_frame", "pose", f"position z accelerates against the IMU's vertical acceleration "
                                                f"(correlation {r:+.2f}): z grows upwards — an ENU position declared "
                                                f"NED?")


def _thrust_check(fl: _Flight, nominal_mass_kg: float) -> FrameCheck | None:
    """``thrust_units``: the rotors' summed thrust against the commanded force, or while still against m̄ g."""
    thrust_ch = tuple(f"thrust_{i}" for i in range(1, 5))
    if not fl.has("actuators", *thrust_ch):
        return None
    ta, th = fl.clean("actuators", thrust_ch)
    if len(ta) < 20:
        return None
    total = th.sum(axis=1)
    weight = nominal_mass_kg * G
    hint = ""
    if fl.has("wrench_cmd", "fx", "fy", "fz"):
        tw, f = fl.clean("wrench_cmd", ("fx", "fy", "fz"))
        if len(tw) < 2:
            return None
        cmd = np.linalg.norm(_interp(tw, f, ta), axis=1)
        use = (cmd > 0.2 * weight) & (total > 0)
        if use.sum() < 20:
            return None
        ratio = float(np.median(total[use] / cmd[use]))
        if 1 / 3 <= ratio <= 3:
            return None
        against = "the commanded force"
    else:
        still = _still_imu(fl)
        if still is None or len(still[0]) < 20:
            return None
        on = _interp(ta, total[:, None], still[0])[:, 0]
        ratio = float(np.median(on)) / weight
        if ratio <= 20:
            return None
        against = f"m̄ g = {weight:.1f} N while still"
    if 0.5 < ratio / (1000.0 / G) < 2:
        hint = " — grams, not N?"
    elif 0.5 < ratio / (1.0 / G) < 2:
        hint = " — kgf, not N?"
    return FrameCheck("thrust_units", "actuators", f"the summed rotor thrust is {ratio:.3g} × {against} (median)"
                                                   f"{hint}")


def frame_checks(log: FlightLog, nominal_mass_kg: float | None = None) -> list[FrameCheck]:
    """Every unit and frame check of ``log`` that fails (see the module docstring), one stream's first, then those
    across streams. ``nominal_mass_kg``: m̄ for the hover-thrust check (default :data:`NOMINAL_MASS_KG`)."""
    own = [c for s in log.values() for c in stream_checks(s)]
    return own + _cross_checks(log, nominal_mass_kg, own)


def _cross_checks(log: FlightLog, nominal_mass_kg: float | None, own: list[FrameCheck]) -> list[FrameCheck]:
    """The checks across streams (``own``: the failed checks of the streams themselves)."""
    m = NOMINAL_MASS_KG if nominal_mass_kg is None or not np.isfinite(nominal_mass_kg) or nominal_mass_kg <= 0 \
        else float(nominal_mass_kg)
    fl = _Flight(log)
    imu_ok = not any(c.stream == "imu" for c in own)
    with np.errstate(all="ignore"):
        found = [_attitude_rate_check(fl), _attitude_gravity_check(fl), _position_frame_check(fl, imu_ok),
                 _thrust_check(fl, m)]
    return [c for c in found if c is not None]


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
    from .ulog import ulog_metadata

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
    cross = _cross_checks(log, nominal_mass_kg, own)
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
