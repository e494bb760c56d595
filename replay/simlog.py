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
``mass_truth``    total mass (vehicle + cargo), 100 Hz (at most)
``battery``       a synthetic slowly sagging 6S voltage, 10 Hz
================  ===========================================================================================
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog, LogMetadata, Provenance, Stream
from palletrone_logs.schema import STREAMS
from replay.params import Params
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


def to_flight_log(result: SimResult, params: Params, *, name: str = "", t0_ns: int = T0_NS,
                  notes: tuple[str, ...] = (), aux_rate_hz: float | None = None) -> FlightLog:
    """The canonical flight log of a simulation (see the module docstring for streams and rates).

    ``aux_rate_hz``: keep ``imu`` and ``wrench_cmd`` (what a replay needs) at the control rate and every other stream
    at this lower rate (every k-th control sample), for small files; ``None`` keeps everything at full rate.
    """
    sig = result.signal  # each signal read once: one the numba engine assembles is not kept in the result
    n = result.t.shape[0]
    rate = params.loop.rate_hz
    dt_ns = round(1e9 * params.loop.dt)
    t = t0_ns + np.arange(n, dtype=np.int64) * dt_ns
    src = f"sim:{name}"

    def every(hz: float) -> NDArray[np.int64]:
        return np.arange(0, n, max(1, round(rate / hz)), dtype=np.int64)

    # the rows of the full-rate streams: a slice (views, and one stamp array shared by the streams) or indices
    aux: slice | NDArray[np.int64] = every(aux_rate_hz) if aux_rate_hz else slice(None)
    t_aux = t[aux]
    pk = every(min(params.sensors.pose_rate_hz, aux_rate_hz or np.inf))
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
    streams = [
        _stream("imu", t, side_by_side(slice(None), sig("f_imu"), sig("gyro")), src),
        _stream("pose", t[pk], np.hstack([sig("meas_position")[pk], _quat_from_euler(sig("meas_euler")[pk])]), src),
        _stream("velocity", t[pk], sig("meas_velocity")[pk], src),
        Stream("actuators", t_aux, side_by_side(aux, sig("thrust"), sig("tilt"), sig("tilt_cmd")),
               STREAMS["actuators"].channels[:12], Provenance(src, "simulation", "header")),
        _stream("wrench_cmd", t, sig("wrench_cmd"), src),
        _stream("wrench_cmd_raw", t_aux, side_by_side(aux, sig("y_translational")[:, 6:9],
                                                      sig("y_rotational")[:, 3:6]), src),
        _stream("onboard_estimate", t_aux, side_by_side(aux, sig("e_f_hat"), sig("e_t_hat"), sig("w_hat")), src),
        _stream("reference", t_aux, side_by_side(aux, sig("reference")[:, :4]), src),
        _stream("human_wrench_truth", t_aux, truth, src),
        _stream("mass_truth", t[mk], sig("mass")[mk], src),
        _stream("battery", t[every(10.0)], (24.6 - 0.004 * result.t[every(10.0)])[:, None], src),
    ]
    return FlightLog(streams, LogMetadata(src, "simulation", f"sim:{params.profile}", notes))

