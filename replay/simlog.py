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
    s = result.signals
    n = result.t.shape[0]
    rate = params.loop.rate_hz
    dt_ns = round(1e9 * params.loop.dt)
    t = t0_ns + np.arange(n, dtype=np.int64) * dt_ns
    src = f"sim:{name}"

    def every(hz: float) -> NDArray[np.int64]:
        return np.arange(0, n, max(1, round(rate / hz)), dtype=np.int64)

    aux = every(aux_rate_hz) if aux_rate_hz else np.arange(n, dtype=np.int64)
    pk = every(min(params.sensors.pose_rate_hz, aux_rate_hz or np.inf))
    mk = every(min(100.0, aux_rate_hz or np.inf))
    handle = np.asarray(params.vehicle.handle, dtype=float)
    h = s["human"]
    torque_com = h[:, 3:] + np.cross(handle - s["com"], h[:, :3])  # Eq. (2): E_t = H_t + (p_h - p_c) x H_f
    streams = [
        _stream("imu", t, np.hstack([s["f_imu"], s["gyro"]]), src),
        _stream("pose", t[pk], np.hstack([s["meas_position"][pk], _quat_from_euler(s["meas_euler"][pk])]), src),
        _stream("velocity", t[pk], s["meas_velocity"][pk], src),
        Stream("actuators", t[aux], np.hstack([s["thrust"], s["tilt"], s["tilt_cmd"]])[aux],
               STREAMS["actuators"].channels[:12], Provenance(src, "simulation", "header")),
        _stream("wrench_cmd", t, s["wrench_cmd"], src),
        _stream("wrench_cmd_raw", t[aux], np.hstack([s["y_translational"][:, 6:9], s["y_rotational"][:, 3:6]])[aux],
                src),
        _stream("onboard_estimate", t[aux], np.hstack([s["e_f_hat"], s["e_t_hat"], s["w_hat"]])[aux], src),
        _stream("reference", t[aux], s["reference"][aux, :4], src),
        _stream("human_wrench_truth", t[aux], np.hstack([h[:, :3], torque_com])[aux], src),
        _stream("mass_truth", t[mk], s["mass"][mk], src),
        _stream("battery", t[every(10.0)], (24.6 - 0.004 * result.t[every(10.0)])[:, None], src),
    ]
    return FlightLog(streams, LogMetadata(src, "simulation", f"sim:{params.profile}", notes))

