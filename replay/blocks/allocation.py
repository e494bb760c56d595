"""Control allocation for 4 rotors + 4 tilt servos (X frame), vectorized over N samples.

Geometry (body FRD, see :class:`replay.params.RotorGeometry`): rotor i at ``p_i = r_arm (cos a_i, sin a_i, 0)``;
its servo tilts the thrust about the arm axis, thrust direction ``d_i = -cos(theta_i) e_z + sin(theta_i) t_i``,
``t_i = (-sin a_i, cos a_i, 0)``; drag torque ``spin_i xi F_i d_i``. The rotor sits ``l_servo`` from the servo axis
*along* the thrust line, so that offset adds no moment (``d_i x d_i = 0``).

Variable substitution: ``u_i = (F_i sin theta_i, F_i cos theta_i)`` makes the wrench linear, ``W = A u`` with a
constant 6x8 ``A``; the inverse map is ``u = pinv(A) W`` (minimum-norm), ``F_i = |u_i|``,
``theta_i = atan2(u_i,1, u_i,2)``. Wrenches are ``(F_x, F_y, F_z, T_x, T_y, T_z)`` in N and N m, body FRD, torque
about the body origin (the nominal CoM).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from replay.params import RotorGeometry

__all__ = ["AllocationResult", "Allocator", "allocation_matrix"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
BLOCK_ROWS = 16384  # rows per piece in :meth:`Allocator.applied_wrench`


def allocation_matrix(rotors: RotorGeometry) -> FloatArray:
    """The constant 6x8 matrix ``A`` with ``W = A u``, columns ordered ``(u_1,1, u_1,2, u_2,1, ...)``."""
    A = np.zeros((6, 8))
    e_z = np.array([0.0, 0.0, 1.0])
    for i, (ang, spin) in enumerate(zip(np.deg2rad(rotors.arm_angles_deg), rotors.spin, strict=True)):
        p = rotors.r_arm * np.array([np.cos(ang), np.sin(ang), 0.0])
        t = np.array([-np.sin(ang), np.cos(ang), 0.0])
        for k, direction in enumerate((t, -e_z)):  # d_i = sin(theta) t_i + cos(theta) (-e_z)
            A[:3, 2 * i + k] = direction
            A[3:, 2 * i + k] = np.cross(p, direction) + spin * rotors.xi * direction
    return A


@dataclass(frozen=True)
class AllocationResult:
    """Actuator commands for N samples.

    thrust, tilt : (N, 4) N and rad, after saturation; thrust_raw, tilt_raw : (N, 4) before it;
    thrust_saturated, tilt_saturated : (N, 4) bool per actuator; saturated : (N,) bool, any actuator clipped.
    """

    thrust: FloatArray
    tilt: FloatArray
    thrust_raw: FloatArray
    tilt_raw: FloatArray
    thrust_saturated: BoolArray
    tilt_saturated: BoolArray
    saturated: BoolArray
    sin_tilt: FloatArray
    cos_tilt: FloatArray


@dataclass(frozen=True)
class Allocator:
    """Wrench <-> (F_i, theta_i) with thrust limits ``[thrust_min, thrust_max]`` N and tilt ``+-servo_limit`` rad."""

    A: FloatArray
    A_pinv: FloatArray
    thrust_min: float
    thrust_max: float
    servo_limit: float

    @classmethod
    def from_geometry(cls, rotors: RotorGeometry) -> Allocator:
        A = allocation_matrix(rotors)
        if np.linalg.matrix_rank(A) < 6:
            raise ValueError("rotor geometry cannot produce an arbitrary wrench (rank(A) < 6)")
        return cls(
            A, np.asarray(np.linalg.pinv(A), dtype=float), rotors.thrust_min, rotors.thrust_max, rotors.servo_limit
        )

    def inverse(self, wrench: ArrayLike) -> AllocationResult:
        """Wrench ``(N, 6)`` (or ``(6,)``) N, N m body FRD -> saturated thrusts and tilts ``(N, 4)``."""
        W = np.atleast_2d(np.asarray(wrench, dtype=float))
        u = (W @ self.A_pinv.T).reshape(W.shape[0], 4, 2)  # u = pinv(A) W
        thrust_raw = np.hypot(u[..., 0], u[..., 1])  # F_i = |u_i|
        tilt_raw = np.arctan2(u[..., 0], u[..., 1])  # theta_i = atan2(F sin, F cos)
        thrust = np.clip(thrust_raw, self.thrust_min, self.thrust_max)
        tilt = np.clip(tilt_raw, -self.servo_limit, self.servo_limit)
        ts = thrust != thrust_raw
        ss = tilt != tilt_raw
        exact = ~ss & (thrust_raw > 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            sin_t = np.where(exact, u[..., 0] / thrust_raw, np.sin(tilt))
            cos_t = np.where(exact, u[..., 1] / thrust_raw, np.cos(tilt))
        return AllocationResult(thrust, tilt, thrust_raw, tilt_raw, ts, ss, ts.any(axis=1) | ss.any(axis=1), sin_t,
                                cos_t)

    def applied(self, res: AllocationResult) -> FloatArray:
        """The wrench ``(N, 6)`` N, N m body FRD that ``res`` produces: ``forward(res.thrust, res.tilt)``, with the
        sines and cosines the inverse already knows (equal to rounding)."""
        F = res.thrust
        u = np.stack([F * res.sin_tilt, F * res.cos_tilt], axis=-1).reshape(*F.shape[:-1], 8)
        W: FloatArray = u @ self.A.T  # W = A u
        return W

    def applied_wrench(self, wrench: ArrayLike) -> FloatArray:
        """``applied(inverse(wrench))``: the wrench ``(N, 6)`` N, N m body FRD that the saturated allocation of
        ``wrench`` (N, 6) N, N m body FRD produces. Where every actuator is clearly inside its limits the saturation
        is the identity on ``u`` and the wrench is ``A u`` (no angles needed: equal to rounding, and ~4x faster on a
        long flight); the rows near or past a limit go through :meth:`inverse` and :meth:`applied`."""
        W = np.atleast_2d(np.asarray(wrench, dtype=float))
        out: FloatArray = np.empty_like(W)
        rel = 1e-9  # margin: a row this close to a limit takes the exact route
        lo, hi = (self.thrust_min * (1 + rel)) ** 2, (self.thrust_max * (1 - rel)) ** 2
        tan_lim = np.tan(self.servo_limit) * (1 - rel)
        for a in range(0, W.shape[0], BLOCK_ROWS):  # in pieces: the temporaries stay in the cache
            Wb = W[a : a + BLOCK_ROWS]
            u = Wb @ self.A_pinv.T  # u = pinv(A) W
            s, c = u[:, 0::2], u[:, 1::2]  # F_i sin theta_i, F_i cos theta_i
            f2 = s * s + c * c  # F_i^2
            inside = (f2 > lo) & (f2 < hi)
            if self.servo_limit < np.pi / 2:  # |theta_i| < limit  <=>  F cos > 0 and |F sin| < tan(limit) F cos
                inside &= (c > 0) & (np.abs(s) < tan_lim * c)
            else:
                inside[:] = False
            ob = out[a : a + BLOCK_ROWS]
            np.matmul(u, self.A.T, out=ob)  # W = A u
            near = ~inside.all(axis=1)
            if near.any():
                ob[near] = self.applied(self.inverse(Wb[near]))
        return out

    def forward(self, thrust: ArrayLike, tilt: ArrayLike) -> FloatArray:
        """Thrusts ``(..., 4)`` N and tilts ``(..., 4)`` rad -> wrench ``(..., 6)`` N, N m body FRD."""
        F = np.asarray(thrust, dtype=float)
        th = np.asarray(tilt, dtype=float)
        u = np.stack([F * np.sin(th), F * np.cos(th)], axis=-1).reshape(*F.shape[:-1], 8)
        w: FloatArray = u @ self.A.T  # W = A u
        return w
