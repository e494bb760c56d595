"""The canonical streams and channels (the names other parts and users rely on).

Every stream is a table: ``t_ns`` (int64 ns) and float64 channels in SI units, world NED / body FRD.
A stream may hold a subset of its known channels, but only whole *groups* (e.g. all of ``accel_x accel_y accel_z``)
and always in the order below.

Truth streams (simulated logs only; for scoring, never an input of an analysis):

* ``human_wrench_truth`` — the person's wrench: ``fx fy fz`` N applied at the handle, ``tx ty tz`` N·m about the CoM
  (Eq. 2: the person's own torque plus the handle arm's moment), body FRD.
* ``external_wrench_truth`` — every other force the simulator applies to the vehicle: the pulley's tether, gusts, any
  force of a scenario that does not act at the handle. ``fx fy fz`` N (the force, wherever it acts), ``tx ty tz`` N·m
  its moment about the CoM, body FRD. Cargo is *not* in it: loading cargo is a change of the mass and the CoM (its
  weight and inertia follow from them; ``mass_truth`` is its truth), identified as such, not a disturbance. Written
  on every simulated flight, all zeros when the scenario applies no such force, so that "no disturbance" can be
  checked; a log without the stream (a real flight) has no such truth.
* ``mass_truth`` — the total mass (vehicle + cargo), kg.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from .errors import SchemaError

ResampleMethod = Literal["linear", "hold", "nlerp"]


@dataclass(frozen=True)
class StreamSpec:
    """What a canonical stream holds.

    ``groups`` lists channel groups in canonical order; ``required`` names the groups a stream must have.
    ``resample`` is the method :meth:`FlightLog.to_frame` uses: ``linear`` interpolation for continuous signals,
    ``hold`` (previous sample, zero-order hold) for commands and step-like signals, ``nlerp`` for ``pose``
    (position linear, quaternion normalised linear interpolation on the shorter arc).
    """

    name: str
    groups: tuple[tuple[str, ...], ...]
    required: tuple[int, ...]
    resample: ResampleMethod
    unit: str
    frame: str

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(c for g in self.groups for c in g)


def _xyz(prefix: str) -> tuple[str, str, str]:
    return (f"{prefix}x", f"{prefix}y", f"{prefix}z")


STREAMS: dict[str, StreamSpec] = {
    s.name: s
    for s in (
        StreamSpec("imu", (_xyz("accel_"), _xyz("gyro_")), (), "linear",
                   "specific force m/s², rate rad/s", "body FRD"),
        StreamSpec("pose", (("x", "y", "z"), ("qw", "qx", "qy", "qz")), (0,), "nlerp",
                   "m; quaternion body→world", "world NED"),
        StreamSpec("velocity", (("vx", "vy", "vz"),), (0,), "linear", "m/s", "world NED"),
        StreamSpec("actuators",
                   (tuple(f"thrust_{i}" for i in range(1, 5)), tuple(f"servo_{i}" for i in range(1, 5)),
                    tuple(f"servo_cmd_{i}" for i in range(1, 5)), tuple(f"pwm_{i}" for i in range(1, 9))),
                   (), "linear", "N, rad, µs", "per rotor"),
        StreamSpec("wrench_cmd", (_xyz("f"), _xyz("t")), (0, 1), "hold", "N, N·m", "body FRD"),
        StreamSpec("wrench_cmd_raw", (_xyz("f"), _xyz("t")), (0, 1), "hold", "N, N·m", "body FRD"),
        StreamSpec("onboard_estimate",
                   (("dob_fx", "dob_fy", "dob_fz"), ("dob_tx", "dob_ty", "dob_tz"),
                    ("human_fx", "human_fy", "human_fz", "human_tz")),
                   (), "linear", "N, N·m", "body FRD"),
        StreamSpec("reference", (("x", "y", "z"), ("yaw",)), (), "hold", "m, rad", "world NED"),
        StreamSpec("human_wrench_truth", (_xyz("f"), _xyz("t")), (0,), "linear",
                   "N at the handle, N·m about the CoM", "body FRD"),
        StreamSpec("external_wrench_truth", (_xyz("f"), _xyz("t")), (0,), "linear",
                   "N, N·m about the CoM", "body FRD"),
        StreamSpec("mass_truth", (("mass",),), (0,), "hold", "kg", "-"),
        StreamSpec("battery", (("voltage",),), (0,), "linear", "V", "-"),
    )
}


def check_channels(stream: str, channels: tuple[str, ...]) -> None:
    """Raise :class:`SchemaError` unless ``channels`` is a valid, ordered, group-complete subset for ``stream``."""
    spec = STREAMS.get(stream)
    if spec is None:
        raise SchemaError(f"unknown stream {stream!r}; known: {', '.join(STREAMS)}")
    present = [g for g in spec.groups if g[0] in channels]
    expected = tuple(c for g in present for c in g)
    if channels != expected:
        raise SchemaError(
            f"stream {stream!r}: channels {list(channels)} are not whole groups in canonical order "
            f"(groups: {[list(g) for g in spec.groups]})"
        )
    if not channels:
        raise SchemaError(f"stream {stream!r} has no channels")
    for gi in spec.required:
        if spec.groups[gi][0] not in channels:
            raise SchemaError(f"stream {stream!r} lacks required channels {list(spec.groups[gi])}")
