"""The unit and frame checks across streams (:func:`cross_checks`): the gyro against the attitude's rate, gravity
against the attitude, the pose's vertical acceleration against the IMU's, the rotors' thrust against the weight —
each a :class:`FrameCheck` when it fails. What each check computes, and its thresholds, is in
:mod:`palletrone_logs.quality`, which runs them (:func:`~palletrone_logs.quality.frame_checks`) with the checks of
each stream alone."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .frames import quat_mul, rotate
from .model import FlightLog, Stream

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


def cross_checks(log: FlightLog, nominal_mass_kg: float | None, own: list[FrameCheck]) -> list[FrameCheck]:
    """The checks across streams (``own``: the failed checks of the streams themselves)."""
    m = NOMINAL_MASS_KG if nominal_mass_kg is None or not np.isfinite(nominal_mass_kg) or nominal_mass_kg <= 0 \
        else float(nominal_mass_kg)
    fl = _Flight(log)
    imu_ok = not any(c.stream == "imu" for c in own)
    with np.errstate(all="ignore"):
        found = [_attitude_rate_check(fl), _attitude_gravity_check(fl), _position_frame_check(fl, imu_ok),
                 _thrust_check(fl, m)]
    return [c for c in found if c is not None]
