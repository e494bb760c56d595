"""Admittance controller, Eq. (5)-(6), per channel x, y, z and yaw.

``K_adm(s) = 1/(M s^2 + D s)`` is realised as two cascaded linear filters with a rotation between them:

1. dead-zone on the estimated wrench (static, element-wise, :func:`replay.blocks.lti.deadzone`);
2. velocity filter ``1/(M s + D)`` per channel: body-frame reference velocity (x, y, z in m/s, yaw rate in rad/s);
3. the horizontal body velocity is rotated into the world by the *measured* yaw, ``v_w = Rz(psi) v_b`` (z and
   yaw rate are unchanged: roll and pitch are held at zero);
4. integrator ``1/s`` per channel: world NED reference position and reference yaw.

So a constant body-frame force F gives a reference that moves at ``F/D`` along the vehicle's current heading
(Eq. 9 with G_R_B). Both filters use ``params.loop.discretization`` at ``params.loop.dt``; for the Tustin, Euler and
backward-Euler methods the cascade equals the discretization of Eq. (5) itself.

Inputs ``u`` (5): ``W_hat`` = (f_x, f_y, f_z) N body FRD, tau_z N m, then measured yaw psi (rad).
Outputs ``y`` (8): (x, y, z) m world NED, psi_ref rad, (vx, vy, vz) m/s world NED, yaw-rate ref rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.lti import LinearFilter, deadzone, integrator_tf
from replay.params import Params
from replay.rotations import rotate_yaw

__all__ = ["AdmittanceBlock", "AdmittanceState"]

FloatArray = NDArray[np.float64]


class AdmittanceState(NamedTuple):
    velocity: FloatArray
    position: FloatArray


@dataclass(frozen=True)
class AdmittanceBlock:
    """Eq. (6): diag(K_adm^h, K_adm^h, K_adm^v, K_adm^y) with optional dead-zones. See the module docstring."""

    velocity: LinearFilter
    position: LinearFilter
    deadzone: FloatArray

    @classmethod
    def from_params(cls, params: Params) -> AdmittanceBlock:
        a = params.admittance
        axes = [a.horizontal, a.horizontal, a.vertical, a.yaw]
        dt, method = params.loop.dt, params.loop.discretization
        tfs = [(np.array([1.0]), np.array([ax.M, ax.D])) for ax in axes]
        vel = LinearFilter.diagonal(tfs, dt, method, "admittance")
        pos = LinearFilter.diagonal([integrator_tf()] * 4, dt, method, "admittance integrator")
        return cls(velocity=vel, position=pos, deadzone=np.array([ax.deadzone for ax in axes]))

    def initial_state(self, origin: ArrayLike = (0.0, 0.0, 0.0, 0.0)) -> AdmittanceState:
        """State whose reference starts at ``origin`` = (x, y, z) m world NED and psi rad.

        For a discretized integrator (denominator ``1 - z^-1``) at rest, the DF-II-T state equals the output.
        """
        pos = self.position.initial_state()
        pos[:, 0] = np.asarray(origin, dtype=float)
        return AdmittanceState(self.velocity.initial_state(), pos)

    def _to_world(self, v_body: FloatArray, psi: FloatArray) -> FloatArray:
        v_w = v_body.copy()
        v_w[..., :2] = rotate_yaw(v_body[..., :2], psi)  # body -> world by the measured yaw, G_R_B in Eq. (9)
        return v_w

    def step(self, state: AdmittanceState, u: ArrayLike) -> tuple[AdmittanceState, FloatArray]:
        """One sample: ``u`` (5,) -> ``y`` (8,) (see module docstring)."""
        ua = np.asarray(u, dtype=float)
        w = deadzone(ua[:4], self.deadzone)
        sv, v_body = self.velocity.step(state.velocity, w)  # Eq. (5): 1/(M s + D)
        v_w = self._to_world(v_body, ua[4])
        sp, ref = self.position.step(state.position, v_w)  # Eq. (5): 1/s
        return AdmittanceState(sv, sp), np.concatenate([ref, v_w])

    def run(self, u: ArrayLike, state: AdmittanceState | None = None) -> FloatArray:
        """Whole record: ``u`` (N, 5) -> ``y`` (N, 8)."""
        return self.run_with_state(u, state)[0]

    def run_with_state(self, u: ArrayLike, state: AdmittanceState | None = None) -> tuple[FloatArray, AdmittanceState]:
        """Like :meth:`run`, and the final state, so that a record can be run in pieces."""
        ua = np.asarray(u, dtype=float)
        s0 = self.initial_state() if state is None else state
        w = deadzone(ua[:, :4], self.deadzone)
        v_body, sv = self.velocity.run_with_state(w, s0.velocity)  # Eq. (5): 1/(M s + D)
        v_w = self._to_world(v_body, ua[:, 4])
        ref, sp = self.position.run_with_state(v_w, s0.position)  # Eq. (5): 1/s
        return np.concatenate([ref, v_w], axis=1), AdmittanceState(sv, sp)
