"""Open-loop replay of the on-board estimators over a recorded flight (vectorized): the replay itself
(:func:`replay_flight`, run once per flight by :attr:`replay.flight.FlightAnalysis.replay`; the entry point is
:func:`replay.estimate.estimate`), its result (:class:`EstimateResult`) and the applied wrench it reads
(:func:`applied_wrench`). It names :class:`~replay.flight.FlightAnalysis` for type checking only: the analysis of a
flight runs it, it does not build one.

From the recorded ``imu`` and the applied wrench, the same blocks the controller runs (``TranslationalDob``,
``RotationalDob``, :func:`phri_wrench`, ``AdmittanceBlock``) are run over the whole flight with their vectorized
``run`` — the implementation the simulator steps through, so a simulated log replays to its own on-board numbers.

The applied wrench comes from, in order of preference:

* ``wrench_cmd`` (the wrench sent to allocation): through inverse and forward allocation (saturation included),
  delayed by one sample as the on-board DOB sees it, the first sample being :func:`nominal_applied_wrench`;
* ``actuators`` (measured ``thrust_*``, ``servo_*``): through the forward allocation, at the same sample.

Both are resampled onto the IMU's stamps by zero-order hold when their stamps differ. Every block is discretized at
the flight's own rate, not the profile's ``loop.rate_hz`` (:mod:`replay.flight`: the clock rule, the one cleaning).
The admittance is rotated by the yaw of ``pose`` (held onto the IMU stamps; 0 without pose) and starts from the
first ``reference`` sample (else the first pose, else the origin).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from palletrone_logs import FlightLog, Stream
from palletrone_logs.frames import quat_to_yaw
from replay.blocks.admittance import AdmittanceBlock
from replay.blocks.allocation import Allocator
from replay.blocks.dob import RotationalDob, TranslationalDob
from replay.blocks.wrench import phri_wrench
from replay.clock import GAP_FACTOR
from replay.controller import nominal_applied_wrench
from replay.errors import MissingStreamError
from replay.params import Params

if TYPE_CHECKING:
    from replay.flight import FlightAnalysis

FloatArray = NDArray[np.float64]
DOB_CHANNELS = ("dob_fx", "dob_fy", "dob_fz", "dob_tx", "dob_ty", "dob_tz")
HUMAN_CHANNELS = ("human_fx", "human_fy", "human_fz", "human_tz")
REF_CHANNELS = ("ref_x", "ref_y", "ref_z", "ref_yaw")
COLUMNS = ("t_ns", *DOB_CHANNELS, *HUMAN_CHANNELS, *REF_CHANNELS)
BLOCK_ROWS = 8192  # samples per piece of the replay (measured: 8192 -> 0.28 s, 32768 -> 0.31 s, whole -> 0.37 s)
INPUT_STREAMS = ("imu", "wrench_cmd", "actuators", "pose")
"""What the replay reads (cleaned once by :func:`replay.flight.clean`: NaN/inf held, stamps not later than an earlier
one dropped, each with a warning)."""


@dataclass
class EstimateResult:
    """``table``: columns :data:`COLUMNS` (body FRD, N and N·m; reference world NED, m and rad), one row per IMU
    sample. ``wrench_source``: ``"wrench_cmd"`` or ``"actuators"``. ``deviation``: per channel, how far the replay
    is from the log's ``onboard_estimate`` / ``reference`` (``max_abs``, ``max_rel`` = max |d| / max |on-board|)."""

    table: pd.DataFrame
    wrench_source: str
    deviation: dict[str, dict[str, float]] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    values: FloatArray | None = field(default=None, repr=False)  # (N, 14) the table's columns after t_ns (read-only)
    seconds: float = 0.0  # wall time of the replay (the applied wrench included)

    def columns(self, *names: str) -> FloatArray:
        """Replayed channels ``names`` (of :data:`COLUMNS` after ``t_ns``) as an (N, k) array: a view of the table's
        own block when they are adjacent (no copy), else a copy."""
        idx = [COLUMNS.index(n) - 1 for n in names]
        if self.values is not None and idx == list(range(idx[0], idx[0] + len(idx))):
            return self.values[:, idx[0] : idx[0] + len(idx)]
        return np.asarray(self.table[list(names)].to_numpy(dtype=float))

    @property
    def max_rel_deviation(self) -> float | None:
        vals = [d["max_rel"] for k, d in self.deviation.items() if not k.startswith("ref_")]
        return max(vals) if vals else None


def hold(src_t: NDArray[np.int64], values: FloatArray, t: NDArray[np.int64]) -> FloatArray:
    """Zero-order hold of ``values`` (M, k) stamped ``src_t`` (M,) ns onto ``t`` (N,) ns (first value before the
    first stamp). Identity when the stamps are the same."""
    if src_t.shape == t.shape and np.array_equal(src_t, t):
        return np.asarray(values, dtype=float)
    idx = np.clip(np.searchsorted(src_t, t, side="right") - 1, 0, len(src_t) - 1)
    return np.asarray(values, dtype=float)[idx]


def _shift_down(a: FloatArray, first: FloatArray) -> FloatArray:
    """``a`` (N, k) with every row moved one down and ``first`` (k,) in row 0, in place and in pieces (numpy
    would copy a whole overlapping source first); returns ``a``."""
    for end in range(len(a), 1, -BLOCK_ROWS):  # from the end: each piece's source is read before it is overwritten
        start = max(1, end - BLOCK_ROWS)
        a[start:end] = a[start - 1 : end - 1]
    if len(a):
        a[0] = first
    return a


def applied_wrench(log: FlightLog, params: Params, t: NDArray[np.int64]) -> tuple[FloatArray, str]:
    """The wrench (N, 6) N, N·m body FRD that acted at each stamp of ``t``, and which stream it came from."""
    alloc = Allocator.from_geometry(params.vehicle.rotors)
    if "wrench_cmd" in log:
        wc = log["wrench_cmd"]
        applied = alloc.applied_wrench(wc.columns("fx", "fy", "fz", "tx", "ty", "tz"))  # inverse, then forward
        # the DOB sees sample k-1 (the first: nominal); shifted in place, the same (column-major) array as before
        prev = _shift_down(applied, nominal_applied_wrench(params))
        return hold(np.asarray(wc.t_ns), prev, t), "wrench_cmd"
    if "actuators" in log and log["actuators"].has("thrust_1", "servo_1"):
        act = log["actuators"]
        thrust = act.columns(*(f"thrust_{i}" for i in range(1, 5)))
        servo = act.columns(*(f"servo_{i}" for i in range(1, 5)))
        return hold(np.asarray(act.t_ns), alloc.forward(thrust, servo), t), "actuators"
    raise MissingStreamError(f"{log.metadata.source_file}: needs 'wrench_cmd' or 'actuators' (thrust and servo) to "
                             f"know the applied wrench; the log has {list(log)}")


ONBOARD_LIMIT = "the replay cannot reproduce the on-board estimate"
"""The words every warning of :func:`onboard_limits` carries."""
DIVISOR_RATIO = 1.5
"""A ``wrench_cmd`` (the controller's own stream, one sample per control step) this many times faster than the
``imu``, or more, says the IMU was logged at a divisor of the loop rate."""


def _median_dt_ns(s: Stream) -> float | None:
    """The median positive interval (ns) of the stream's stamps, ``None`` with fewer than three samples."""
    t = np.asarray(s.t_ns, dtype=np.int64)
    if len(t) < 3:
        return None
    d = np.diff(t)
    d = d[d > 0]
    return float(np.median(d)) if len(d) else None


def onboard_limits(log: FlightLog) -> list[str]:
    """Why the replay of ``log`` cannot match the vehicle's own ``onboard_estimate`` to rounding (one warning each,
    :data:`ONBOARD_LIMIT` in every one), from the stamps alone:

    * the ``imu`` logged at a divisor of the controller's rate (``wrench_cmd``, one sample per control step, at
      least :data:`DIVISOR_RATIO` × as fast): the controller stepped its DOBs (Fig. 3, Eq. 7) on every IMU sample it
      read, the replay can step them only on the logged ones, at the logged rate — the same filters at a lower rate,
      not the vehicle's numbers;
    * a gap in the ``imu`` (a logger stall, :data:`replay.flight.GAP_FACTOR` median intervals or more): the
      controller kept stepping through it; the replay steps it as one sample, and differs from the on-board
      estimate from the gap on until its filters forget it (a few time constants of Q).

    A warning, not an error: the replay's DOB is still the paper's at the flight's rate; what no replay can give on
    such a flight is the vehicle's own on-board numbers (compare the log's ``onboard_estimate`` to it only before the
    first gap, and only when the IMU is at the loop rate)."""
    out: list[str] = []
    if "imu" not in log:
        return out
    imu_dt = _median_dt_ns(log["imu"])
    cmd_dt = _median_dt_ns(log["wrench_cmd"]) if "wrench_cmd" in log else None
    if imu_dt is not None and cmd_dt is not None and imu_dt >= DIVISOR_RATIO * cmd_dt:
        r = imu_dt / cmd_dt
        share = f"1/{round(r)}" if abs(r - round(r)) < 0.05 else f"{1 / r:.3g}"
        out.append(f"imu logged at {share} of the controller's rate ({1e9 / imu_dt:.4g} Hz, wrench_cmd "
                   f"at {1e9 / cmd_dt:.4g} Hz): {ONBOARD_LIMIT} (the controller stepped its DOBs on every IMU sample, "
                   f"the replay steps them on the logged ones, at the logged rate)")
    if imu_dt is not None:
        t = np.asarray(log["imu"].t_ns, dtype=np.int64)
        d = np.diff(t)
        gaps = np.flatnonzero(d > GAP_FACTOR * imu_dt)
        if len(gaps):
            first = (int(t[gaps[0]]) - int(t[0])) * 1e-9
            out.append(f"imu has {len(gaps)} gap(s) (a logger stall: the first {d[gaps[0]] * 1e-9:.3f} s long, "
                       f"{first:.3f} s after the start): {ONBOARD_LIMIT} from {first:.3f} s on (the controller kept "
                       f"stepping through the gap, the replay steps it as one sample)")
    return out


def replay_flight(flight: FlightAnalysis, *, compare: bool = True) -> EstimateResult:
    """The replay itself (see :func:`replay.estimate.estimate`); :attr:`FlightAnalysis.replay` calls it once per
    flight."""
    t0 = time.perf_counter()
    log = flight.log
    warnings = [*flight.warnings, *onboard_limits(flight.raw)]
    imu = flight.imu
    t = flight.t_ns
    params = flight.params
    w, source = flight.applied
    if "pose" in log and log["pose"].has("qw"):
        pose = log["pose"]
        yaw = hold(np.asarray(pose.t_ns), quat_to_yaw(pose.columns("qw", "qx", "qy", "qz"))[:, None], t)[:, 0]
    else:
        yaw = np.zeros(len(t))
        warnings.append("no pose attitude: the admittance reference is not rotated by yaw")
    tdob, rdob = TranslationalDob.from_params(params), RotationalDob.from_params(params)
    adm = AdmittanceBlock.from_params(params)
    z_t, z_r, z_a = tdob.initial_state(), rdob.initial_state(), adm.initial_state(_origin(log))
    accel = [imu.channels.index(c) for c in ("accel_x", "accel_y", "accel_z")]
    gyro = [imu.channels.index(c) for c in ("gyro_x", "gyro_y", "gyro_z")]
    out = np.empty((len(t), len(COLUMNS) - 1))
    # the blocks run over the flight in pieces, their states carried from one to the next: the same recursions
    # (equal to rounding), with temporaries that stay in the cache instead of ~250 MB of them on a 10-minute flight
    for a in range(0, len(t), BLOCK_ROWS):
        b = min(len(t), a + BLOCK_ROWS)
        data = imu.data[a:b]
        e_f, z_t = tdob.run_with_state(TranslationalDob.inputs(data[:, accel], w[a:b, :3]), z_t)  # Fig. 3a, Eq. 7
        e_t, z_r = rdob.run_with_state(RotationalDob.inputs(data[:, gyro], w[a:b, 3:]), z_r)  # Fig. 3(b)
        w_hat = phri_wrench(e_f, e_t, params.nominal.handle_arm)  # Eq. (8)
        y, z_a = adm.run_with_state(np.column_stack([w_hat, yaw[a:b]]), z_a)  # Eq. (5)-(6)
        out[a:b, 0:3], out[a:b, 3:6], out[a:b, 6:10], out[a:b, 10:14] = e_f, e_t, w_hat, y[:, :4]
    out.flags.writeable = False  # shared by every analysis of the flight (views of it, not copies)
    table = pd.DataFrame(out, columns=list(COLUMNS[1:]), copy=False)  # wraps ``out`` (no copy of 67 MB)
    table.insert(0, "t_ns", t)
    result = EstimateResult(table, source, warnings=warnings, values=out, seconds=time.perf_counter() - t0)
    if compare:
        result.deviation = deviation(log, table)
    return result


def _origin(log: FlightLog) -> FloatArray:
    if "reference" in log and log["reference"].has("x", "yaw") and len(log["reference"]):
        return np.asarray(log["reference"].columns("x", "y", "z", "yaw")[0], dtype=float)
    if "pose" in log and log["pose"].has("qw") and len(log["pose"]):
        p = log["pose"]
        yaw = quat_to_yaw(p.columns("qw", "qx", "qy", "qz")[:1])[0]
        return np.array([*p.columns("x", "y", "z")[0], yaw])
    return np.zeros(4)


def deviation(log: FlightLog, table: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Per channel: the replay's deviation from the log's own ``onboard_estimate`` and ``reference``."""
    out: dict[str, dict[str, float]] = {}
    t = table["t_ns"].to_numpy()
    pairs: list[tuple[str, str, str]] = []
    if "onboard_estimate" in log:
        pairs += [("onboard_estimate", c, c) for c in (*DOB_CHANNELS, *HUMAN_CHANNELS)]
    if "reference" in log:
        pairs += [("reference", c, f"ref_{c}") for c in ("x", "y", "z", "yaw")]
    matched: dict[str, tuple[NDArray[np.int64], NDArray[np.bool_]]] = {}
    for stream, ch, col in pairs:
        s = log[stream]
        if ch not in s.channels or len(s) == 0:
            continue
        st = np.asarray(s.t_ns)
        if stream not in matched:  # once per stream: where its stamps sit among the replay's
            if st.shape == t.shape and np.array_equal(st, t):
                matched[stream] = (np.arange(len(t)), np.ones(len(t), dtype=bool))
            else:
                ix = np.clip(np.searchsorted(t, st), 0, len(t) - 1)
                matched[stream] = (ix, t[ix] == st)
        idx, same = matched[stream]
        if same.any():  # compare at the on-board samples themselves (a log may keep them at a lower rate)
            onboard = s[ch][same]
            d = table[col].to_numpy()[idx[same]] - onboard
        else:  # other clocks: hold the on-board values onto the replay's stamps
            onboard = hold(st, s[ch][:, None], t)[:, 0]
            d = table[col].to_numpy() - onboard
        fin = np.isfinite(d)
        if not fin.any():
            continue
        scale = float(np.max(np.abs(onboard[fin]))) or 1.0
        out[col] = {"max_abs": float(np.max(np.abs(d[fin]))), "max_rel": float(np.max(np.abs(d[fin])) / scale),
                    "rms": float(np.sqrt(np.mean(d[fin] ** 2)))}
    return out
