"""What every estimator adapter shares: the inputs prepared from a flight log, the output, and the errors.

Frames and units: body FRD and world NED as in the rest of the project; forces in N, torques in N·m about the CoM,
time in int64 ns on the IMU's stamps (every estimator's output has one row per IMU sample).

Inputs are prepared lazily and once per log (:class:`FlightInputs`): an estimator asks for what its model needs and
gets a :class:`~replay.errors.MissingStreamError` naming the stream when the log does not have it, so the other
estimators of a comparison still run.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from palletrone_logs import FlightLog
from palletrone_logs.model import Stream
from replay.errors import MissingStreamError, ReplayError
from replay.estimate import hold
from replay.flight import FlightAnalysis
from replay.params import Params
from replay.rotations import euler_from_matrix, matrix_from_quat

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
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

    def __init__(self, log: FlightLog | FlightAnalysis, params: Params | None = None) -> None:
        self.flight = FlightAnalysis.of(log, params)  # the flight's one cleaning, clock, applied wrench and replay
        self.log = self.flight.log
        self.params = self.flight.params  # at the flight's own rate
        self.source = self.flight.source

    @classmethod
    def of(cls, flight: FlightAnalysis) -> FlightInputs:
        """The flight's one set of inputs, shared by every estimator run on it (one started early in a thread of its
        own and the comparison's: the pose held onto the IMU stamps once, not once per thread)."""
        return flight.cached("ident.estimators.inputs", lambda: cls(flight))

    # -- required by every estimator ------------------------------------------------------------------------------
    @cached_property
    def _imu(self) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        self.flight.imu  # noqa: B018 - the one check (and message) of the flight's analysis: imu with accel_*, gyro_*
        f, g = self.flight.f_imu, self.flight.gyro
        if len(f) < 2:
            raise MissingStreamError(f"{self.source}: stream 'imu' has {len(f)} sample(s); the estimators need >= 2")
        for name, x in (("accel", f), ("gyro", g)):
            if not np.all(np.isfinite(x)):
                raise MissingStreamError(f"{self.source}: stream 'imu' has non-finite {name}_* samples (unmapped or "
                                         f"missing channels)")
        return self.flight.t_ns, f, g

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

    @property
    def dt(self) -> float:
        """s, the flight's sample interval (:attr:`replay.flight.FlightAnalysis.clock`: the mean IMU interval)."""
        return self.flight.clock.dt_s

    @property
    def _applied(self) -> tuple[FloatArray, str]:
        return self.flight.applied

    @property
    def applied(self) -> FloatArray:
        """(N, 6) N, N·m body FRD: the wrench that produced each IMU sample (``replay.estimate.applied_wrench``)."""
        return self._applied[0]

    @property
    def wrench_source(self) -> str:
        return self._applied[1]

    # -- pose and velocity (held onto the IMU stamps) ---------------------------------------------------------------
    @cached_property
    def _pose_stream(self) -> Stream:
        log = self.log
        if "pose" not in log or not log["pose"].has("x", "y", "z", "qw", "qx", "qy", "qz") or len(log["pose"]) == 0:
            raise MissingStreamError(f"{self.source}: needs stream 'pose' (x, y, z, qw..qz) for this estimator's "
                                     f"model; the log has {list(log)}")
        return log["pose"]

    def _held_pose(self, a: int, b: int) -> tuple[FloatArray, FloatArray]:
        """The position (b - a, 3) m world NED and unit quaternion (b - a, 4) of the last pose sample at the IMU
        stamps ``a`` … ``b`` - 1 (row by row: a window's rows equal the whole flight's)."""
        p = self._pose_stream
        pt = np.asarray(p.t_ns)
        t = self.t_ns[a:b]
        pos = hold(pt, p.columns("x", "y", "z"), t)
        q = hold(pt, p.columns("qw", "qx", "qy", "qz"), t)
        return pos, q / np.linalg.norm(q, axis=1, keepdims=True)

    @cached_property
    def _pose(self) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
        if "_quat" in self.__dict__:
            return self._held_pose(0, self.n)[0], self._quat, self.pose_new
        pos, q = self._held_pose(0, self.n)
        self.__dict__["_quat"] = q  # one quaternion array for the rotation and the pose
        return pos, q, self.pose_new

    @cached_property
    def _quat(self) -> FloatArray:
        """(N, 4) the held pose's unit quaternion ``qw qx qy qz`` at each IMU stamp (the rotation's, without the
        position: ~14 MB less for 10 minutes at 1 kHz where only the attitude is needed)."""
        return self._held_pose(0, self.n)[1]

    @cached_property
    def pose_new(self) -> NDArray[np.bool_]:
        """(N,) True where a new pose sample arrived since the previous IMU stamp."""
        pt = np.asarray(self._pose_stream.t_ns)
        # a new pose sample reached the estimator at IMU sample k if one is stamped in (t_{k-1}, t_k]
        idx = np.searchsorted(pt, self.t_ns, side="right")
        new: NDArray[np.bool_] = np.diff(np.concatenate([[0], idx])) > 0
        return new

    POSE_CACHES = ("_pose", "_quat", "rotation", "euler", "velocity", "_yaw")
    """The cached pose-derived inputs, held onto the IMU stamps (~60 MB for 10 minutes at 1 kHz)."""

    def release_pose(self) -> None:
        """Forget :data:`POSE_CACHES` (recomputed if asked again): once every estimator has run, the comparison's
        figures need none of them (the review's peak memory, issue 12)."""
        for key in self.POSE_CACHES:
            self.__dict__.pop(key, None)

    @property
    def position(self) -> FloatArray:
        """(N, 3) m, world NED, the last pose sample at each IMU stamp."""
        return self._pose[0]

    @cached_property
    def rotation(self) -> Rotations:
        """G_R_B (body FRD -> world NED) of the held pose quaternion at each IMU stamp: (N, 3, 3) matrices made a
        piece at a time (:class:`Rotations`), not held for the whole flight (43 MB for 10 minutes at 1 kHz)."""
        return Rotations(self._quat)

    @cached_property
    def euler(self) -> FloatArray:
        """(N, 3) rad, ZYX roll, pitch, yaw of the held pose, yaw unwrapped."""
        e = np.empty((self.n, 3))
        for a, b, R in self.rotation.pieces():
            e[a:b] = euler_from_matrix(R)
        e[:, 2] = np.unwrap(e[:, 2])
        return e

    @cached_property
    def _yaw(self) -> FloatArray:
        """(N,) rad, the held pose's ZYX yaw, unwrapped over the flight (:attr:`euler`'s third column)."""
        if "euler" in self.__dict__:
            return np.asarray(self.euler[:, 2])
        y = np.empty(self.n)
        for a in range(0, self.n, PIECE):
            b = min(self.n, a + PIECE)
            y[a:b] = euler_from_matrix(matrix_from_quat(self._quat_rows(a, b)))[:, 2]
        out: FloatArray = np.unwrap(y)
        return out

    def _quat_rows(self, a: int, b: int) -> FloatArray:
        # _pose holds its quaternions as _quat: one of the two cached means _quat is
        return self._quat[a:b] if "_quat" in self.__dict__ else self._held_pose(a, b)[1]

    def position_rows(self, a: int, b: int) -> FloatArray:
        """:attr:`position`'s rows ``a`` … ``b`` - 1 (b - a, 3) m world NED, equal to the whole flight's, without
        holding the whole flight's pose when it is not held yet (the UKF's window by window, issue 12)."""
        return self._pose[0][a:b] if "_pose" in self.__dict__ else self._held_pose(a, b)[0]

    def euler_rows(self, a: int, b: int) -> FloatArray:
        """:attr:`euler`'s rows ``a`` … ``b`` - 1 (b - a, 3) rad, equal to the whole flight's, without holding the
        whole flight's (only its unwrapped yaw (N,)) when it is not held yet."""
        if "euler" in self.__dict__:
            return self.euler[a:b]
        e = euler_from_matrix(matrix_from_quat(self._quat_rows(a, b)))
        e[:, 2] = self._yaw[a:b]
        return e

    def first_rotation(self) -> FloatArray:
        """(3, 3) G_R_B of the held pose at the first IMU stamp (``rotation[0]``, without holding the flight's)."""
        out: FloatArray = matrix_from_quat(self._quat_rows(0, 1))[0]
        return out

    @cached_property
    def velocity(self) -> FloatArray:
        """(N, 3) m/s, world NED, the last velocity sample at each IMU stamp: the logged ``velocity``, or the one
        derived from the pose when the log has none (:attr:`replay.flight.FlightAnalysis.velocity`)."""
        v = self.flight.velocity
        return hold(v.t_ns, v.v, self.t_ns)

    @property
    def first_velocity(self) -> FloatArray:
        """(3,) m/s, world NED: :attr:`velocity` at the first IMU stamp, without holding the whole flight's when it is
        not held yet (the UKF's prior needs only this sample)."""
        if "velocity" in self.__dict__:
            return np.asarray(self.velocity[0])
        v = self.flight.velocity
        first: FloatArray = hold(v.t_ns, v.v, self.t_ns[:1])[0]
        return first

    @property
    def velocity_rate_hz(self) -> float:
        return self.flight.velocity.rate_hz

    @property
    def velocity_source(self) -> str:
        """``"velocity"`` or ``"derived from pose …"``."""
        return self.flight.velocity.source

    @property
    def velocity_samples(self) -> FloatArray:
        """(M, 3) m/s, world NED: the velocity's own samples (for its noise level)."""
        return self.flight.velocity.v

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
        """(3,) m, body FRD: ᴮp_h - ᴮp_c (Eq. 2), the profile's nominal (never the simulator's vehicle)."""
        out: FloatArray = np.asarray(self.params.nominal.handle_vector, dtype=float)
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


PIECE = 1 << 16  # samples per piece of the rotations (a few MB of matrices at a time)


class Rows:
    """(n, k) rows made on demand by ``make(a, b)`` -> (b - a, k): ``R[a:b]``, ``R[i]`` (k,), ``len(R)`` and
    ``np.asarray(R)`` (the whole (n, k), made then) — an input a loop takes a window at a time, not held whole."""

    def __init__(self, n: int, k: int, make: Callable[[int, int], FloatArray]) -> None:
        self.n, self.k, self.make = n, k, make

    def __len__(self) -> int:
        return self.n

    @property
    def shape(self) -> tuple[int, int]:
        return self.n, self.k

    def __getitem__(self, idx: int | slice) -> FloatArray:
        if isinstance(idx, slice):
            a, b, step = idx.indices(self.n)
            return self.make(a, max(a, b)) if step == 1 else self.make(0, self.n)[idx]
        i = idx + self.n if idx < 0 else idx
        if not 0 <= i < self.n:
            raise IndexError(f"row {idx} of {self.n}")
        row: FloatArray = self.make(i, i + 1)[0]
        return row

    def __array__(self, dtype: object = None, copy: object = None) -> FloatArray:
        out = self.make(0, self.n)
        if dtype is not None:
            out = np.asarray(out, dtype=dtype)  # type: ignore[call-overload]
        return out


class Rotations:
    """G_R_B (body FRD -> world NED) of ``q`` (N, 4) unit quaternions ``qw qx qy qz``, as (3, 3) matrices made on
    demand: ``R[k]`` (3, 3), ``R[a:b]`` (b - a, 3, 3), :meth:`pieces` for the whole flight piece by piece."""

    def __init__(self, q: FloatArray) -> None:
        self.q = q

    def __len__(self) -> int:
        return len(self.q)

    def __getitem__(self, idx: int | slice) -> FloatArray:
        return matrix_from_quat(self.q[idx])

    def pieces(self) -> Iterator[tuple[int, int, FloatArray]]:
        """``(a, b, R[a:b])`` over the flight, :data:`PIECE` samples each."""
        for a in range(0, len(self.q), PIECE):
            b = min(len(self.q), a + PIECE)
            yield a, b, matrix_from_quat(self.q[a:b])


def _rotate(rotation: FloatArray | Rotations, v: FloatArray, spec: str, out: FloatArray | None) -> FloatArray:
    if not isinstance(rotation, Rotations):
        res: FloatArray = np.einsum(spec, rotation, v, out=out)
        return res
    res = np.empty((len(v), 3)) if out is None else out
    for a, b, R in rotation.pieces():
        res[a:b] = np.einsum(spec, R, v[a:b])
    return res


def to_body(rotation: FloatArray | Rotations, v_world: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """``R^T v``: (N, 3, 3) G_R_B (or :class:`Rotations`) and (N, 3) world NED vectors -> (N, 3) body FRD (into
    ``out`` (N, 3) when given)."""
    return _rotate(rotation, v_world, "nji,nj->ni", out)


def to_world(rotation: FloatArray | Rotations, v_body: FloatArray, out: FloatArray | None = None) -> FloatArray:
    """``R v``: (N, 3, 3) G_R_B (or :class:`Rotations`) and (N, 3) body FRD vectors -> (N, 3) world NED (into
    ``out`` (N, 3) when given)."""
    return _rotate(rotation, v_body, "nij,nj->ni", out)


def rms_diff(a: FloatArray, b: FloatArray, rows: BoolArray) -> FloatArray:
    """Per column, the RMS of ``a - b`` (N, k) over ``rows`` (N,) (NaN where ``rows`` has none): a column at a time,
    so no (N, k) temporaries beside the estimators' outputs (the review's memory)."""
    n = int(np.count_nonzero(rows))
    if n == 0:
        return np.full(a.shape[1], np.nan)
    out = np.empty(a.shape[1])
    off = ~rows
    for j in range(a.shape[1]):  # zeros off ``rows`` and a dot product: ~3.5x faster than a boolean gather
        d = np.subtract(a[:, j], b[:, j])
        d[off] = 0.0
        out[j] = np.sqrt(np.dot(d, d) / n)
    return out
