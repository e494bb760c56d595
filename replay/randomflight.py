"""Randomized flights (issue 16, section 2): a flight drawn from documented ranges, simulated and written as a log.

``draw(seed)`` gives a :class:`FlightSpec` — every draw of the flight, nothing else needed to re-create it;
``simulate_random(seed)`` runs it through the one closed loop (:func:`replay.sim.simulate`, numba) and turns the
result into a :class:`~palletrone_logs.FlightLog` (:func:`replay.simlog.to_flight_log` with a
:class:`~replay.simlog.LogTiming` for what the loop does not model); ``write_random(seed, out)`` writes it, with a
topic map beside it in the generic layout. ``palletrone-replay simulate random --seed N -o FILE`` is the command.

The spec is in the log's metadata (attribute :data:`SPEC_KEY`, JSON: :meth:`FlightSpec.to_json` /
:meth:`FlightSpec.from_json`) with the truth streams (``human_wrench_truth``, ``external_wrench_truth``,
``mass_truth``), **for scoring only**: the true cargo event times, the mass and CoM of every segment, the plant's
lags. No analysis reads it (``tests/ident/test_truth_wall.py``). The plant's values are the simulated vehicle's
(``vehicle.*``, ``sensors.*`` of the parameters); the nominal model the controller and the analysis use stays the
profile's (the paper's) — that is the point.

The ranges (the draw's order; ``U(a, b)`` uniform, ``logU`` uniform in the logarithm, "one of" equally likely):

======================  ==========================================================================================
what                    range
======================  ==========================================================================================
duration                U(20, 60) s (``duration=`` / ``--duration`` overrides it; every other draw is the same)
loop rate               one of 200, 250, 400, 500, 1000 Hz (``loop.rate_hz`` of the simulated controller)
IMU                     every sample (p = 0.5), else every d-th, d one of the divisors 2, 4, 5 of the loop rate
                        that leave >= 100 Hz (an IMU at a divisor: the log's, the controller steps every sample)
other loop streams      one of the loop rate, the IMU's (which may be the loop's) and ~100 Hz (every
                        round(loop / 100)-th sample: 125 Hz at 250 Hz), for ``actuators``, ``wrench_cmd_raw``,
                        ``onboard_estimate``, ``reference`` and the wrench truths; ``wrench_cmd`` at the loop rate,
                        ``mass_truth`` at most ~100 Hz, ``battery`` 10 Hz
pose (and velocity)     one of the rates loop / k in [50, 200] Hz (frames of the plant), latency one of the
                        multiples of the frame period in [5, 30] ms (the plant delays whole frames); stamped with
                        the capture time, logged (received) a latency later
timing jitter           U(0, 0.2): every stamp of the loop is its tick plus U(-j/2, j/2) periods, so an interval
                        is within ±j of the period (std j / sqrt 6); the pose's the same of its frame period
                        (the loop itself is regular: the plant cannot step irregularly)
dropped burst           p = 0.5: U(0.1, 1.0) s starting at U(0.2, 0.8) of the flight, of the pose and velocity
                        (tracking lost, p = 0.5) or of every stream the vehicle logs (a logger stall); never of
                        the truth streams
vehicle mass            U(0.9, 1.5) × the nominal mass (``nominal.mass``)
vehicle CoM             a uniform direction × U(0, 0.03) m from the body origin (|offset| <= 3 cm)
vehicle inertia         each axis U(0.7, 1.3) × the nominal inertia
actuator lags           motor and servo time constants each U(0, 0.06) s
sensor noise            each of accel, gyro, attitude, position, velocity std logU(0.5, 3) × the profile's
sensor bias             accel and gyro bias vectors each logU(0.5, 3) × the profile's
cargo on board          p = 0.25 from the start (as a load below)
layout                  the project's topics (NED/FRD, p = 0.5) or generic ROS 2 types under other names in
                        ENU/FLU (``sensor_msgs/Imu``, ``geometry_msgs/PoseStamped``, ``TwistStamped``,
                        ``WrenchStamped``, ``std_msgs/Float64``, ``sensor_msgs/BatteryState``; :data:`GENERIC_TOPICS`)
                        under a namespace, one of "", "/cart", "/uav0", "/robot"; a topic map beside the log
container               one of MCAP, rosbag2 sqlite3, ROS 1 (a ``-o`` suffix or ``--format`` decides when given)
first quiet stretch     p = 0.8: U(1, 4) s of hover first, else U(0, 0.3) s (none)
between events          p = 0.7: a quiet stretch U(0.5, 4) s, else none: U(-0.5, 0.2) s (overlapping the last)
event kind              push 0.40, yaw twist 0.12, steady pull 0.12, gust 0.16, cargo 0.20 (a load when none is
                        on board, else an unload; a push instead when the last cargo event is < 3 s before, or
                        when fewer than 3 s of flight would remain after it)
push                    at the handle, body FRD: one axis (p = 0.6): x U(5, 15) N, y or z U(5, 12) N; or 2-3 axes
                        combined (xy, xz, yz, xyz) U(3, 7) N each; random signs; held U(0.8, 3) s. (The paper's
                        pushes are 15 N; at the handle, 0.55 m from the CoM, 18 N lifting the handle or 20 N
                        sideways exceeds the rotors' or the servos' authority and the simulated vehicle flips)
yaw twist               at the handle: U(1, 3) N·m about body z (the paper's 3 N·m), random sign, held U(0.8, 2.5) s
rise / release          rise U(0.2, 0.8) s (pulls U(0.1, 0.5) s); release slow U(0.4, 1.2) s or abrupt
                        U(0.02, 0.08) s (p = 0.5 each); raised-cosine edges
steady pull             a tether at the CoM (pulley-like), world NED: U(3, 12) N at a uniform azimuth, U(0, 20)°
                        below the horizon, held U(2, 8) s
gust                    at the CoM, world NED: horizontal U(3, 12) N at a uniform azimuth (p = 0.75) or a
                        downdraft U(3, 10) N down; held U(0.3, 4) s, rise and release U(0.2, 1.0) s
cargo load              U(0.5, 3) kg at body (0, 0, -0.25) m (on the centre, p = 0.5) or at
                        (U(-0.15, 0.15), U(-0.15, 0.15), -0.25) m (off the centre); placed at one instant
cargo unload            the cargo on board removed at one instant
end                     no event within 1 s of the end
======================  ==========================================================================================

What the simulator cannot do is done in the log-writing step (:class:`~replay.simlog.LogTiming`): the IMU at a
divisor, the jitter, the capture stamps and arrival times of the pose, the dropped burst. The pose latency is the
plant's (the controller sees the pose that late), set in whole pose frames: the plant's ``sensors.pose_latency_s``
delays the pose by ``round(latency / dt)`` *frames* rather than control steps (a defect of the plant: the paper
profile's 15 ms is 75 ms at 1 kHz with a 200 Hz pose), so :func:`plant_params` asks it for ``L · dt`` to get
``L`` frames. A test measures the delay in the simulated signals, so a fix of the plant shows here.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from replay.errors import ReplayError
from replay.params import Params, apply_overrides, load_profile
from replay.plant import Cargo, Plant
from replay.simlog import T0_NS, LogTiming, receive_times, to_flight_log

__all__ = [
    "CONTAINERS",
    "GENERIC_TOPICS",
    "LAYOUTS",
    "SPEC_KEY",
    "CargoDraw",
    "Drop",
    "Event",
    "FlightSpec",
    "Output",
    "RandomFlightError",
    "RandomFlightFiles",
    "Segment",
    "Timing",
    "VehicleDraw",
    "describe",
    "draw",
    "plant_params",
    "simulate_random",
    "simulate_spec",
    "topic_map_toml",
    "write_random",
    "write_spec",
]

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

VERSION = 1
"""The draw's version: a change of the ranges or of the order of the draws changes every seed's flight."""
SPEC_KEY = "random_flight"
"""The log attribute that holds the :class:`FlightSpec` (JSON), for scoring only."""

LOOP_RATES = (200.0, 250.0, 400.0, 500.0, 1000.0)
IMU_DIVISORS = (2, 4, 5)
MIN_IMU_HZ = 100.0
POSE_HZ = (50.0, 200.0)
POSE_LATENCY_S = (0.005, 0.030)
JITTER = (0.0, 0.2)
DURATION_S = (20.0, 60.0)
DROP_S = (0.1, 1.0)
MASS_FACTOR = (0.9, 1.5)
COM_RADIUS_M = 0.03
INERTIA_FACTOR = (0.7, 1.3)
LAG_S = (0.0, 0.06)
NOISE_FACTOR = (0.5, 3.0)
CARGO_KG = (0.5, 3.0)
CARGO_CENTRE: Vec3 = (0.0, 0.0, -0.25)
CARGO_OFFSET_M = 0.15
CARGO_SPACING_S = 3.0
END_MARGIN_S = 1.0
MAX_TILT_RAD = math.radians(45.0)
"""A flight whose simulated roll or pitch exceeds this has lost control: refused, never written."""
PUSH_N = {"x": (5.0, 15.0), "y": (5.0, 12.0), "z": (5.0, 12.0)}
PUSH_COMBINED_N = (3.0, 7.0)
TWIST_NM = (1.0, 3.0)
KINDS = (("push", 0.40), ("twist", 0.12), ("pull", 0.12), ("gust", 0.16), ("cargo", 0.20))
SENSORS = ("accel", "gyro", "attitude", "position", "velocity")
LAYOUTS = ("project", "generic")
CONTAINERS = ("mcap", "db3", "bag")
NAMESPACES = ("", "/cart", "/uav0", "/robot")
SUFFIX = {"mcap": ".mcap", "db3": ".db3", "bag": ".bag"}
CONTAINER_NAMES = {"mcap": "MCAP", "db3": "rosbag2 sqlite3", "bag": "ROS 1 bag"}

GENERIC_TOPICS: dict[str, tuple[str, str]] = {
    "imu": ("/imu/data", "sensor_msgs/msg/Imu"),
    "pose": ("/mocap/pose", "geometry_msgs/msg/PoseStamped"),
    "velocity": ("/mocap/twist", "geometry_msgs/msg/TwistStamped"),
    "actuators": ("/actuators/state", "palletrone_msgs/msg/Actuators"),
    "wrench_cmd": ("/controller/wrench_setpoint", "geometry_msgs/msg/WrenchStamped"),
    "wrench_cmd_raw": ("/controller/wrench_setpoint_raw", "geometry_msgs/msg/WrenchStamped"),
    "onboard_estimate": ("/controller/wrench_estimate", "palletrone_msgs/msg/WrenchEstimate"),
    "reference": ("/controller/reference", "palletrone_msgs/msg/Reference"),
    "human_wrench_truth": ("/sim/human_wrench", "geometry_msgs/msg/WrenchStamped"),
    "external_wrench_truth": ("/sim/external_wrench", "geometry_msgs/msg/WrenchStamped"),
    "mass_truth": ("/sim/mass", "std_msgs/msg/Float64"),
    "battery": ("/battery", "sensor_msgs/msg/BatteryState"),
}
"""The generic layout: stream -> (topic under the drawn namespace, message type), written in ENU/FLU. The three
``palletrone_msgs`` types carry what no standard type does (the actuators, the on-board estimate, the reference)."""
WORLD_STREAMS = ("pose", "velocity", "reference")
BODY_STREAMS = ("imu", "wrench_cmd", "wrench_cmd_raw", "onboard_estimate", "human_wrench_truth",
                "external_wrench_truth")
VEHICLE_STREAMS = ("imu", "pose", "velocity", "actuators", "wrench_cmd", "wrench_cmd_raw", "onboard_estimate",
                   "reference", "battery")
"""What the vehicle logs (a logger stall drops them all); the truth streams are the simulator's."""
DRAWN_KEYS = ("loop.rate_hz", "vehicle.mass", "vehicle.com", "vehicle.inertia", "vehicle.rotors.motor_time_constant",
              "vehicle.rotors.servo_time_constant", "sensors.accel_noise_std", "sensors.accel_bias",
              "sensors.gyro_noise_std", "sensors.gyro_bias", "sensors.attitude_noise_std",
              "sensors.position_noise_std", "sensors.velocity_noise_std", "sensors.pose_rate_hz",
              "sensors.pose_latency_s")
"""The parameters a random flight draws (a ``--set`` of one of them is refused)."""


class RandomFlightError(ReplayError, ValueError):
    """A random flight's option is invalid (a layout, a container, a ``--set`` of a drawn key, a spec's JSON)."""


# -- the spec ------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Drop:
    """A burst of dropped messages: ``start_s`` s after the start, ``duration_s`` s long, of ``streams``
    (``"pose"``: pose and velocity; ``"all"``: every stream the vehicle logs, :data:`VEHICLE_STREAMS`)."""

    start_s: float
    duration_s: float
    streams: str


@dataclass(frozen=True)
class Timing:
    """Rates and clocks. The loop at ``loop_rate_hz``; the ``imu`` every ``imu_every``-th sample; the other loop
    streams every ``aux_every``-th; the pose every ``pose_every``-th (its frames), ``pose_latency_frames`` frames
    late; ``jitter`` the bound of a stamp interval's deviation from its period (fraction); ``drop`` or ``None``."""

    loop_rate_hz: float
    imu_every: int
    aux_every: int
    pose_every: int
    pose_latency_frames: int
    jitter: float
    drop: Drop | None

    @property
    def imu_rate_hz(self) -> float:
        return self.loop_rate_hz / self.imu_every

    @property
    def aux_rate_hz(self) -> float:
        return self.loop_rate_hz / self.aux_every

    @property
    def pose_rate_hz(self) -> float:
        return self.loop_rate_hz / self.pose_every

    @property
    def pose_latency_s(self) -> float:
        """s: the pose's latency, ``pose_latency_frames`` frame periods."""
        return self.pose_latency_frames * self.pose_every / self.loop_rate_hz


@dataclass(frozen=True)
class VehicleDraw:
    """The simulated plant (not the nominal model): ``mass_kg`` (``mass_factor`` × nominal), ``com_m`` (3,) m body
    FRD from the body origin, ``inertia_kgm2`` (3,) kg m² principal (``inertia_factors`` × nominal), the motor and
    servo lags (s), each sensor's noise std factor (``noise_factors``, :data:`SENSORS` order) and the accel and gyro
    bias factors, each × the profile's value."""

    mass_factor: float
    mass_kg: float
    com_m: Vec3
    inertia_factors: Vec3
    inertia_kgm2: Vec3
    motor_time_constant_s: float
    servo_time_constant_s: float
    noise_factors: tuple[float, float, float, float, float]
    bias_factors: tuple[float, float]


@dataclass(frozen=True)
class CargoDraw:
    """Cargo: ``mass_kg`` at ``position_m`` (3,) m body FRD from the body origin; ``centred`` on the centre line."""

    mass_kg: float
    position_m: Vec3
    centred: bool

    def cargo(self) -> Cargo:
        return Cargo(self.mass_kg, self.position_m)


@dataclass(frozen=True)
class Event:
    """One thing that happens. ``kind``: ``push`` / ``twist`` (the person, at the handle: ``force_n`` (3,) N and
    ``torque_nm`` (3,) N m, body FRD), ``pull`` / ``gust`` (at the CoM: ``force_n`` (3,) N, world NED), ``load`` /
    ``unload`` (``cargo``, at ``start_s`` = ``end_s``). A wrench rises over ``rise_s`` from ``start_s``, holds, and is
    released over ``release_s`` (``release`` ``"slow"`` or ``"abrupt"``), gone at ``end_s``; raised-cosine edges.
    ``label``: the axes (``"x"``, ``"xz"``, ``"yaw"``) or the direction (``"horizontal"``, ``"down"``, ``"tether"``)."""

    kind: str
    start_s: float
    end_s: float
    rise_s: float = 0.0
    release_s: float = 0.0
    release: str = ""
    label: str = ""
    force_n: Vec3 = (0.0, 0.0, 0.0)
    torque_nm: Vec3 = (0.0, 0.0, 0.0)
    cargo: CargoDraw | None = None


@dataclass(frozen=True)
class Segment:
    """A stretch of constant mass, for scoring: ``[start_s, end_s)``, the total ``mass_kg`` (vehicle + cargo), the
    CoM ``com_m`` (3,) m body FRD and the inertia ``inertia_kgm2`` (3, 3) kg m² about it, as the plant has them."""

    start_s: float
    end_s: float
    mass_kg: float
    com_m: Vec3
    inertia_kgm2: tuple[Vec3, Vec3, Vec3]


@dataclass(frozen=True)
class Output:
    """How the flight is written: ``layout`` ``"project"`` (NED/FRD) or ``"generic"`` (ENU/FLU, :data:`GENERIC_TOPICS`
    under ``namespace``), ``container`` ``"mcap"``, ``"db3"`` or ``"bag"``."""

    layout: str
    container: str
    namespace: str

    @property
    def frame(self) -> str:
        return "NED/FRD" if self.layout == "project" else "ENU/FLU"

    def topics(self) -> dict[str, tuple[str, str]]:
        """stream -> (topic, message type) of the generic layout (the project's: :data:`PROJECT_TOPICS`)."""
        from palletrone_logs.mapping import PROJECT_TOPICS

        if self.layout == "project":
            return dict(PROJECT_TOPICS)
        return {s: (self.namespace + topic, msgtype) for s, (topic, msgtype) in GENERIC_TOPICS.items()}


@dataclass(frozen=True)
class FlightSpec:
    """Every draw of a random flight (see the module docstring for the ranges), and the mass segments that follow
    from them (for scoring). ``seed`` also seeds the sensor noise and the jitter; ``version``: :data:`VERSION`."""

    seed: int
    version: int
    duration_s: float
    timing: Timing
    vehicle: VehicleDraw
    initial_cargo: CargoDraw | None
    events: tuple[Event, ...]
    output: Output
    segments: tuple[Segment, ...]

    def cargo_events(self) -> tuple[tuple[float, Cargo | None], ...]:
        """``(t_s, cargo)`` of every load (the cargo) and unload (``None``), for :func:`replay.sim.simulate`."""
        return tuple((e.start_s, e.cargo.cargo() if e.cargo is not None else None)
                     for e in self.events if e.kind in ("load", "unload"))

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, text: str) -> FlightSpec:
        """The spec of :meth:`to_json` (a :class:`RandomFlightError` for text that is not one)."""
        try:
            spec: FlightSpec = _build(cls, json.loads(text))
        except (ValueError, TypeError, KeyError) as err:
            raise RandomFlightError(f"not a random flight's spec: {err}") from None
        return spec


def _build(tp: Any, value: Any) -> Any:
    """``value`` (parsed JSON) as type ``tp``: dataclasses, tuples, ``X | None``, float, int, str."""
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise TypeError(f"expected an object for {tp.__name__}, got {value!r}")
        hints = typing.get_type_hints(tp)
        return tp(**{f.name: _build(hints[f.name], value[f.name]) for f in dataclasses.fields(tp)})
    if isinstance(tp, types.UnionType):
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        return None if value is None else _build(options[0], value)
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list):
            raise TypeError(f"expected an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_build(args[0], v) for v in value)
        if len(args) != len(value):
            raise ValueError(f"expected {len(args)} values, got {len(value)}")
        return tuple(_build(a, v) for a, v in zip(args, value, strict=True))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"expected a number, got {value!r}")
        return float(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise TypeError(f"expected true or false, got {value!r}")
        return value
    if tp is int or tp is str:
        if not isinstance(value, tp) or isinstance(value, bool):
            raise TypeError(f"expected {tp.__name__}, got {value!r}")
        return value
    raise TypeError(f"unsupported type {tp!r}")  # pragma: no cover


# -- the draw ------------------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _paper() -> Params:
    """The ``paper`` profile, read once (parameters are immutable)."""
    return load_profile("paper")


def _choice(rng: np.random.Generator, options: Sequence[Any]) -> Any:
    return options[int(rng.integers(len(options)))]


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _timing(rng: np.random.Generator) -> tuple[Timing, tuple[float, float, str] | None]:
    """The rates and clocks; the drop as (start fraction, duration, streams), placed once the duration is known."""
    rate = float(_choice(rng, LOOP_RATES))
    divisors = [d for d in IMU_DIVISORS if rate % d == 0 and rate / d >= MIN_IMU_HZ]
    imu_every = 1 if rng.uniform() < 0.5 or not divisors else int(_choice(rng, divisors))
    aux_every = int(_choice(rng, (1, imu_every, round(rate / 100.0))))
    pose_options = [k for k in range(1, int(rate) + 1) if POSE_HZ[0] <= rate / k <= POSE_HZ[1]]
    pose_every = int(_choice(rng, pose_options))
    period = pose_every / rate
    latencies = [f for f in range(1, 64) if POSE_LATENCY_S[0] - 1e-12 <= f * period <= POSE_LATENCY_S[1] + 1e-12]
    latency = int(_choice(rng, latencies))
    jitter = float(rng.uniform(*JITTER))
    drop = None
    if rng.uniform() < 0.5:
        drop = (float(rng.uniform(0.2, 0.8)), float(rng.uniform(*DROP_S)), "pose" if rng.uniform() < 0.5 else "all")
    return Timing(rate, imu_every, aux_every, pose_every, latency, jitter, None), drop


def _vehicle(rng: np.random.Generator, base: Params) -> VehicleDraw:
    nom = base.nominal
    mass_factor = float(rng.uniform(*MASS_FACTOR))
    direction = rng.standard_normal(3)
    direction /= np.linalg.norm(direction)
    com = direction * rng.uniform(0.0, COM_RADIUS_M)
    inertia_factors = rng.uniform(*INERTIA_FACTOR, 3)
    motor, servo = (float(x) for x in rng.uniform(*LAG_S, 2))
    noise = tuple(_log_uniform(rng, *NOISE_FACTOR) for _ in SENSORS)
    bias = tuple(_log_uniform(rng, *NOISE_FACTOR) for _ in range(2))
    return VehicleDraw(mass_factor, mass_factor * nom.mass, _vec(com), _vec(inertia_factors),
                       _vec(inertia_factors * np.asarray(nom.inertia)), motor, servo,
                       (noise[0], noise[1], noise[2], noise[3], noise[4]), (bias[0], bias[1]))


def _vec(a: Any) -> Vec3:
    x = [float(v) for v in a]
    return (x[0], x[1], x[2])


def _cargo(rng: np.random.Generator) -> CargoDraw:
    mass = float(rng.uniform(*CARGO_KG))
    if rng.uniform() < 0.5:
        return CargoDraw(mass, CARGO_CENTRE, True)
    x, y = (float(v) for v in rng.uniform(-CARGO_OFFSET_M, CARGO_OFFSET_M, 2))
    return CargoDraw(mass, (x, y, CARGO_CENTRE[2]), False)


def _edges(rng: np.random.Generator, rise: tuple[float, float]) -> tuple[float, float, str]:
    r = float(rng.uniform(*rise))
    if rng.uniform() < 0.5:
        return r, float(rng.uniform(0.4, 1.2)), "slow"
    return r, float(rng.uniform(0.02, 0.08)), "abrupt"


def _azimuth(rng: np.random.Generator) -> tuple[float, float]:
    a = float(rng.uniform(0.0, 2.0 * math.pi))
    return math.cos(a), math.sin(a)


def _event(rng: np.random.Generator, kind: str, t: float, aboard: CargoDraw | None) -> Event:
    """An event of ``kind`` starting at ``t`` (``cargo``: a load or an unload of ``aboard``)."""
    if kind == "cargo":
        if aboard is None:
            return Event("load", t, t, label="centre" if (c := _cargo(rng)).centred else "off-centre", cargo=c)
        return Event("unload", t, t, label="centre" if aboard.centred else "off-centre", cargo=None)
    if kind == "push":
        if rng.uniform() < 0.6:
            axes = str(_choice(rng, ("x", "y", "z")))
            amps = {axes: float(rng.uniform(*PUSH_N[axes]))}
        else:
            axes = str(_choice(rng, ("xy", "xz", "yz", "xyz")))
            amps = {a: float(rng.uniform(*PUSH_COMBINED_N)) for a in axes}
        push = [0.0, 0.0, 0.0]
        for a, amp in amps.items():
            push["xyz".index(a)] = amp if rng.uniform() < 0.5 else -amp
        hold = float(rng.uniform(0.8, 3.0))
        rise, release, how = _edges(rng, (0.2, 0.8))
        return Event("push", t, t + rise + hold + release, rise, release, how, axes, _vec(push))
    if kind == "twist":
        tz = float(rng.uniform(*TWIST_NM)) * (1.0 if rng.uniform() < 0.5 else -1.0)
        hold = float(rng.uniform(0.8, 2.5))
        rise, release, how = _edges(rng, (0.2, 0.8))
        return Event("twist", t, t + rise + hold + release, rise, release, how, "yaw", torque_nm=(0.0, 0.0, tz))
    if kind == "pull":
        tension = float(rng.uniform(3.0, 12.0))
        cx, sy = _azimuth(rng)
        below = math.radians(float(rng.uniform(0.0, 20.0)))
        force = (tension * math.cos(below) * cx, tension * math.cos(below) * sy, tension * math.sin(below))
        hold = float(rng.uniform(2.0, 8.0))
        rise, release, how = _edges(rng, (0.1, 0.5))
        return Event("pull", t, t + rise + hold + release, rise, release, how, "tether", force)
    # gust
    if rng.uniform() < 0.75:
        strength = float(rng.uniform(3.0, 12.0))
        cx, sy = _azimuth(rng)
        force, label = (strength * cx, strength * sy, 0.0), "horizontal"
    else:
        force, label = (0.0, 0.0, float(rng.uniform(3.0, 10.0))), "down"
    hold = float(rng.uniform(0.3, 4.0))
    rise, release = (float(v) for v in rng.uniform(0.2, 1.0, 2))
    return Event("gust", t, t + rise + hold + release, rise, release, "slow", label, force)


def _events(rng: np.random.Generator, duration: float, initial: CargoDraw | None) -> tuple[Event, ...]:
    """The sequence of events over ``duration`` s (see the module docstring)."""
    t = float(rng.uniform(1.0, 4.0)) if rng.uniform() < 0.8 else float(rng.uniform(0.0, 0.3))
    aboard, last_cargo = initial, -math.inf
    kinds, weights = [k for k, _ in KINDS], np.array([w for _, w in KINDS])
    out: list[Event] = []
    while True:
        kind = str(kinds[int(rng.choice(len(kinds), p=weights / weights.sum()))])
        if kind == "cargo" and (t - last_cargo < CARGO_SPACING_S or t > duration - CARGO_SPACING_S):
            kind = "push"
        ev = _event(rng, kind, t, aboard)
        if ev.end_s > duration - END_MARGIN_S:
            break
        out.append(ev)
        if ev.kind in ("load", "unload"):
            aboard, last_cargo = ev.cargo, ev.start_s
        gap = float(rng.uniform(0.5, 4.0)) if rng.uniform() < 0.7 else float(rng.uniform(-0.5, 0.2))
        t = max(ev.end_s + gap, ev.start_s + 0.05)  # an overlap never starts before the last event itself
    return tuple(out)


def _segments(base: Params, vehicle: VehicleDraw, initial: CargoDraw | None, events: tuple[Event, ...],
              duration: float, rate: float) -> tuple[Segment, ...]:
    """The stretches of constant mass, with the plant's own mass, CoM and inertia (:class:`~replay.plant.Plant`)."""
    params = apply_overrides(base, _plant_overrides(vehicle, Timing(rate, 1, 1, 1, 0, 0.0, None), base))
    cuts = [(0.0, initial)] + [(e.start_s, e.cargo) for e in events if e.kind in ("load", "unload")]
    out = []
    for i, (start, cargo) in enumerate(cuts):
        end = cuts[i + 1][0] if i + 1 < len(cuts) else duration
        plant = Plant.from_params(params, cargo.cargo() if cargo is not None else None)
        inertia = tuple(_vec(row) for row in plant.inertia)
        out.append(Segment(start, end, float(plant.mass), _vec(plant.com), (inertia[0], inertia[1], inertia[2])))
    return tuple(out)


def draw(seed: int, *, duration: float | None = None, base: Params | None = None, layout: str | None = None,
         container: str | None = None) -> FlightSpec:
    """The flight of ``seed`` (every draw; see the module docstring for the ranges). ``duration`` (s) replaces the
    drawn one (the other draws stay the same); ``layout`` / ``container`` replace the drawn ones; ``base``: the
    profile the nominal values come from (default ``paper``)."""
    if seed < 0:
        raise RandomFlightError(f"seed must be >= 0, got {seed}")
    if layout is not None and layout not in LAYOUTS:
        raise RandomFlightError(f"layout must be one of {', '.join(LAYOUTS)}, got {layout!r}")
    if container is not None and container not in CONTAINERS:
        raise RandomFlightError(f"container must be one of {', '.join(CONTAINERS)}, got {container!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise RandomFlightError(f"duration must be a positive number of seconds, got {duration!r}")
    base = base or _paper()
    rng = np.random.default_rng([VERSION, seed])
    drawn_duration = float(rng.uniform(*DURATION_S))
    dur = drawn_duration if duration is None else float(duration)
    timing, drop = _timing(rng)
    if drop is not None:
        timing = dataclasses.replace(timing, drop=Drop(drop[0] * dur, drop[1], drop[2]))
    vehicle = _vehicle(rng, base)
    out = Output(str(_choice(rng, LAYOUTS)), str(_choice(rng, CONTAINERS)), str(_choice(rng, NAMESPACES)))
    out = Output(layout or out.layout, container or out.container, out.namespace)
    initial = _cargo(rng) if rng.uniform() < 0.25 else None
    events = _events(np.random.default_rng([VERSION, seed, 1]), dur, initial)  # its own stream: the duration
    segments = _segments(base, vehicle, initial, events, dur, timing.loop_rate_hz)  # changes only the events
    return FlightSpec(seed, VERSION, dur, timing, vehicle, initial, events, out, segments)


# -- from the spec to the simulation ---------------------------------------------------------------------------------


def _plant_overrides(v: VehicleDraw, timing: Timing, base: Params) -> list[str]:
    """``--set`` strings of the simulated plant and the loop rate of the draw (values exactly as drawn)."""
    sen = base.sensors
    noise = dict(zip(SENSORS, v.noise_factors, strict=True))
    accel_bias = [b * v.bias_factors[0] for b in sen.accel_bias]
    gyro_bias = [b * v.bias_factors[1] for b in sen.gyro_bias]
    return [
        f"loop.rate_hz={timing.loop_rate_hz!r}",
        f"vehicle.mass={v.mass_kg!r}",
        f"vehicle.com={list(v.com_m)!r}",
        f"vehicle.inertia={list(v.inertia_kgm2)!r}",
        f"vehicle.rotors.motor_time_constant={v.motor_time_constant_s!r}",
        f"vehicle.rotors.servo_time_constant={v.servo_time_constant_s!r}",
        f"sensors.accel_noise_std={sen.accel_noise_std * noise['accel']!r}",
        f"sensors.accel_bias={accel_bias!r}",
        f"sensors.gyro_noise_std={sen.gyro_noise_std * noise['gyro']!r}",
        f"sensors.gyro_bias={gyro_bias!r}",
        f"sensors.attitude_noise_std={sen.attitude_noise_std * noise['attitude']!r}",
        f"sensors.position_noise_std={sen.position_noise_std * noise['position']!r}",
        f"sensors.velocity_noise_std={sen.velocity_noise_std * noise['velocity']!r}",
        f"sensors.pose_rate_hz={timing.pose_rate_hz!r}",
        # the plant delays its pose by round(latency / dt) *frames* (module docstring): L frames = L dt
        f"sensors.pose_latency_s={timing.pose_latency_frames / timing.loop_rate_hz!r}",
    ]


def plant_params(spec: FlightSpec, base: Params | None = None, overrides: Sequence[str] = ()) -> Params:
    """The parameters the flight is simulated with: ``base`` (default ``paper``) with ``overrides`` (``--set``; a
    drawn key is refused), then the draw's plant and loop rate. The nominal model stays ``base``'s."""
    base = base or _paper()
    drawn = [o for o in overrides if o.partition("=")[0].strip() in DRAWN_KEYS]
    if drawn:
        raise RandomFlightError(f"--set {drawn[0]}: {drawn[0].partition('=')[0].strip()} is drawn by the random "
                                f"flight (one of {', '.join(DRAWN_KEYS)})")
    return apply_overrides(apply_overrides(base, overrides), _plant_overrides(spec.vehicle, spec.timing, base))


def edge(t: FloatArray, ev: Event) -> FloatArray:
    """The event's envelope at ``t`` (N,) s: 0 before ``start_s``, a raised-cosine rise over ``rise_s`` to 1, held,
    a raised-cosine release over ``release_s`` to 0 at ``end_s``; (N,)."""
    up = np.clip((t - ev.start_s) / max(ev.rise_s, 1e-12), 0.0, 1.0)
    down = np.clip((ev.end_s - t) / max(ev.release_s, 1e-12), 0.0, 1.0)
    out: FloatArray = 0.5 * (1.0 - np.cos(np.pi * np.minimum(up, down)))
    return out


def inputs(spec: FlightSpec, t: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The human wrench (N, 6) (``H_f`` N, ``H_t`` N m, body FRD at the handle) and the force at the CoM (N, 3) N,
    world NED (pulls and gusts), at ``t`` (N,) s."""
    human = np.zeros((t.shape[0], 6))
    external = np.zeros((t.shape[0], 3))
    for ev in spec.events:
        if ev.kind in ("push", "twist"):
            human += edge(t, ev)[:, None] * np.array([*ev.force_n, *ev.torque_nm])
        elif ev.kind in ("pull", "gust"):
            external += edge(t, ev)[:, None] * np.asarray(ev.force_n)
    return human, external


def log_timing(spec: FlightSpec, n: int) -> LogTiming:
    """The :class:`~replay.simlog.LogTiming` of the flight's ``n`` control samples: the drawn rates, the jitter
    (drawn from the seed), the pose's capture stamps and the dropped burst."""
    tm = spec.timing
    rng = np.random.default_rng([VERSION, spec.seed, 2])
    dt_ns = round(1e9 / tm.loop_rate_hz)
    frames = -(-n // tm.pose_every)
    loop_jitter = np.round(rng.uniform(-tm.jitter / 2, tm.jitter / 2, n) * dt_ns).astype(np.int64)
    pose_jitter = np.round(rng.uniform(-tm.jitter / 2, tm.jitter / 2, frames) * dt_ns * tm.pose_every)
    dropped: tuple[int, int] | None = None
    streams: tuple[str, ...] = ()
    if tm.drop is not None:
        dropped = (round(tm.drop.start_s * 1e9), round((tm.drop.start_s + tm.drop.duration_s) * 1e9))
        streams = ("pose", "velocity") if tm.drop.streams == "pose" else VEHICLE_STREAMS
    return LogTiming(imu_every=tm.imu_every, aux_every=tm.aux_every, loop_jitter_ns=loop_jitter,
                     pose_capture_stamps=True, pose_capture_steps=tm.pose_latency_frames * tm.pose_every,
                     pose_jitter_ns=pose_jitter.astype(np.int64), dropped=dropped, dropped_streams=streams)


def _run(spec: FlightSpec, base: Params | None, overrides: Sequence[str]) -> tuple[FlightLog, Params, LogTiming]:
    from replay.sim import simulate

    params = plant_params(spec, base, overrides)
    n = round(spec.duration_s * params.loop.rate_hz)
    if n < 1:
        raise RandomFlightError(f"duration {spec.duration_s:g} s is shorter than one control step "
                                f"({1 / params.loop.rate_hz:g} s at {params.loop.rate_hz:g} Hz)")
    t: FloatArray = np.arange(n, dtype=np.float64) * params.loop.dt
    human, external = inputs(spec, t)
    initial = spec.initial_cargo.cargo() if spec.initial_cargo is not None else None
    result = simulate(params, spec.duration_s, human=human, external=external, cargo=initial,
                      cargo_events=spec.cargo_events(), seed=spec.seed)
    tilt = np.max(np.abs(result.signals["euler"][:, :2]), axis=1)
    if np.any(tilt > MAX_TILT_RAD):  # never seen over the ranges above (300 seeds: at most 12 degrees)
        k = int(np.argmax(tilt > MAX_TILT_RAD))
        raise RandomFlightError(f"random flight {spec.seed}: the simulated vehicle lost control at "
                                f"{k * params.loop.dt:.2f} s (roll or pitch beyond {math.degrees(MAX_TILT_RAD):g} "
                                f"degrees); draw another seed")
    timing = log_timing(spec, n)
    notes = (f"random flight seed {spec.seed} (version {spec.version})", *(f"--set {o}" for o in overrides))
    log = to_flight_log(result, params, name=f"random-{spec.seed}", t0_ns=T0_NS, notes=notes, timing=timing,
                        attributes=((SPEC_KEY, spec.to_json()),))
    return log, params, timing


def simulate_spec(spec: FlightSpec, *, base: Params | None = None, overrides: Sequence[str] = ()) -> FlightLog:
    """The flight of ``spec`` simulated: its canonical log (NED/FRD, header stamps; the spec in its metadata,
    :data:`SPEC_KEY`). ``overrides``: ``--set`` strings applied to ``base`` (default ``paper``) before the draw's
    plant (a drawn key is refused). A flight that loses control is refused (:data:`MAX_TILT_RAD`)."""
    return _run(spec, base, overrides)[0]


def simulate_random(seed: int, *, duration: float | None = None, base: Params | None = None,
                    layout: str | None = None, container: str | None = None,
                    overrides: Sequence[str] = ()) -> tuple[FlightLog, FlightSpec]:
    """The random flight of ``seed`` (:func:`draw`, options as there) simulated (:func:`simulate_spec`): its log and
    its :class:`FlightSpec`."""
    spec = draw(seed, duration=duration, base=base, layout=layout, container=container)
    return simulate_spec(spec, base=base, overrides=overrides), spec


@dataclass(frozen=True)
class RandomFlightFiles:
    """What :func:`write_random` wrote: the log, the topic map beside it (generic layout; ``None`` for the project's,
    which loads without one), the spec and the number of messages."""

    log: Path
    topics: Path | None
    spec: FlightSpec
    messages: int


def output_path(out: str | Path, spec: FlightSpec, fmt: str | None = None) -> tuple[Path, str]:
    """The log's path and container: ``fmt`` when given (its suffix appended to ``out`` when ``out`` has another),
    else ``out``'s suffix (``.mcap``, ``.db3``, ``.bag``), else — ``out`` without a suffix — the draw's, appended."""
    path = Path(out)
    suffix = path.suffix.lower().lstrip(".")
    if fmt is None and suffix and suffix not in CONTAINERS:
        raise RandomFlightError(f"{path}: a random flight is written as .mcap, .db3 or .bag (got {path.suffix!r}); "
                                f"or give --format")
    container = fmt or (suffix if suffix in CONTAINERS else spec.output.container)
    if container not in CONTAINERS:
        raise RandomFlightError(f"format must be one of {', '.join(CONTAINERS)}, got {container!r}")
    if suffix != container:
        path = path.with_name(path.name + SUFFIX[container])
    return path, container


def topics_path(log_path: Path) -> Path:
    """The topic map beside ``log_path``: ``NAME.topics.toml`` for ``NAME.mcap``."""
    return log_path.with_name(log_path.stem + ".topics.toml")


def topic_map_toml(output: Output, streams: Sequence[str], seed: int | None = None) -> str:
    """The ``--topics`` TOML of ``output``'s layout for ``streams`` (the loaders' format: one ``[streams.NAME]`` table
    with the topic and the source frame)."""
    topics = output.topics()
    lines = [f"# topic map of random flight {seed}: {output.layout} layout, {output.frame}" if seed is not None
             else f"# topic map: {output.layout} layout, {output.frame}"]
    world, body = output.frame.split("/")
    for name in streams:
        if name not in topics:
            continue
        lines += ["", f"[streams.{name}]", f"topic = {json.dumps(topics[name][0])}"]
        if name in WORLD_STREAMS:
            lines.append(f'frame = "{world}"')
        elif name in BODY_STREAMS:
            lines.append(f'frame = "{body}"')
    return "\n".join(lines) + "\n"


def write_random(seed: int, out: str | Path, *, duration: float | None = None, base: Params | None = None,
                 layout: str | None = None, fmt: str | None = None, overrides: Sequence[str] = (),
                 compress: bool = False, inputs: Sequence[str | Path | None] = ()) -> RandomFlightFiles:
    """Draw the random flight of ``seed`` (``duration`` and ``layout`` replacing the drawn ones) and write it
    (:func:`write_spec`)."""
    spec = draw(seed, duration=duration, base=base, layout=layout)
    return write_spec(spec, out, base=base, fmt=fmt, overrides=overrides, compress=compress, inputs=inputs)


def write_spec(spec: FlightSpec, out: str | Path, *, base: Params | None = None, fmt: str | None = None,
               overrides: Sequence[str] = (), compress: bool = False,
               inputs: Sequence[str | Path | None] = ()) -> RandomFlightFiles:
    """Simulate the flight of ``spec`` and write it to ``out`` (the container: ``fmt``, else ``out``'s suffix, else
    the spec's; :func:`output_path`), in the spec's topic layout and frames, the pose's log times its arrival; in
    the generic layout the topic map beside it (:func:`topics_path`). ``inputs``: files the outputs must not be."""
    from palletrone_logs.outputs import check_output
    from palletrone_logs.writers import atomic_path, write_ros

    path, container = output_path(out, spec, fmt)
    spec = dataclasses.replace(spec, output=dataclasses.replace(spec.output, container=container))
    tpath = topics_path(path) if spec.output.layout == "generic" else None
    check_output(path, inputs)
    if tpath is not None:
        check_output(tpath, [*inputs, path])
    log, params, timing = _run(spec, base, overrides)
    write_ros(log, path, compress=compress, inputs=inputs, layout=spec.output.topics(), frame=spec.output.frame,
              log_times=receive_times(log, params, timing))
    if tpath is not None:
        with atomic_path(tpath, inputs=[*inputs, path]) as tmp:
            tmp.write_text(topic_map_toml(spec.output, list(log), spec.seed), encoding="utf-8")
    return RandomFlightFiles(path, tpath, spec, log.message_count)


# -- for people ------------------------------------------------------------------------------------------------------


def _signed(v: Sequence[float], unit: str, digits: int = 1) -> str:
    return "(" + ", ".join(f"{x:+.{digits}f}" for x in v) + f") {unit}"


def describe(spec: FlightSpec) -> str:
    """Every draw of ``spec`` as text (what ``simulate random`` prints)."""
    tm, v, o = spec.timing, spec.vehicle, spec.output
    drop = ("none" if tm.drop is None else
            f"{'pose and velocity' if tm.drop.streams == 'pose' else 'every vehicle stream'} for "
            f"{tm.drop.duration_s:.2f} s from {tm.drop.start_s:.2f} s")
    lines = [
        f"random flight {spec.seed} (draw version {spec.version}): {spec.duration_s:.2f} s",
        f"  loop {tm.loop_rate_hz:g} Hz; imu {tm.imu_rate_hz:g} Hz (every {tm.imu_every}); other loop streams "
        f"{tm.aux_rate_hz:g} Hz (every {tm.aux_every}); pose {tm.pose_rate_hz:.4g} Hz (every {tm.pose_every}), "
        f"latency {tm.pose_latency_s * 1e3:.1f} ms ({tm.pose_latency_frames} frame(s)); jitter ±{tm.jitter:.1%}; "
        f"dropped burst: {drop}",
        f"  vehicle (the simulated plant): mass {v.mass_kg:.3f} kg ({v.mass_factor:.3f} × nominal), CoM "
        f"{_signed([c * 1e3 for c in v.com_m], 'mm')}, inertia {_signed(v.inertia_kgm2, 'kg m²', 3)} "
        f"(× {', '.join(f'{f:.2f}' for f in v.inertia_factors)}), lags motor {v.motor_time_constant_s * 1e3:.1f} ms "
        f"servo {v.servo_time_constant_s * 1e3:.1f} ms",
        "  sensors: noise × " + ", ".join(f"{s} {f:.2f}" for s, f in zip(SENSORS, v.noise_factors, strict=True))
        + f"; bias × accel {v.bias_factors[0]:.2f}, gyro {v.bias_factors[1]:.2f}",
        f"  written: {'the project topics (NED/FRD)' if o.layout == 'project' else 'generic ROS 2 topics (ENU/FLU)'}"
        + (f" under {o.namespace!r}" if o.layout == "generic" and o.namespace else "")
        + f", {CONTAINER_NAMES[o.container]}",
    ]
    if spec.initial_cargo is not None:
        c = spec.initial_cargo
        lines.append(f"  cargo on board from the start: {c.mass_kg:.3f} kg at {_signed(c.position_m, 'm', 3)}")
    lines.append(f"  events ({len(spec.events)}):" if spec.events else "  events: none (a hover)")
    for e in spec.events:
        if e.kind in ("load", "unload"):
            what = (f"load {e.cargo.mass_kg:.3f} kg at {_signed(e.cargo.position_m, 'm', 3)} ({e.label})"
                    if e.cargo is not None else f"unload the cargo ({e.label})")
            lines.append(f"    {e.start_s:7.2f} s          {what}")
            continue
        if e.kind == "twist":
            amount = f"yaw {e.torque_nm[2]:+.2f} N·m at the handle"
        elif e.kind == "push":
            amount = f"push {e.label} {_signed(e.force_n, 'N')} at the handle (body FRD)"
        else:
            amount = f"{'steady pull (tether)' if e.kind == 'pull' else 'gust ' + e.label} " \
                     f"{_signed(e.force_n, 'N')} at the CoM (world NED)"
        lines.append(f"    {e.start_s:7.2f}-{e.end_s:7.2f} s  {amount}; rise {e.rise_s:.2f} s, {e.release} release "
                     f"{e.release_s:.2f} s")
    lines.append("  true mass segments: " + "; ".join(
        f"{s.start_s:.2f}-{s.end_s:.2f} s {s.mass_kg:.3f} kg, CoM {_signed([c * 1e3 for c in s.com_m], 'mm')}"
        for s in spec.segments))
    return "\n".join(lines)
