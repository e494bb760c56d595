"""Disturbance observers (paper Sec. III-A, Fig. 3, Eq. 4 and 7).

Sign conventions (body FRD, forces in N, torques in N m about the CoM):

* Eq. (1)-(2): ``m a_spec = F_p + E_f`` where ``a_spec`` is the specific force the IMU measures (kinematic acceleration
  minus gravity, expressed in body FRD: ``(0, 0, -g)`` at rest) and ``F_p`` the propulsion force. So the total
  non-gravity force is estimated through the nominal model as ``m_bar * f_imu``.
* ``E_f_hat = Q_t (m_bar f_imu - F_applied)``: positive along an axis when something pushes the vehicle along that
  axis (a human pushing forward gives ``e_f,x > 0``; cargo weight gives ``e_f,z = +(m - m_bar) g`` once the
  controller hovers with ``F_p,z = -m g``, Eq. 7).
* ``E_t_hat = Q_r (J_bar s omega - T_applied)`` likewise, with ``omega`` the gyro rate (rad/s, body FRD).
* Compensation, Eq. (4): ``F_tilde = F* - E_f_hat``, ``T_tilde = T* - E_t_hat``.

``F_applied`` / ``T_applied`` must be the wrench that produced the sample of ``f_imu`` / ``omega`` being filtered;
in the controller that is the previous sample's allocated (saturated) command, so there is no algebraic loop even
though a Tustin-discretized Q has a direct feed-through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.blocks.lti import LinearFilter, lowpass_tf
from replay.params import LowPass, Params

__all__ = ["RotationalDob", "TranslationalDob", "compensate"]

FloatArray = NDArray[np.float64]


def compensate(command: ArrayLike, estimate: ArrayLike) -> FloatArray:
    """Eq. (4): compensated command ``F_tilde = F* - E_hat`` (any shape, same units and frame as the inputs)."""
    out: FloatArray = np.asarray(command, dtype=float) - np.asarray(estimate, dtype=float)  # Eq. (4)
    return out


def _two_input_channels(gains: list[FloatArray], qs: list[LowPass], differentiate: bool) -> list:  # type: ignore[type-arg]
    """Channel j: ``E_j = Q_j(s) (g_j [s] x_j - w_j)`` with inputs ``[x_0..x_2, w_0..w_2]``."""
    channels = []
    for j, q in enumerate(qs):
        num, den = lowpass_tf(q.cutoff, q.order, q.damping)
        nums: list[FloatArray | None] = [None] * 6
        nominal_inverse = np.polymul(num, [1.0, 0.0]) if differentiate else num  # Q * J_bar s (one proper filter)
        nums[j] = gains[j] * nominal_inverse  # Fig. 3: Q * P_bar^-1 applied to the measurement
        nums[3 + j] = -num  # Fig. 3: - Q * applied command
        channels.append((nums, den))
    return channels


@dataclass(frozen=True)
class _DobBase:
    """What both DOBs share: one linear filter from ``u`` (6) = [measurement (3), applied wrench part (3)], body FRD,
    to the disturbance estimate (3), body FRD; ``step`` and ``run`` use the same coefficients."""

    filter: LinearFilter

    def initial_state(self) -> FloatArray:
        return self.filter.initial_state()

    def step(self, state: FloatArray, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One sample: ``u`` (6,) -> estimate (3,) (N for the force DOB, N m for the torque DOB)."""
        return self.filter.step(state, u)

    def run(self, u: ArrayLike, state: FloatArray | None = None) -> FloatArray:
        """Whole record: ``u`` (N, 6) -> estimates (N, 3)."""
        return self.filter.run(u, state)

    def run_with_state(self, u: ArrayLike, state: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Like :meth:`run`, and the final state, so that a record can be run in pieces."""
        return self.filter.run_with_state(u, state)


@dataclass(frozen=True)
class TranslationalDob(_DobBase):
    """Translational DOB, Fig. 3(a): nominal plant ``1/m_bar`` from the IMU specific force.

    ``Q_t = diag(Q_t^h, Q_t^h, Q_t^v)`` (relative degree >= 1), discretized with ``params.loop.discretization`` at
    ``params.loop.dt``. Inputs (columns of ``u``): ``f_imu`` (3) m/s^2 body FRD, ``F_applied`` (3) N body FRD.
    Output: ``E_f_hat`` (3) N body FRD.
    """

    nominal_mass: float

    @classmethod
    def from_params(cls, params: Params) -> TranslationalDob:
        m_bar = params.nominal.mass
        t = params.dob.translational
        channels = _two_input_channels([np.array(m_bar)] * 3, [t.horizontal, t.horizontal, t.vertical], False)
        # Eq. (7) structure: E_f_hat = Q_t (m_bar f_imu - F_applied)
        filt = LinearFilter.from_continuous(channels, params.loop.dt, params.loop.discretization, "translational DOB")
        return cls(nominal_mass=m_bar, filter=filt)

    @staticmethod
    def inputs(f_imu: ArrayLike, force_applied: ArrayLike) -> FloatArray:
        """Pack ``f_imu`` (..., 3) m/s^2 and ``force_applied`` (..., 3) N, both body FRD, into ``u`` (..., 6)."""
        return np.concatenate([np.asarray(f_imu, dtype=float), np.asarray(force_applied, dtype=float)], axis=-1)


@dataclass(frozen=True)
class RotationalDob(_DobBase):
    """Rotational DOB, Fig. 3(b): nominal plant ``1/(J_bar s)`` from the gyro rate.

    ``Q_r = diag(Q_r^r, Q_r^p, Q_r^y)`` has relative degree 2, so ``Q_r J_bar s`` is realised as one strictly proper
    filter (numerator ``J_bar wc^2 s``). Discretized with ``params.loop.discretization`` at ``params.loop.dt``.
    Inputs: ``omega`` (3) rad/s body FRD, ``T_applied`` (3) N m body FRD. Output: ``E_t_hat`` (3) N m body FRD.
    """

    nominal_inertia: FloatArray

    @classmethod
    def from_params(cls, params: Params) -> RotationalDob:
        J_bar = np.asarray(params.nominal.inertia, dtype=float)
        r = params.dob.rotational
        channels = _two_input_channels(list(J_bar), [r.roll, r.pitch, r.yaw], True)
        # E_t_hat = Q_r (J_bar s omega - T_applied), Fig. 3(b)
        filt = LinearFilter.from_continuous(channels, params.loop.dt, params.loop.discretization, "rotational DOB")
        return cls(nominal_inertia=J_bar, filter=filt)

    @staticmethod
    def inputs(omega: ArrayLike, torque_applied: ArrayLike) -> FloatArray:
        """Pack ``omega`` (..., 3) rad/s and ``torque_applied`` (..., 3) N m, body FRD, into ``u`` (..., 6)."""
        return np.concatenate([np.asarray(omega, dtype=float), np.asarray(torque_applied, dtype=float)], axis=-1)
