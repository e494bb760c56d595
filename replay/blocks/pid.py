"""PID cascades (paper Fig. 4, Eq. 10-11).

Each PID has Table I's form ``(D s^2 + P s + I)/s`` made proper with a derivative filter:
``K(s) = P + I/s + D s/(s/wd + 1)``, ``wd = params.pid.derivative_cutoff`` rad/s, acting on the error
(reference - measurement). It is discretized with ``params.loop.discretization`` at ``params.loop.dt``. The output
is clamped to ``+-limit`` *after* the linear filter (no anti-windup), identically in ``step`` and ``run``.

Translational cascade (world NED): ``v* = K_tp (x_ref - x)``, ``a* = K_tv (v* - v)``,
``F*_world = m_bar (a* - g e_z)`` (gravity feed-forward; Eq. 1 ``R F = m X'' - m g``), ``F*_body = R^T F*_world``.
Eq. (10)'s ``m_bar K_tv (K_tp + s)`` is this loop.

Rotational cascade (small angles): attitude error ``(0 - phi, 0 - theta, wrap(psi_ref - psi))`` (roll and pitch
references are zero), ``omega* = K_rp e``, ``alpha* = K_rv (omega* - omega)``, ``T* = J_r alpha*`` (body FRD).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.lti import LinearFilter, pid_tf
from replay.params import Params, PidGains
from replay.rotations import matrix_from_euler, wrap_angle

__all__ = ["PidBlock", "RotationalCascade", "TranslationalCascade"]

FloatArray = NDArray[np.float64]
CascadeState = tuple[FloatArray, FloatArray]


@dataclass(frozen=True)
class PidBlock:
    """``k`` independent PIDs on the error ``e`` (N, k); output clamped to ``+-limit`` (k,)."""

    filter: LinearFilter
    limit: FloatArray

    @classmethod
    def from_gains(cls, gains: list[PidGains], derivative_cutoff: float, dt: float, method: str, name: str) -> PidBlock:
        tfs = [pid_tf(g.D, g.P, g.I, derivative_cutoff) for g in gains]
        return cls(LinearFilter.diagonal(tfs, dt, method, name), np.array([g.limit for g in gains]))

    def initial_state(self) -> FloatArray:
        return self.filter.initial_state()

    def step(self, state: FloatArray, e: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One sample: error ``e`` (k,) -> clamped output (k,)."""
        state, y = self.filter.step(state, e)
        return state, np.clip(y, -self.limit, self.limit)

    def run(self, e: ArrayLike, state: FloatArray | None = None) -> FloatArray:
        """Whole record: error ``e`` (N, k) -> clamped output (N, k)."""
        return np.clip(self.filter.run(e, state), -self.limit, self.limit)


@dataclass(frozen=True)
class TranslationalCascade:
    """Position -> velocity -> force.

    Inputs ``u`` (12): x_ref (3) m world NED, x (3) m world NED, v (3) m/s world NED, euler (3) rad (phi, theta, psi).
    Outputs ``y`` (9): v* (3) m/s world, F*_world (3) N world NED, F*_body (3) N body FRD (before DOB compensation).
    """

    position: PidBlock
    velocity: PidBlock
    nominal_mass: float
    gravity: float

    @classmethod
    def from_params(cls, params: Params) -> TranslationalCascade:
        p, dt, method = params.pid, params.loop.dt, params.loop.discretization
        pos = [p.position.horizontal, p.position.horizontal, p.position.vertical]
        vel = [p.velocity.horizontal, p.velocity.horizontal, p.velocity.vertical]
        return cls(
            PidBlock.from_gains(pos, p.derivative_cutoff, dt, method, "position PID (K_tp)"),
            PidBlock.from_gains(vel, p.derivative_cutoff, dt, method, "velocity PID (K_tv)"),
            params.nominal.mass,
            params.vehicle.gravity,
        )

    def initial_state(self) -> CascadeState:
        return self.position.initial_state(), self.velocity.initial_state()

    def _force(self, a_cmd: FloatArray, euler: FloatArray) -> FloatArray:
        f_w = self.nominal_mass * a_cmd
        f_w[..., 2] -= self.nominal_mass * self.gravity  # Eq. (1): F = m_bar (a* - g), world NED
        f_b = np.einsum("...ji,...j->...i", matrix_from_euler(euler), f_w)  # body = R^T world
        return np.concatenate([f_w, f_b], axis=-1)

    def step(self, state: CascadeState, u: ArrayLike) -> tuple[CascadeState, FloatArray]:
        ua = np.asarray(u, dtype=float)
        sp, v_cmd = self.position.step(state[0], ua[0:3] - ua[3:6])  # K_tp (x_ref - x)
        sv, a_cmd = self.velocity.step(state[1], v_cmd - ua[6:9])  # K_tv (v* - v); m_bar K_tv (K_tp + s), Eq. (10)
        return (sp, sv), np.concatenate([v_cmd, self._force(a_cmd, ua[9:12])])

    def run(self, u: ArrayLike, state: CascadeState | None = None) -> FloatArray:
        ua = np.asarray(u, dtype=float)
        s0 = self.initial_state() if state is None else state
        v_cmd = self.position.run(ua[:, 0:3] - ua[:, 3:6], s0[0])  # K_tp (x_ref - x)
        a_cmd = self.velocity.run(v_cmd - ua[:, 6:9], s0[1])  # K_tv (v* - v); m_bar K_tv (K_tp + s), Eq. (10)
        return np.concatenate([v_cmd, self._force(a_cmd, ua[:, 9:12])], axis=1)


@dataclass(frozen=True)
class RotationalCascade:
    """Attitude -> rate -> torque.

    Inputs ``u`` (7): psi_ref rad, euler (3) rad (phi, theta, psi), omega (3) rad/s body FRD.
    Outputs ``y`` (6): omega* (3) rad/s body, T* (3) N m body FRD (before DOB compensation).
    """

    attitude: PidBlock
    rate: PidBlock
    rate_inertia: FloatArray

    @classmethod
    def from_params(cls, params: Params) -> RotationalCascade:
        p, dt, method = params.pid, params.loop.dt, params.loop.discretization
        att = [p.attitude.roll_pitch, p.attitude.roll_pitch, p.attitude.yaw]
        rate = [p.rate.roll_pitch, p.rate.roll_pitch, p.rate.yaw]
        return cls(
            PidBlock.from_gains(att, p.derivative_cutoff, dt, method, "attitude PID (K_rp)"),
            PidBlock.from_gains(rate, p.derivative_cutoff, dt, method, "rate PID (K_rv)"),
            np.asarray(params.pid.rate_inertia, dtype=float),
        )

    def initial_state(self) -> CascadeState:
        return self.attitude.initial_state(), self.rate.initial_state()

    @staticmethod
    def _attitude_error(u: FloatArray) -> FloatArray:
        e = -u[..., 1:4].copy()  # roll and pitch references are zero
        e[..., 2] = wrap_angle(u[..., 0] - u[..., 3])
        return e

    def step(self, state: CascadeState, u: ArrayLike) -> tuple[CascadeState, FloatArray]:
        ua = np.asarray(u, dtype=float)
        sa, w_cmd = self.attitude.step(state[0], self._attitude_error(ua))  # K_rp e
        sr, alpha = self.rate.step(state[1], w_cmd - ua[4:7])  # K_rv (omega* - omega)
        return (sa, sr), np.concatenate([w_cmd, self.rate_inertia * alpha])  # T* = J_r alpha*

    def run(self, u: ArrayLike, state: CascadeState | None = None) -> FloatArray:
        ua = np.asarray(u, dtype=float)
        s0 = self.initial_state() if state is None else state
        w_cmd = self.attitude.run(self._attitude_error(ua), s0[0])  # K_rp e
        alpha = self.rate.run(w_cmd - ua[:, 4:7], s0[1])  # K_rv (omega* - omega)
        return np.concatenate([w_cmd, self.rate_inertia * alpha], axis=1)  # T* = J_r alpha*
