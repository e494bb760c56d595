"""What every estimator adapter shares: the inputs prepared from a flight log, the output, and the errors.

Frames and units: body FRD and world NED as in the rest of the project; forces in N, torques in N·m about the CoM,
time in int64 ns on the IMU's stamps (every estimator's output has one row per IMU sample).

Inputs are prepared lazily and once per log (:class:`FlightInputs`): an estimator asks for what its model needs and
gets a :class:`~replay.errors.MissingStreamError` naming the stream when the log does not have it, so the other
estimators of a comparison still run.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from replay.errors import MissingStreamError, ReplayError
from replay.estimate import applied_wrench, hold
from replay.params import Params
from replay.rotations import euler_from_matrix, matrix_from_quat

FloatArray = NDArray[np.float64]
HUMAN_CHANNELS = ("fx", "fy", "fz", "tz")  # Eq. (8): f_ho,x, f_ho,y, f_ho,z, e_t,z (body FRD)


class EstimatorError(ReplayError, ValueError):
    """An unknown estimator name or an estimator that cannot run on this input (the message says why)."""


@dataclass
class EstimatorOutput:
    """One estimator's run over a flight.

    ``t_ns`` (N,) int64 ns, the IMU stamps. ``wrench`` (N, 6): the external wrench ``[E_f, E_t]`` (Eq. 2) in N and
    N·m, body FRD (cargo weight included, as the DOB sees it, unless the estimator separates it). ``human`` (N, 4): the
    human wrench ``[f_x, f_y, f_z, t_z]`` (N, N·m, body FRD; ``t_z`` about the CoM) the estimator attributes to the
    person at the handle. ``seconds``: wall time of the estimator itself (inputs prepared beforehand). ``extra``:
    further per-sample series (e.g. ``delta_m_kg``), ``notes``: how the estimator was set up.
    """

    name: str
    t_ns: NDArray[np.int64]
    wrench: FloatArray
    human: FloatArray
    seconds: float = 0.0
    extra: dict[str, FloatArray] = field(default_factory=dict)
    notes: dict[str, object] = field(default_factory=dict)

    @property
    def us_per_sample(self) -> float:
        return 1e6 * self.seconds / max(1, len(self.t_ns))


class FlightInputs:
    """The signals the estimators work on, on the IMU stamps, each computed on first use.

    ``log``: the flight; ``params``: the controller's nominal model (``nominal.mass``, ``nominal.inertia``, the Q
    cut-offs that set the DOB-bandwidth tunings) and the sensor noise levels of the profile.
    """

    def __init__(self, log: FlightLog, params: Params) -> None:
        self.log = log
        self.params = params
        src = log.metadata.source_file if log.metadata is not None else "log"
        self.source = src or "log"

    # -- required by every estimator ------------------------------------------------------------------------------
    @cached_property
    def _imu(self) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        log = self.log
        if "imu" not in log:
            raise MissingStreamError(f"{self.source}: needs stream 'imu' (accel_* and gyro_*); the log has {list(log)}")
        imu = log["imu"]
        if not imu.has("accel_x", "accel_y", "accel_z", "gyro_x", "gyro_y", "gyro_z"):
            raise MissingStreamError(f"{self.source}: stream 'imu' needs accel_x..z and gyro_x..z; it has "
                                     f"{list(imu.channels)}")
        f = imu.columns("accel_x", "accel_y", "accel_z")
        g = imu.columns("gyro_x", "gyro_y", "gyro_z")
        if len(f) < 2:
            raise MissingStreamError(f"{self.source}: stream 'imu' has {len(f)} sample(s); the estimators need >= 2")
        for name, x in (("accel", f), ("gyro", g)):
            if not np.all(np.isfinite(x)):
                raise MissingStreamError(f"{self.source}: stream 'imu' has non-finite {name}_* samples (unmapped or "
                                         f"missing channels)")
        return np.asarray(imu.t_ns), f, g

    @property
    def t_ns(self) -> NDArray[np.int64]:
        return self._imu[0]

    @property
    def f_imu(self) -> FloatArray:
        """(N, 3) m/s², body FRD: the IMU specific force."""
        return self._imu[1]

    @property
    def gyro(self) -> FloatArray:
        """(N, 3) rad/s, body FRD."""
        return self._imu[2]

    @property
    def n(self) -> int:
        return len(self.t_ns)

    @cached_property
    def dt(self) -> float:
        """s, the median IMU sample interval."""
        return float(np.median(np.diff(self.t_ns))) * 1e-9

    @cached_property
    def _applied(self) -> tuple[FloatArray, str]:
        return applied_wrench(self.log, self.params, self.t_ns)

    @property
    def applied(self) -> FloatArray:
        """(N, 6) N, N·m body FRD: the wrench that produced each IMU sample (``replay.estimate.applied_wrench``)."""
        return self._applied[0]

    @property
    def wrench_source(self) -> str:
        return self._applied[1]

    # -- pose and velocity (held onto the IMU stamps) ---------------------------------------------------------------
    @cached_property
    def _pose(self) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        log = self.log
        if "pose" not in log or not log["pose"].has("x", "y", "z", "qw", "qx", "qy", "qz") or len(log["pose"]) == 0:
            raise MissingStreamError(f"{self.source}: needs stream 'pose' (x, y, z, qw..qz) for this estimator's "
                                     f"model; the log has {list(log)}")
        p = log["pose"]
        pt = np.asarray(p.t_ns)
        pos = hold(pt, p.columns("x", "y", "z"), self.t_ns)
        q = hold(pt, p.columns("qw", "qx", "qy", "qz"), self.t_ns)
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        # a new pose sample reached the estimator at IMU sample k if one is stamped in (t_{k-1}, t_k]
        idx = np.searchsorted(pt, self.t_ns, side="right")
        new = np.diff(np.concatenate([[0], idx])) > 0
        return pos, q, new

    @property
    def position(self) -> FloatArray:
        """(N, 3) m, world NED, the last pose sample at each IMU stamp."""
        return self._pose[0]

    @property
    def pose_new(self) -> NDArray[np.bool_]:
        """(N,) True where a new pose sample arrived since the previous IMU stamp."""
        return self._pose[2]

    @cached_property
    def rotation(self) -> FloatArray:
        """(N, 3, 3) G_R_B (body FRD -> world NED) from the held pose quaternion."""
        return matrix_from_quat(self._pose[1])

    @cached_property
    def euler(self) -> FloatArray:
        """(N, 3) rad, ZYX roll, pitch, yaw of the held pose, yaw unwrapped."""
        e = euler_from_matrix(self.rotation)
        e[:, 2] = np.unwrap(e[:, 2])
        return e

    @cached_property
    def _velocity(self) -> tuple[FloatArray, float]:
        log = self.log
        if "velocity" not in log or not log["velocity"].has("vx", "vy", "vz") or len(log["velocity"]) < 2:
            raise MissingStreamError(f"{self.source}: needs stream 'velocity' (vx, vy, vz) for this estimator's "
                                     f"model; the log has {list(log)}")
        v = log["velocity"]
        vt = np.asarray(v.t_ns)
        rate = 1e9 / float(np.median(np.diff(vt)))
        return hold(vt, v.columns("vx", "vy", "vz"), self.t_ns), rate

    @property
    def velocity(self) -> FloatArray:
        """(N, 3) m/s, world NED, the last velocity sample at each IMU stamp."""
        return self._velocity[0]

    @property
    def velocity_rate_hz(self) -> float:
        return self._velocity[1]

    @cached_property
    def velocity_samples(self) -> FloatArray:
        """(M, 3) m/s, world NED: the velocity stream's own samples (for its noise level)."""
        return self.log["velocity"].columns("vx", "vy", "vz")

    # -- nominal model ------------------------------------------------------------------------------------------------
    @property
    def mass(self) -> float:
        """kg, m̄ (Table I)."""
        return float(self.params.nominal.mass)

    @property
    def inertia(self) -> FloatArray:
        """(3,) kg·m², J̄ diagonal."""
        return np.asarray(self.params.nominal.inertia, dtype=float)

    @property
    def gravity(self) -> float:
        return float(self.params.vehicle.gravity)

    @property
    def handle_arm(self) -> float:
        """m, x_h - x_c for Eq. (8)."""
        return float(self.params.nominal.handle_arm)

    @property
    def handle_vector(self) -> FloatArray:
        """(3,) m, body FRD: ᴮp_h - ᴮp_c (Eq. 2), from the profile's handle and CoM."""
        out: FloatArray = np.asarray(self.params.vehicle.handle, dtype=float) - np.asarray(self.params.vehicle.com,
                                                                                          dtype=float)
        return out

    @property
    def translational_cutoffs(self) -> FloatArray:
        """(3,) rad/s, the translational Q cut-offs (horizontal, horizontal, vertical)."""
        t = self.params.dob.translational
        return np.array([t.horizontal.cutoff, t.horizontal.cutoff, t.vertical.cutoff])

    @property
    def rotational_cutoffs(self) -> FloatArray:
        """(3,) rad/s, the rotational Q cut-offs (roll, pitch, yaw)."""
        r = self.params.dob.rotational
        return np.array([r.roll.cutoff, r.pitch.cutoff, r.yaw.cutoff])


def to_body(rotation: FloatArray, v_world: FloatArray) -> FloatArray:
    """``R^T v``: (N, 3, 3) G_R_B and (N, 3) world NED vectors -> (N, 3) body FRD."""
    out: FloatArray = np.einsum("nji,nj->ni", rotation, v_world)
    return out


def to_world(rotation: FloatArray, v_body: FloatArray) -> FloatArray:
    """``R v``: (N, 3, 3) G_R_B and (N, 3) body FRD vectors -> (N, 3) world NED."""
    out: FloatArray = np.einsum("nij,nj->ni", rotation, v_body)
    return out
