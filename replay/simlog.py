"""From a simulation to a flight log: running a scenario and turning its :class:`SimResult` into a
:class:`~palletrone_logs.FlightLog` with every canonical stream, in the project's own topic layout when written.

Streams and rates (the control loop runs at ``params.loop.rate_hz``, 1 kHz in the ``paper`` profile):

================  ===========================================================================================
``imu``           measured specific force and gyro, every control sample
``pose``          the tracking camera's (delayed, noisy) body-origin position and the IMU attitude, at its rate
``velocity``      the tracking camera's velocity, at its rate
``actuators``     actual rotor thrusts and servo angles (after the lags), ``servo_cmd_*`` the commanded angles
``wrench_cmd``    ``F_tilde, T_tilde`` sent to allocation (after DOB compensation, Eq. 4)
``wrench_cmd_raw`` ``F*, T*`` of the PID cascades (before compensation)
``onboard_estimate`` ``E_f_hat``, ``E_t_hat`` and the Eq. (8) wrench, as the on-board controller computed them
``reference``     the admittance output (world NED) and reference yaw
``human_wrench_truth`` the human force at the handle and the torque about the CoM, Eq. (2); a tether or gust is
                  not a human wrench and is not in it
``external_wrench_truth`` every other force the simulator applies (the pulley's tether, gusts: the scenario's
                  ``external`` plus the tension, world NED at the CoM) rotated into body FRD with the true attitude,
                  and its moment about the CoM (zero: these forces act at the CoM); on every simulated flight, zeros
                  when the scenario has none. Cargo is a change of mass and CoM (``mass_truth``), not in it
``mass_truth``    total mass (vehicle + cargo), 100 Hz (at most)
``battery``       a synthetic slowly sagging 6S voltage, 10 Hz
================  ===========================================================================================

What the closed loop does not model — a logger's clock, an IMU logged at a divisor of the loop rate, a pose stamped
with its capture time and received later, a burst of dropped messages — is the log-writing step's
(:class:`LogTiming`, used by the randomized flights of :mod:`replay.randomflight`); without it the log is the
loop's own clock, as above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog, LogMetadata, Provenance, Stream
from palletrone_logs.schema import STREAMS
from replay.params import Params
from replay.rotations import matrix_from_euler
from replay.scenarios import Scenario
from replay.sim import SimResult, simulate

FloatArray = NDArray[np.float64]
T0_NS = 1_700_000_000 * 1_000_000_000  # simulated flights start at 2023-11-14T22:13:20Z (any fixed epoch would do)


def run_scenario(scenario: Scenario, params: Params, *, seed: int = 0, duration: float | None = None,
                 ideal_sensors: bool = False) -> SimResult:
    """Simulate ``scenario`` closed loop with ``params`` (its own overrides are the caller's to apply)."""
    dur = scenario.duration if duration is None else duration
    n = round(dur * params.loop.rate_hz)
    t: FloatArray = np.arange(n, dtype=np.float64) * params.loop.dt
    return simulate(
        params, dur,
        human=scenario.human(t),
        cargo=scenario.cargo,
        cargo_events=scenario.cargo_events,
        external=None if scenario.external is None else scenario.external(t),
        pulley=scenario.pulley,
        seed=seed,
        ideal_sensors=ideal_sensors,
    )


def _quat_from_euler(euler: FloatArray) -> FloatArray:
    """(N, 3) roll, pitch, yaw rad (Z-Y-X) → (N, 4) (w, x, y, z) body FRD → world NED."""
    from palletrone_logs.frames import euler_zyx_to_quat

    return euler_zyx_to_quat(euler[:, 0], euler[:, 1], euler[:, 2])


def _stream(name: str, t_ns: NDArray[np.int64], data: FloatArray, topic: str) -> Stream:
    return Stream(name, t_ns, data, STREAMS[name].channels, Provenance(topic, "simulation", "header"))


def external_wrench(force_world: FloatArray, euler: FloatArray) -> FloatArray:
    """The ``external_wrench_truth`` rows of forces applied at the CoM.

    ``force_world`` (N, 3) N, world NED: the force the plant applies at the CoM apart from the human's (the
    scenario's ``external`` plus the tether's tension: the ``"external"`` signal of :class:`SimResult`);
    ``euler`` (N, 3) rad, the true attitude (roll, pitch, yaw Z-Y-X, body FRD to world NED) at the same samples.
    Returns (N, 6): the force in body FRD (N), as the plant and the IMU see it (``R^T f``), then its moment about
    the CoM (N·m), zero for a force at the CoM."""
    out = np.zeros((force_world.shape[0], 6))
    out[:, :3] = np.einsum("nji,nj->ni", matrix_from_euler(euler), force_world)  # R^T f per sample
    return out


@dataclass(frozen=True)
class LogTiming:
    """How the log departs from the control loop's own clock: what a real logger does that the simulator does not.

    ``imu_every``: the ``imu`` is logged every k-th control sample (an IMU at a divisor of the loop rate);
    ``aux_every``: ``actuators``, ``wrench_cmd_raw``, ``onboard_estimate``, ``reference`` and the wrench truths every
    k-th control sample (``None``: as ``aux_rate_hz`` says); ``wrench_cmd`` stays at the control rate.
    ``loop_jitter_ns``: (n,) int64 ns added to the stamp of each control sample (every stream logged by the loop
    shares it, so ``imu`` and ``wrench_cmd`` of one sample keep one stamp; the loop itself stays regular).
    ``pose_capture_stamps``: stamp each ``pose``/``velocity`` frame with its capture time, ``pose_capture_steps``
    control steps (the plant's pose latency) before it arrived, and give it the attitude of that time;
    :func:`receive_times` gives the arrival times (the log times). Without it a frame is stamped when it arrives,
    as :func:`to_flight_log` does without a timing. ``pose_jitter_ns``: (frames,) int64 ns added to each frame's
    stamp (one per plant pose frame). ``dropped``: ``(start_ns, end_ns)`` after ``t0_ns``, the samples of the
    streams ``dropped_streams`` whose stamps fall in ``[start, end)`` are left out (a burst of dropped messages)."""

    imu_every: int = 1
    aux_every: int | None = None
    loop_jitter_ns: NDArray[np.int64] | None = None
    pose_capture_stamps: bool = False
    pose_capture_steps: int = 0
    pose_jitter_ns: NDArray[np.int64] | None = None
    dropped: tuple[int, int] | None = None
    dropped_streams: tuple[str, ...] = ()


def receive_times(log: FlightLog, params: Params, timing: LogTiming) -> dict[str, NDArray[np.int64]]:
    """The log (arrival) times of the streams whose header stamps are not when they were received: ``pose`` and
    ``velocity`` stamped with their capture time (``timing.pose_capture_stamps``) arrive ``pose_capture_steps``
    control periods later. Each (N,) int64 ns, for :func:`palletrone_logs.writers.write_ros`'s ``log_times``."""
    if not timing.pose_capture_stamps:
        return {}
    delay = timing.pose_capture_steps * round(1e9 * params.loop.dt)
    return {name: np.asarray(log[name].t_ns) + delay for name in ("pose", "velocity") if name in log}


def to_flight_log(result: SimResult, params: Params, *, name: str = "", t0_ns: int = T0_NS,
                  notes: tuple[str, ...] = (), aux_rate_hz: float | None = None, timing: LogTiming | None = None,
                  attributes: tuple[tuple[str, str], ...] = ()) -> FlightLog:
    """The canonical flight log of a simulation (see the module docstring for streams and rates).

    ``aux_rate_hz``: keep ``imu`` and ``wrench_cmd`` (what a replay needs) at the control rate and every other stream
    at this lower rate (every k-th control sample), for small files; ``None`` keeps everything at full rate.
    ``timing``: the logger's clock, rates, pose stamps and dropped burst (:class:`LogTiming`); ``attributes``: the
    log's key/value metadata (:attr:`palletrone_logs.LogMetadata.attributes`).
    """
    sig = result.signal  # each signal read once: one the numba engine assembles is not kept in the result
    n = result.t.shape[0]
    rate = params.loop.rate_hz
    dt_ns = round(1e9 * params.loop.dt)
    t = t0_ns + np.arange(n, dtype=np.int64) * dt_ns
    src = f"sim:{name}"
    tm = timing or LogTiming()
    if tm.loop_jitter_ns is not None:
        t = t + np.asarray(tm.loop_jitter_ns, dtype=np.int64)[:n]

    def every(hz: float) -> NDArray[np.int64]:
        return np.arange(0, n, max(1, round(rate / hz)), dtype=np.int64)

    # the rows of the full-rate streams: a slice (views, and one stamp array shared by the streams) or indices
    aux: slice | NDArray[np.int64] = every(aux_rate_hz) if aux_rate_hz else slice(None)
    if tm.aux_every is not None:
        aux = np.arange(0, n, tm.aux_every, dtype=np.int64) if tm.aux_every > 1 else slice(None)
        aux_rate_hz = rate / tm.aux_every
    imu_rows: slice | NDArray[np.int64] = slice(None)
    if tm.imu_every > 1:
        imu_rows = np.arange(0, n, tm.imu_every, dtype=np.int64)
    t_aux = t[aux]
    pk = every(min(params.sensors.pose_rate_hz, aux_rate_hz or np.inf))
    t_pose, attitude_rows = t[pk], pk
    if timing is not None:  # every frame of the plant's pose, on its own stamps
        pk = every(params.sensors.pose_rate_hz)
        t_pose, attitude_rows = t[pk], pk
        if tm.pose_capture_stamps:
            attitude_rows = np.maximum(pk - tm.pose_capture_steps, 0)
            t_pose = t0_ns + (pk - tm.pose_capture_steps) * dt_ns
        if tm.pose_jitter_ns is not None:
            t_pose = t_pose + np.asarray(tm.pose_jitter_ns, dtype=np.int64)[:len(pk)]
    mk = every(min(100.0, aux_rate_hz or np.inf))
    handle = np.asarray(params.vehicle.handle, dtype=float)

    def side_by_side(rows: slice | NDArray[np.int64], *parts: FloatArray) -> FloatArray:
        """``parts`` (n, k_i) at ``rows`` (``aux``), side by side in one new array: no whole-flight temporaries."""
        out = np.empty((len(t[rows]), sum(p.shape[1] for p in parts)))
        j = 0
        for p in parts:
            out[:, j:j + p.shape[1]] = p[rows]
            j += p.shape[1]
        return out

    h = sig("human")
    torque_com = h[:, 3:] + np.cross(handle - sig("com"), h[:, :3])  # Eq. (2): E_t = H_t + (p_h - p_c) x H_f
    truth = side_by_side(aux, h[:, :3], torque_com)
    del h, torque_com
    external = external_wrench(sig("external")[aux], sig("euler")[aux])
    streams = [
        _stream("imu", t[imu_rows], side_by_side(imu_rows, sig("f_imu"), sig("gyro")), src),
        _stream("pose", t_pose,
                np.hstack([sig("meas_position")[pk], _quat_from_euler(sig("meas_euler")[attitude_rows])]), src),
        _stream("velocity", t_pose, sig("meas_velocity")[pk], src),
        Stream("actuators", t_aux, side_by_side(aux, sig("thrust"), sig("tilt"), sig("tilt_cmd")),
               STREAMS["actuators"].channels[:12], Provenance(src, "simulation", "header")),
        _stream("wrench_cmd", t, sig("wrench_cmd"), src),
        _stream("wrench_cmd_raw", t_aux, side_by_side(aux, sig("y_translational")[:, 6:9],
                                                      sig("y_rotational")[:, 3:6]), src),
        _stream("onboard_estimate", t_aux, side_by_side(aux, sig("e_f_hat"), sig("e_t_hat"), sig("w_hat")), src),
        _stream("reference", t_aux, side_by_side(aux, sig("reference")[:, :4]), src),
        _stream("human_wrench_truth", t_aux, truth, src),
        _stream("external_wrench_truth", t_aux, external, src),
        _stream("mass_truth", t[mk], sig("mass")[mk], src),
        _stream("battery", t[every(10.0)], (24.6 - 0.004 * result.t[every(10.0)])[:, None], src),
    ]
    if tm.dropped is not None:
        streams = [_drop(s, t0_ns + tm.dropped[0], t0_ns + tm.dropped[1]) if s.name in tm.dropped_streams else s
                   for s in streams]
    return FlightLog(streams, LogMetadata(src, "simulation", f"sim:{params.profile}", notes, attributes))


def _drop(s: Stream, start_ns: int, end_ns: int) -> Stream:
    """``s`` without its samples stamped in ``[start_ns, end_ns)``."""
    keep = (s.t_ns < start_ns) | (s.t_ns >= end_ns)
    return Stream(s.name, s.t_ns[keep], s.data[keep], s.channels, s.provenance)

