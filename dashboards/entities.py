"""The review's vocabulary, shared by everything that logs a review (:mod:`dashboards.record` the signals,
:mod:`dashboards.scene` the 3D scene, :mod:`dashboards.blueprints` the layout, :mod:`dashboards.flights` the
multi-flight overlay): the two timelines (:class:`Clock`), the entity paths (:class:`Paths`, the tree below), the
palettes, and the two derived values shown in more than one place (:func:`euler_deg`, :func:`saturation`).

Timelines: ``flight_time`` (a duration: ns since the first sample of any stream of the log, or since the
``--align`` instant, :mod:`dashboards.flights`) and ``log_time`` (the
log's own clock as a wall-clock timestamp, ns since the Unix epoch). Every time-varying entity is on both.
Static data (names, colours, the vehicle's geometry, documents, images) is logged once, static.

Entity tree (``ROOT`` is ``/`` or, from the Rerun importer, ``/<--entity-path-prefix>``)::

    summary                              TextDocument: the terminal summary (streams, masses, estimators, warnings)
    signals/<stream>/<group>             Scalars: every canonical stream at its own rate, one entity per channel group
      imu/accel  imu/gyro                  m/s² (specific force), rad/s; body FRD
      pose/position                        m, world NED
      pose/quaternion                      qw qx qy qz, body → world
      pose/roll_pitch  pose/yaw            deg, Z-Y-X Euler angles from the quaternion (derived)
      velocity/velocity                    m/s, world NED
      actuators/thrust  actuators/servo    N, rad (measured); actuators/servo_cmd rad; actuators/pwm µs
      actuators/saturated                  number of actuators at a limit (derived: thrust or servo limit)
      actuators/limits/thrust  .../servo   the profile's limits (two samples each, flight start and end)
      wrench_cmd/force  wrench_cmd/torque  N, N·m, body FRD (also wrench_cmd_raw/…)
      onboard_estimate/dob_force  …/dob_torque  …/human   N, N·m, body FRD
      reference/position  reference/yaw    m world NED, rad
      human_wrench_truth/force  …/torque   N at the handle, N·m about the CoM, body FRD
      external_wrench_truth/force …/torque  N, N·m about the CoM, body FRD: what is not the human's (simulation)
      mass_truth/mass  battery/voltage     kg, V
    estimators/<fx|fy|fz|tz>/<name>      Scalars: each estimator's human wrench (N, N·m, body FRD); …/truth if logged
    estimators/<fx|fy|fz|tz>/best        Scalars: the best post-flight estimate of it ("post-flight best (zero-phase)",
                                           ident.best; at most 100 Hz: it is low-passed at <= 10 Hz)
    estimators/external/best/force  …/torque   Scalars: its external wrench [E_f, E_t] (N, N·m about the CoM, body FRD;
                                           the cargo is in the identified mass, not in it)
    estimators/replayed_reference        Scalars: the admittance reference replayed from the DOB (m, world NED)
    log/parameters                       TextDocument: the log's own parameters (PX4 ULog: values at the start, the
                                           changes); log/parameter_changes TextLog (each change at its time);
                                           log/dropouts TextLog (the logger's dropouts, WARN)
    ident/mass/segments                  Scalars: identified mass per segment (a step: each segment's start and end)
    ident/mass/<route>                   Scalars: the same per route (force_balance, dob_bias, vertical_ls)
    ident/mass/recursive                 Scalars: recursive least-squares mass (forgetting, IMU stamps), kg
    ident/mass/per_sample                Scalars: 50 ms means of the per-sample mass, kg
    ident/inertia                        TextDocument: diag(J) per segment with its identifiability
    ident/frf                            EncodedImage: Bode plot, empirical H1 beside A_h (Eq. 10) and Ā_h (Eq. 11)
    events/log                           TextLog: cargo events and disturbances at their start (ident.events)
    events/contacts  events/disturbances Scalars: 1 over each span, 0 elsewhere (the same timeline as ident/compare)
    world                                ViewCoordinates NED (static)
      world/axes                           Arrows3D: N, E, D unit axes (static)
      world/trajectory/actual              LineStrips3D: the pose's path (static)
      world/trajectory/reference           LineStrips3D: the reference path (static)
      world/trajectory/<path>/label        Points3D: the path's name, a third / two thirds of the way along (static)
      world/vehicle                        Transform3D: the pose (body FRD → world NED)
        body  arms  handle                   Boxes3D / LineStrips3D, static; the handle at ᴮp_h
        cargo                                Boxes3D while cargo is on board (from mass_truth, else the mass segments)
        human_force/truth  …/estimate        Arrows3D at the handle: the human force (truth, DOB Eq. 8)
        rotor_<i>                            Transform3D: rotor i at its arm, tilted by its servo angle
          disc  thrust                         Ellipsoids3D (static), Arrows3D (the thrust; red when saturated)

The 3D scene's time-varying parts are thinned to at most :data:`SCENE_RATE_HZ`; every signal keeps its full rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
from numpy.typing import NDArray

from replay.rotations import euler_from_matrix, matrix_from_quat

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
FLIGHT_TIME = "flight_time"
LOG_TIME = "log_time"
SCENE_RATE_HZ = 50.0

# entity name of each channel group of each canonical stream, in the schema's group order
GROUP_NAMES: dict[str, tuple[str, ...]] = {
    "imu": ("accel", "gyro"),
    "pose": ("position", "quaternion"),
    "velocity": ("velocity",),
    "actuators": ("thrust", "servo", "servo_cmd", "pwm"),
    "wrench_cmd": ("force", "torque"),
    "wrench_cmd_raw": ("force", "torque"),
    "onboard_estimate": ("dob_force", "dob_torque", "human"),
    "reference": ("position", "yaw"),
    "human_wrench_truth": ("force", "torque"),
    "external_wrench_truth": ("force", "torque"),
    "mass_truth": ("mass",),
    "battery": ("voltage",),
}
PALETTE = [(231, 76, 60), (39, 174, 96), (52, 120, 219), (243, 156, 18), (155, 89, 182), (26, 188, 156),
           (127, 140, 141), (211, 84, 0)]
VIEWER_BACKGROUNDS: dict[str, tuple[int, int, int]] = {"light": (255, 255, 255), "dark": (13, 16, 17)}
"""The plot background of Rerun's two themes (the web viewer in a browser without a dark preference, as the
screenshots are taken, is light; the native viewer is dark by default): every line the review draws is meant to be
seen on both."""
TRUTH_COLOR = (100, 100, 100)
"""Truth (simulated logs only), in every plot: a neutral mid-dark grey, drawn wider than the estimates beside it
(:data:`dashboards.blueprints.TRUTH_WIDTH`); >= 3:1 contrast on both :data:`VIEWER_BACKGROUNDS`."""
ESTIMATOR_COLORS = {"truth": TRUTH_COLOR, "dob": (231, 76, 60), "kf": (52, 120, 219), "ukf": (39, 174, 96),
                    "momentum": (243, 156, 18), "best": (155, 89, 182)}
MASS_COLORS = {"segments": (142, 68, 173), "recursive": (231, 76, 60), "per_sample": (189, 195, 199),
               "truth": TRUTH_COLOR}
"""The mass plot: the identified mass per segment (the result: deep purple, wide), the recursive estimate, the
50 ms bins (light grey: the noisy background) and the truth; the routes take :data:`ROUTE_COLORS`."""
ROUTE_COLORS = ((52, 120, 219), (243, 156, 18), (26, 188, 156), (211, 84, 0))


def tint(c: tuple[int, int, int], f: float = 0.45) -> tuple[int, int, int]:
    """``c`` mixed with white (fraction ``f`` of white): the same hue, lighter."""
    return tuple(round(x + (255 - x) * f) for x in c)  # type: ignore[return-value]


def shade(c: tuple[int, int, int], f: float = 0.4) -> tuple[int, int, int]:
    """``c`` mixed with black (fraction ``f`` of black): the same hue, darker."""
    return tuple(round(x * (1 - f)) for x in c)  # type: ignore[return-value]


def servo_colors(n: int = 4) -> tuple[list[tuple[int, int, int]], list[tuple[int, int, int]]]:
    """(measured, commanded) colour of each servo: one hue per servo (:data:`PALETTE`), the measured angle in it, the
    command (noisy: the controller's output at its rate) a lighter tint of it, so that the two lines of one servo are
    told apart."""
    measured = colors(n)
    return measured, [tint(c) for c in measured]


def luminance(c: tuple[int, ...]) -> float:
    """WCAG relative luminance of an sRGB colour (0-255 channels; alpha ignored)."""
    def lin(v: float) -> float:
        v /= 255.0
        return v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4

    r, g, b = (lin(float(x)) for x in c[:3])
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def contrast(a: tuple[int, ...], b: tuple[int, ...]) -> float:
    """WCAG contrast ratio of two colours (1 to 21)."""
    la, lb = sorted((luminance(a), luminance(b)), reverse=True)
    return (la + 0.05) / (lb + 0.05)


@dataclass(frozen=True)
class Clock:
    """The two timelines of a review. ``t0_ns``: the log's first sample (``flight_time`` zero), ns.

    :meth:`piece` keeps the columns of the pieces of the last few stamp arrays it was given: the channel groups of
    one stream, the streams of one control loop (which share their stamps, :func:`palletrone_logs.readers.share_stamps`)
    and every estimator of the comparison (one time base) are sent with the same columns, made once."""

    t0_ns: int
    _memo: dict[tuple[int, int, int], tuple[IntArray, list[rr.TimeColumn]]] = field(
        default_factory=dict, compare=False, repr=False)

    MEMO_ARRAYS = 3  # stamp arrays remembered (each as its pieces' columns: ~16 bytes per sample)

    def indexes(self, t_ns: IntArray) -> list[rr.TimeColumn]:
        """``flight_time`` (duration) and ``log_time`` (timestamp) columns for stamps ``t_ns`` (N,) int64 ns."""
        t = np.asarray(t_ns, dtype=np.int64)
        return [rr.TimeColumn(FLIGHT_TIME, duration=(t - self.t0_ns).astype("timedelta64[ns]")),
                rr.TimeColumn(LOG_TIME, timestamp=t.astype("datetime64[ns]"))]

    def piece(self, t_ns: IntArray, a: int, b: int) -> list[rr.TimeColumn]:
        """:meth:`indexes` of ``t_ns[a:b]``, made once per stamp array (the same object, or a read-only array equal
        to one seen: streams are immutable) and piece."""
        t = np.asarray(t_ns, dtype=np.int64)
        key = (id(t), a, b)
        hit = self._memo.get(key)
        if hit is not None and hit[0] is t:
            return hit[1]
        arrays = list(dict.fromkeys(id(v[0]) for v in self._memo.values()))
        if id(t) not in arrays and len(arrays) >= self.MEMO_ARRAYS:  # forget the oldest array's pieces
            for k in [k for k in self._memo if k[0] == arrays[0]]:
                del self._memo[k]
        cols = self.indexes(t[a:b])
        self._memo[key] = (t, cols)
        return cols


@dataclass(frozen=True)
class Paths:
    """Entity paths under ``root`` (``""`` for ``/``; ``"/flight"`` puts everything under ``/flight``)."""

    root: str = ""

    def __call__(self, *parts: str) -> str:
        return "/".join([self.root.rstrip("/"), *parts]) if parts else (self.root or "/")


def normalise_root(prefix: str | None) -> str:
    """``--entity-path-prefix`` → a root such as ``/flight`` (``""`` for none)."""
    p = (prefix or "").strip().strip("/")
    return f"/{p}" if p else ""


def colors(n: int) -> list[tuple[int, int, int]]:
    return [PALETTE[i % len(PALETTE)] for i in range(n)]


def euler_deg(q_wxyz: FloatArray) -> FloatArray:
    """Roll, pitch, yaw (N, 3) deg (Z-Y-X) from quaternions (N, 4) ``qw qx qy qz`` body → world."""
    q = np.asarray(q_wxyz, dtype=float)
    n = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / n
    return np.asarray(np.degrees(euler_from_matrix(matrix_from_quat(q))), dtype=float)


def saturation(thrust: FloatArray, servo: FloatArray, rot: Any, tol: float = 1e-3) -> NDArray[np.bool_]:
    """(N, 8) bool: thrust (N, 4) N at or beyond its limits, servo angle (N, 4) rad at or beyond ±servo_limit."""
    span = max(rot.thrust_max - rot.thrust_min, 1e-9)
    ts = (thrust >= rot.thrust_max - tol * span) | (thrust <= rot.thrust_min + tol * span)
    lim = rot.servo_limit * (1 - tol)
    ss = (servo >= lim) | (servo <= -lim)  # |servo| >= lim without an (N, 4) |servo| (the review's peak, issue 12)
    return np.asarray(np.hstack([ts, ss]), dtype=bool)


# -- the multi-flight review (dashboards.flights) ----------------------------------------------------------------------

FLIGHTS_ROOT = "flights"
"""The multi-flight review's root: each flight's whole single-flight tree under ``flights/<name>/``."""
FLIGHT_COLORS: tuple[tuple[int, int, int], ...] = (
    (255, 99, 71), (30, 144, 255), (50, 205, 50), (255, 215, 0), (218, 112, 214), (0, 206, 209), (255, 140, 0),
    (173, 255, 47), (255, 105, 180), (135, 206, 250))
"""One colour per flight, in the order given (bright: the viewer's background is dark); more flights reuse them."""
OVERLAYS: tuple[tuple[str, str], ...] = (
    ("human_force", "Human force |F_h| (N): best post-flight estimate"),
    ("position_error", "Position error |p - p_ref| (m)"),
    ("roll", "Roll (deg)"),
    ("pitch", "Pitch (deg)"),
    ("mass", "Identified mass per segment (kg)"),
    ("thrust", "Total thrust (N)"),
)
"""The overlay entities (``flights/<name>/overlay/<key>``) and the title of their plot in the Flights blueprint."""
