"""6-DoF rigid-body plant of the Palletrone (Eq. 1-2) with actuators and sensors, for step-by-step simulation.

State (world NED, body FRD): CoM position ``p`` m and velocity ``v`` m/s in the world, attitude quaternion ``q``
(scalar-first, G_R_B), body rate ``omega`` rad/s, and the actual rotor thrusts (N) and tilts (rad), which follow the
commands through first-order lags (exact zero-order-hold update ``x += (cmd - x)(1 - exp(-h/tau))``).

Forces: the allocation's forward map gives ``F_p`` and the torque about the body origin ``T_o``; about the CoM
``T_p = T_o - p_c x F_p``. The human wrench ``(H_f, H_t)`` (body FRD) acts at the handle, Eq. (2):
``F = F_p + H_f``, ``T = T_p + H_t + (p_h - p_c) x H_f``. Eq. (1): ``m v' = R F + m g e_z``,
``J omega' = T - omega x J omega``; integrated with RK4 in ``substeps`` sub-steps of each control period.

Cargo (:class:`Cargo`) adds a point mass on the body: total mass, CoM and inertia (parallel-axis theorem) change.

Sensors (:class:`Measurement`): IMU at the CoM, specific force ``F/m`` (body FRD, ``(0, 0, -g)`` at rest) and gyro,
each with a constant bias and white noise from a seeded ``numpy.random.Generator``; IMU attitude with noise; pose
(body-origin position and velocity, world NED) at ``pose_rate_hz`` with ``pose_latency_s`` latency.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.allocation import Allocator
from replay.params import Params
from replay.rotations import euler_from_matrix, matrix_from_quat, quat_multiply

__all__ = ["Cargo", "Measurement", "Plant", "PlantState"]

FloatArray = NDArray[np.float64]
_Rigid = tuple[FloatArray, FloatArray, FloatArray, FloatArray]  # p, v, q, omega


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
        cls, params: Params, cargo: Cargo | None = None, *, ideal_sensors: bool = False, substeps: int = 2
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

    def body_wrench(self, thrust: ArrayLike, tilt: ArrayLike, human: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Total force ``F`` (N) and torque about the CoM ``T`` (N m), body FRD (Eq. 2).

        ``human`` (6,) = ``(H_f, H_t)`` body FRD, applied at the handle.
        """
        W = self.allocator.forward(thrust, tilt)
        F_p, T_o = W[:3], W[3:]
        H_f, H_t = np.asarray(human[:3], dtype=float), np.asarray(human[3:], dtype=float)  # type: ignore[index]
        F = F_p + H_f  # Eq. (2)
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

    def step(self, state: PlantState, thrust_cmd: ArrayLike, tilt_cmd: ArrayLike, human: ArrayLike) -> PlantState:
        """Advance one control period ``dt`` with commands held (ZOH) and the human wrench (6,) body FRD held."""
        h = self.dt / self.substeps
        a_m = 1.0 - np.exp(-h / self.motor_tau) if self.motor_tau > 0 else 1.0
        a_s = 1.0 - np.exp(-h / self.servo_tau) if self.servo_tau > 0 else 1.0
        F_cmd, th_cmd = np.asarray(thrust_cmd, dtype=float), np.asarray(tilt_cmd, dtype=float)
        thrust, tilt = state.thrust, state.tilt
        s: _Rigid = (state.p, state.v, state.q, state.omega)
        for _ in range(self.substeps):
            F, T = self.body_wrench(thrust, tilt, human)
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

    def measure(self, state: PlantState, human: ArrayLike, rng: np.random.Generator | None = None) -> Measurement:
        """Sensor readings at ``state`` (the human wrench (6,) enters the specific force)."""
        F, _ = self.body_wrench(state.thrust, state.tilt, human)

        def noise(std: float, n: int) -> FloatArray:
            return rng.normal(0.0, std, n) if (rng is not None and std > 0) else np.zeros(n)

        f_imu = F / self.mass + self.accel_bias + noise(self.accel_std, 3)  # specific force, body FRD
        gyro = state.omega + self.gyro_bias + noise(self.gyro_std, 3)
        euler = euler_from_matrix(matrix_from_quat(state.q)) + noise(self.attitude_std, 3)
        pose = state.pose_buffer[0]
        return Measurement(
            f_imu, gyro, euler, pose[:3] + noise(self.position_std, 3), pose[3:] + noise(self.velocity_std, 3)
        )
