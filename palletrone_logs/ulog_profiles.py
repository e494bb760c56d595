"""The ULog profiles: which PX4 topics and fields give each channel group (:data:`GROUPS`, the table of
:mod:`palletrone_logs.ulog`'s docstring, shared by the reader and by our writer, :mod:`palletrone_logs.ulog_writer`),
and the names of the topics, fields and info messages our writer adds."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .schema import STREAMS

ULOG_MAGIC = b"ULog\x01\x12\x35"
LAB_TOPICS = ("thrust_command", "servo_command", "servo_angle", "wrench_command", "torque_dhat")
OWN_PREFIX = "palletrone_"  # topics our writer adds for the channels PX4 and the lab firmware have no topic for
NS_FIELD = "palletrone_ns"  # uint16, the sub-microsecond remainder of t_ns (our writer's, when the source had one)
ATTRIBUTES_INFO = "palletrone_attributes"  # info-multiple message: the JSON list of a log's own attributes
GPS_TOPICS = ("vehicle_gps_position", "sensor_gps")
CLOCK_TOPIC = "palletrone_clock"  # our writer's: a sample at each parameter change and dropout (see ulog_writer)


@dataclass(frozen=True)
class Candidate:
    """One way to get a channel group: a topic and, per channel, the field names tried in order (old and new)."""

    topic: str
    fields: dict[str, tuple[str, ...]]
    own: bool = False  # a palletrone_* topic (px4-palletrone only)


def _arr(base: str, channels: Iterable[str], *alias: str) -> dict[str, tuple[str, ...]]:
    return {c: (f"{base}[{i}]", *(f"{a}[{i}]" for a in alias)) for i, c in enumerate(channels)}


def _same(channels: Iterable[str], *alias_prefix: str) -> dict[str, tuple[str, ...]]:
    return {c: (c, *(f"{p}{c}" for p in alias_prefix)) for c in channels}


def _own(stream: str, group: tuple[str, ...]) -> Candidate:
    return Candidate(f"{OWN_PREFIX}{stream}", {c: (c,) for c in group}, own=True)


_Q = ("qw", "qx", "qy", "qz")
_XYZ = ("x", "y", "z")
_V = ("vx", "vy", "vz")


def _groups() -> dict[str, list[list[Candidate]]]:
    """stream → per channel group (canonical order), the candidates in order. The first is what the writer uses."""
    g: dict[str, list[list[Candidate]]] = {}
    for name, spec in STREAMS.items():
        g[name] = [[_own(name, grp)] for grp in spec.groups]
    imu = STREAMS["imu"].groups
    g["imu"] = [[Candidate("sensor_combined", _arr("accelerometer_m_s2", imu[0]))],
                [Candidate("sensor_combined", _arr("gyro_rad", imu[1], "gyro_rad_s"))]]
    g["pose"] = [
        [Candidate("vehicle_local_position", _same(_XYZ)),
         Candidate("vehicle_odometry", {c: (f"position[{i}]", c) for i, c in enumerate(_XYZ)}),
         Candidate("control_state", {c: (f"{c}_pos",) for c in _XYZ})],
        [Candidate("vehicle_attitude", _arr("q", _Q)), Candidate("vehicle_odometry", _arr("q", _Q)),
         Candidate("control_state", _arr("q", _Q))],
    ]
    g["velocity"] = [[_own("velocity", _V), Candidate("vehicle_local_position", _same(_V)),
                      Candidate("vehicle_odometry", {c: (f"velocity[{i}]", c) for i, c in enumerate(_V)})]]
    act = STREAMS["actuators"].groups
    g["actuators"] = [[Candidate("thrust_command", _arr("thrust_command", act[0]))],
                      [Candidate("servo_angle", _arr("servo_angle", act[1]))],
                      [Candidate("servo_command", _arr("servo_command", act[2]))],
                      [Candidate("actuator_outputs", _arr("output", act[3]))]]
    g["battery"] = [[Candidate("battery_status", {"voltage": ("voltage_v", "voltage_filtered_v")})]]
    g["wrench_cmd"] = [[Candidate("wrench_command", {"fx": ("fx_d",), "fy": ("fy_d",), "fz": ("fz_d",)})],
                       [Candidate("wrench_command", {"tx": ("tr_d",), "ty": ("tp_d",), "tz": ("ty_d",)})]]
    est = STREAMS["onboard_estimate"].groups
    g["onboard_estimate"] = [[_own("onboard_estimate", est[0])],
                             [Candidate("torque_dhat", _arr("xyz", est[1]))],
                             [_own("onboard_estimate", est[2])]]
    return g


GROUPS: dict[str, list[list[Candidate]]] = _groups()
"""stream → channel group → candidate topics (module docstring); ``own`` and lab topics only in px4-palletrone."""


def _lab_candidate(c: Candidate) -> bool:
    return c.own or c.topic in LAB_TOPICS


def profile_topics(profile: str) -> list[str]:
    """The topic names a profile reads (instance 0 of each)."""
    out: list[str] = []
    for groups in GROUPS.values():
        for cands in groups:
            for c in cands:
                if (profile == "px4-palletrone" or not _lab_candidate(c)) and c.topic not in out:
                    out.append(c.topic)
    return out
