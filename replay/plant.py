"""6-DoF rigid-body plant of the Palletrone (Eq. 1-2) with actuators and sensors, for step-by-step simulation.

State (world NED, body FRD): CoM position ``p`` m and velocity ``v`` m/s in the world, attitude quaternion ``q``
(scalar-first, G_R_B), body rate ``omega`` rad/s, and the actual rotor thrusts (N) and tilts (rad), which follow the
commands through first-order lags (exact zero-order-hold update ``x += (cmd - x)(1 - exp(-h/tau))``).

Forces: the allocation's forward map gives ``F_p`` and the torque about the body origin ``T_o``; about the CoM
``T_p = T_o - p_c x F_p``. The human wrench ``(H_f, H_t)`` (body FRD) acts at the handle, Eq. (2):
``F = F_p + H_f``, ``T = T_p + H_t + (p_h - p_c) x H_f``. Eq. (1): ``m v' = R F + m g e_z``,
``J omega' = T - omega x J omega``; integrated with RK4 in ``substeps`` sub-steps of each control period, the
actuators held at their exact mean over the sub-step (the lags' closed-form response averaged), which makes the
held wrench second-order accurate. One sub-step (the default) is converged at 1 kHz: against sixteen it differs by
~1 µm in position on a vigorous manoeuvre (holding the sub-step's *initial* actuators instead, the error is
first-order: ~1 mm with one sub-step, 0.6 mm with two); ``tests/replay/test_physics.py::test_one_substep_is_converged``.

Cargo (:class:`Cargo`) adds a point mass on the body: total mass, CoM and inertia (parallel-axis theorem) change.

Sensors (:class:`Measurement`): IMU at the CoM, specific force ``F/m`` (body FRD, ``(0, 0, -g)`` at rest) and gyro,
each with a constant bias and white noise; IMU attitude with noise; pose (body-origin position and velocity, world
NED) at ``pose_rate_hz`` with ``pose_latency_s`` latency.

Noise has a fixed layout, :data:`NOISE_LAYOUT`: 15 values per sample (accel, gyro, attitude, position, velocity,
3 each), standard normals scaled by :attr:`Plant.noise_std`. :meth:`Plant.draw_noise` draws a whole run at once,
the IMU's every sample and the pose's once per pose frame (:meth:`Plant.draw_noise`), so any implementation given that
array uses the same noise; the layout does not depend on which standard deviations are zero.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.allocation import Allocator
from replay.params import Params
from replay.rotations import euler_from_matrix, matrix_from_quat, quat_multiply

__all__ = ["NOISE_LAYOUT", "Cargo", "Measurement", "Plant", "PlantState", "SensorNoise"]

FloatArray = NDArray[np.float64]
_Rigid = tuple[FloatArray, FloatArray, FloatArray, FloatArray]  # p, v, q, omega

NOISE_LAYOUT: tuple[str, ...] = ("accel", "gyro", "attitude", "position", "velocity")
"""Columns of one sample of sensor noise, 3 each (accel x, y, z, then gyro x, y, z, ...): 15 values."""


@dataclass(frozen=True)
class Cargo:
    """Point-mass cargo: ``mass`` kg at ``position`` m (body FRD, relative to the body origin)."""

    mass: float = 0.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)


class PlantState(NamedTuple):
    p: FloatArray  # (3,) m, CoM position, world NED
    v: FloatArray  # (3,) m/s, CoM velocity, world NED
    q: FloatArray  # (4,) unit quaternion, scalar-first, G_R_B
    omega: FloatArray  # (3,) rad/s, body FRD
    thrust: FloatArray  # (4,) N, actual rotor thrusts
    tilt: FloatArray  # (4,) rad, actual servo angles
    pose_buffer: FloatArray  # (n_latency + 1, 6): delayed pose samples, newest last
    step_index: int


@dataclass(frozen=True)
class SensorNoise:
    """The sensor noise of a run, drawn up front so that every engine sees the same.

    imu : ndarray (n, 9) float32, standard normals of the accelerometer, gyro and attitude (new every sample)
    pose : ndarray (ceil(n / every), 6) float32, standard normals of the pose position and velocity (one per pose
        frame, held for its ``every`` control samples)
    std : ndarray (15,) standard deviations in :data:`NOISE_LAYOUT` order (m/s^2, rad/s, rad, m, m/s)

    Sample k in physical units (double precision): ``imu[k] * std[:9]`` then ``pose[k // every] * std[9:]``.
    """

    imu: NDArray[np.float32]
    pose: NDArray[np.float32]
    std: FloatArray
    every: int

    def __len__(self) -> int:
        return int(self.imu.shape[0])

    def row(self, k: int) -> FloatArray:
        """Sample ``k``, (15,) in :data:`NOISE_LAYOUT` order and physical units."""
        out: FloatArray = np.concatenate([self.imu[k] * self.std[:9], self.pose[k // self.every] * self.std[9:]])
        return out

    def physical(self) -> FloatArray:
        """Every sample, (n, 15) in :data:`NOISE_LAYOUT` order and physical units."""
        n = len(self)
        out = np.empty((n, 3 * len(NOISE_LAYOUT)))
        out[:, :9] = self.imu * self.std[:9]
        out[:, 9:] = np.repeat(self.pose * self.std[9:], self.every, axis=0)[:n]
        return out


class Measurement(NamedTuple):
    f_imu: FloatArray  # (3,) m/s^2 specific force, body FRD
    gyro: FloatArray  # (3,) rad/s, body FRD
    euler: FloatArray  # (3,) rad (phi, theta, psi) from the IMU
    position: FloatArray  # (3,) m body-origin position, world NED (delayed)
    velocity: FloatArray  # (3,) m/s, world NED (delayed)


@dataclass(frozen=True)
class Plant:
    """Rigid body + actuators + sensors built from :class:`Params` and an optional :class:`Cargo`.

    ``ideal_sensors=True`` removes noise, bias and latency (used by the physics tests).
    """

    mass: float
    com: FloatArray
    inertia: FloatArray
    handle: FloatArray
    gravity: float
    allocator: Allocator
    motor_tau: float
    servo_tau: float
    dt: float
    substeps: int
    accel_bias: FloatArray
    gyro_bias: FloatArray
    accel_std: float
    gyro_std: float
    attitude_std: float
    position_std: float
    velocity_std: float
    pose_every: int
    pose_latency_steps: int

    @classmethod
    def from_params(
        cls, params: Params, cargo: Cargo | None = None, *, ideal_sensors: bool = False, substeps: int = 1
    ) -> Plant:
        veh, sen = params.vehicle, params.sensors
        c = cargo or Cargo()
        m0, mc = veh.mass, c.mass
        r0, rc = np.asarray(veh.com, dtype=float), np.asarray(c.position, dtype=float)
        m = m0 + mc
        com = (m0 * r0 + mc * rc) / m
        d0, dc = r0 - com, rc - com
        J = (
            np.diag(veh.inertia)
            + m0 * (d0 @ d0 * np.eye(3) - np.outer(d0, d0))
            + mc * (dc @ dc * np.eye(3) - np.outer(dc, dc))
        )
        dt = params.loop.dt
        ideal = ideal_sensors
        return cls(
            mass=m,
            com=com,
            inertia=J,
            handle=np.asarray(veh.handle, dtype=float),
            gravity=veh.gravity,
            allocator=Allocator.from_geometry(veh.rotors),
            motor_tau=veh.rotors.motor_time_constant,
            servo_tau=veh.rotors.servo_time_constant,
            dt=dt,
            substeps=substeps,
            accel_bias=np.zeros(3) if ideal else np.asarray(sen.accel_bias, dtype=float),
            gyro_bias=np.zeros(3) if ideal else np.asarray(sen.gyro_bias, dtype=float),
            accel_std=0.0 if ideal else sen.accel_noise_std,
            gyro_std=0.0 if ideal else sen.gyro_noise_std,
            attitude_std=0.0 if ideal else sen.attitude_noise_std,
            position_std=0.0 if ideal else sen.position_noise_std,
            velocity_std=0.0 if ideal else sen.velocity_noise_std,
            pose_every=max(1, round(params.loop.rate_hz / sen.pose_rate_hz)),
            pose_latency_steps=0 if ideal else round(sen.pose_latency_s / dt),
        )

    def reloaded(self, params: Params, cargo: Cargo | None) -> Plant:
        """This plant's sensors and integration on the body of ``params`` carrying ``cargo`` (``None``: unloaded)."""
        return replace(
            Plant.from_params(params, cargo, substeps=self.substeps),
            accel_bias=self.accel_bias,
            gyro_bias=self.gyro_bias,
            accel_std=self.accel_std,
            gyro_std=self.gyro_std,
            attitude_std=self.attitude_std,
            position_std=self.position_std,
            velocity_std=self.velocity_std,
            pose_latency_steps=self.pose_latency_steps,
        )

    def transfer_state(self, new: Plant, state: PlantState) -> PlantState:
        """``state`` of this plant as a state of ``new``: the body origin and its velocity stay where they are, the
        CoM moves with the new mass distribution."""
        R = matrix_from_quat(state.q)
        origin = state.p - R @ self.com
        v_origin = state.v + R @ np.cross(state.omega, -self.com)
        p = origin + R @ new.com
        v = v_origin + R @ np.cross(state.omega, new.com)
        return state._replace(p=p, v=v)

    def with_cargo(self, params: Params, cargo: Cargo | None, state: PlantState) -> tuple[Plant, PlantState]:
        """This plant with ``cargo`` loaded (or removed) at ``state``: the body origin and its velocity stay where
        they are, the CoM moves with the new mass distribution (cargo placed gently, no impulse)."""
        new = self.reloaded(params, cargo)
        return new, self.transfer_state(new, state)

    # -- state --------------------------------------------------------------------------------------------------------

    def hover_state(self, position: ArrayLike = (0.0, 0.0, 0.0), yaw: float = 0.0) -> PlantState:
        """At rest at body-origin ``position`` (world NED) with ``yaw``, rotors at the hover thrust of this mass."""
        q = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        R = matrix_from_quat(q)
        p = np.asarray(position, dtype=float) + R @ self.com
        res = self.allocator.inverse(
            np.array([0.0, 0.0, -self.mass * self.gravity, *np.cross(self.com, [0, 0, -self.mass * self.gravity])])
        )
        pose = np.concatenate([np.asarray(position, dtype=float), np.zeros(3)])
        buf = np.tile(pose, (self.pose_latency_steps + 1, 1))
        return PlantState(p, np.zeros(3), q, np.zeros(3), res.thrust[0], res.tilt[0], buf, 0)

    # -- dynamics -----------------------------------------------------------------------------------------------------

    def lag_factors(self) -> tuple[float, float, float]:
        """Sub-step ``h`` s and the exact ZOH factors ``1 - exp(-h/tau)`` of the motor and servo lags."""
        h = self.dt / self.substeps
        a_m = 1.0 - float(np.exp(-h / self.motor_tau)) if self.motor_tau > 0 else 1.0
        a_s = 1.0 - float(np.exp(-h / self.servo_tau)) if self.servo_tau > 0 else 1.0
        return h, a_m, a_s

    def mean_lag_factors(self) -> tuple[float, float]:
        """Factors ``c = 1 - (tau/h)(1 - exp(-h/tau))`` of the motor and servo lags: over a sub-step the lag's exact
        mean is ``x + (cmd - x) c`` (the integral of ``cmd + (x - cmd) exp(-t/tau)`` over ``[0, h]``, divided by h)."""
        h = self.dt / self.substeps

        def c(tau: float) -> float:
            return 1.0 - tau / h * -float(np.expm1(-h / tau)) if tau > 0 else 1.0

        return c(self.motor_tau), c(self.servo_tau)

    def body_wrench(
        self, thrust: ArrayLike, tilt: ArrayLike, human: ArrayLike, external: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray]:
        """Total force ``F`` (N) and torque about the CoM ``T`` (N m), body FRD (Eq. 2).

        ``human`` (6,) = ``(H_f, H_t)`` body FRD, applied at the handle; ``external`` (3,) N body FRD, a force that
        acts at the CoM (wind, a tether), i.e. one that is *not* applied at the handle.
        """
        W = self.allocator.forward(thrust, tilt)
        F_p, T_o = W[:3], W[3:]
        H_f, H_t = np.asarray(human[:3], dtype=float), np.asarray(human[3:], dtype=float)  # type: ignore[index]
        F = F_p + H_f  # Eq. (2)
        if external is not None:
            F = F + np.asarray(external, dtype=float)
        T = T_o - np.cross(self.com, F_p) + H_t + np.cross(self.handle - self.com, H_f)  # Eq. (2)
        return F, T

    def _deriv(self, s: _Rigid, F: FloatArray, T: FloatArray) -> _Rigid:
        _, v, q, w = s
        R = matrix_from_quat(q)
        dv: FloatArray = R @ F / self.mass + np.array([0.0, 0.0, self.gravity])  # Eq. (1): R F = m X'' - m g
        dq = 0.5 * quat_multiply(q, np.array([0.0, *w]))
        gyroscopic = np.cross(w, self.inertia @ w)
        J_dw = T - gyroscopic  # Eq. (1): T = J W' + W x J W
        dw: FloatArray = np.asarray(np.linalg.solve(self.inertia, J_dw), dtype=float)
        return v, dv, dq, dw

    def _rk4(self, s: _Rigid, F: FloatArray, T: FloatArray, h: float) -> _Rigid:
        def add(a: _Rigid, k: _Rigid, c: float) -> _Rigid:
            return a[0] + c * k[0], a[1] + c * k[1], a[2] + c * k[2], a[3] + c * k[3]

        k1 = self._deriv(s, F, T)
        k2 = self._deriv(add(s, k1, h / 2), F, T)
        k3 = self._deriv(add(s, k2, h / 2), F, T)
        k4 = self._deriv(add(s, k3, h), F, T)
        p, v, q, w = (s[i] + h / 6 * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i]) for i in range(4))
        return p, v, q / np.linalg.norm(q), w

    def step(
        self,
        state: PlantState,
        thrust_cmd: ArrayLike,
        tilt_cmd: ArrayLike,
        human: ArrayLike,
        external_world: ArrayLike | None = None,
    ) -> PlantState:
        """Advance one control period ``dt`` with commands held (ZOH), the human wrench (6,) body FRD held, and an
        optional force ``external_world`` (3,) N world NED at the CoM held (rotated into the body at each sub-step)."""
        h, a_m, a_s = self.lag_factors()
        c_m, c_s = self.mean_lag_factors()
        F_cmd, th_cmd = np.asarray(thrust_cmd, dtype=float), np.asarray(tilt_cmd, dtype=float)
        thrust, tilt = state.thrust, state.tilt
        s: _Rigid = (state.p, state.v, state.q, state.omega)
        for _ in range(self.substeps):
            ext = None if external_world is None else matrix_from_quat(s[2]).T @ np.asarray(external_world, float)
            # the actuators' mean over the sub-step (exact for the lags) makes the held wrench second-order accurate
            F, T = self.body_wrench(thrust + (F_cmd - thrust) * c_m, tilt + (th_cmd - tilt) * c_s, human, ext)
            s = self._rk4(s, F, T, h)
            thrust = thrust + (F_cmd - thrust) * a_m  # first-order motor lag, exact ZOH update
            tilt = tilt + (th_cmd - tilt) * a_s  # first-order servo lag
        p, v, q, w = s
        k = state.step_index + 1
        buf = state.pose_buffer
        if k % self.pose_every == 0:
            R = matrix_from_quat(q)
            pose = np.concatenate([p - R @ self.com, v + R @ np.cross(w, -self.com)])
            buf = np.vstack([buf[1:], pose])
        return PlantState(p, v, q, w, thrust, tilt, buf, k)

    # -- sensors ------------------------------------------------------------------------------------------------------

    @property
    def noise_std(self) -> FloatArray:
        """(15,) standard deviations in :data:`NOISE_LAYOUT` order (m/s^2, rad/s, rad, m, m/s)."""
        stds = (self.accel_std, self.gyro_std, self.attitude_std, self.position_std, self.velocity_std)
        return np.repeat(np.asarray(stds, dtype=float), 3)

    def sample_noise(self, rng: np.random.Generator, n: int) -> SensorNoise:
        """Sensor noise of ``n`` samples as drawn (:class:`SensorNoise`): standard normals in single precision (twice
        as fast; seven digits are plenty for sensor noise), first the IMU block (n, 9), then the pose block
        (ceil(n / pose_every), 6), scaled by :attr:`noise_std` in double where they are used."""
        imu = rng.standard_normal((n, 9), dtype=np.float32)
        pose = rng.standard_normal((-(-n // self.pose_every), 6), dtype=np.float32)
        return SensorNoise(imu, pose, self.noise_std, self.pose_every)

    def draw_noise(self, rng: np.random.Generator, n: int) -> FloatArray:
        """Sensor noise of ``n`` samples, (n, 15) in :data:`NOISE_LAYOUT` order and physical units:
        :meth:`sample_noise`'s, row by row. The IMU's (accel, gyro, attitude) is new every sample; the pose's
        (position, velocity) is new with every pose sample (each ``pose_every``-th control sample, when the next
        motion-capture frame arrives) and held in between, as the frame it belongs to is."""
        return self.sample_noise(rng, n).physical()

    def measure(
        self,
        state: PlantState,
        human: ArrayLike,
        rng: np.random.Generator | None = None,
        external_world: ArrayLike | None = None,
        *,
        noise: ArrayLike | None = None,
    ) -> Measurement:
        """Sensor readings at ``state`` (the human wrench (6,) and any external force enter the specific force).

        ``noise``: this sample's (15,) row of :meth:`draw_noise`; else one row is drawn from ``rng``; else none."""
        ext = None if external_world is None else matrix_from_quat(state.q).T @ np.asarray(external_world, float)
        F, _ = self.body_wrench(state.thrust, state.tilt, human, ext)
        if noise is not None:
            nz = np.asarray(noise, dtype=float)
        elif rng is not None:
            nz = self.sample_noise(rng, 1).row(0)
        else:
            nz = np.zeros(3 * len(NOISE_LAYOUT))
        f_imu = F / self.mass + self.accel_bias + nz[0:3]  # specific force, body FRD
        gyro = state.omega + self.gyro_bias + nz[3:6]
        euler = euler_from_matrix(matrix_from_quat(state.q)) + nz[6:9]
        pose = state.pose_buffer[0]
        return Measurement(f_imu, gyro, euler, pose[:3] + nz[9:12], pose[3:] + nz[12:15])
