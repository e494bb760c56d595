"""Frame conversions into world NED / body FRD. Used by the loaders only.

World ENU → NED: (x, y, z)_NED = (y_ENU, x_ENU, −z_ENU). Body FLU → FRD: (x, y, z)_FRD = (x, −y, −z).
Both are proper rotations, so forces, torques, rates and specific forces convert the same way as positions.
An attitude quaternion q (body→world) converts as R_NED_FRD = R_NED_ENU · R_ENU_FLU · R_FLU_FRD.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

WorldFrame = Literal["NED", "ENU"]
BodyFrame = Literal["FRD", "FLU"]

# quaternions (w, x, y, z) of the two fixed rotations
_Q_NED_ENU = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])  # 180° about (x+y)/√2: swaps x,y and flips z
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x


def world_vec(v: NDArray[np.float64], frame: WorldFrame) -> NDArray[np.float64]:
    """v : (N, 3) world vectors in ``frame`` → (N, 3) NED (a new array)."""
    if frame == "NED":
        return np.array(v, dtype=np.float64)
    return np.stack([v[:, 1], v[:, 0], -v[:, 2]], axis=1)


def body_vec(v: NDArray[np.float64], frame: BodyFrame) -> NDArray[np.float64]:
    """v : (N, 3) body vectors in ``frame`` → (N, 3) FRD (a new array)."""
    if frame == "FRD":
        return np.array(v, dtype=np.float64)
    return np.stack([v[:, 0], -v[:, 1], -v[:, 2]], axis=1)


def quat_mul(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """Hamilton product of (N, 4) or (4,) quaternions (w, x, y, z)."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def attitude(q: NDArray[np.float64], world: WorldFrame, body: BodyFrame) -> NDArray[np.float64]:
    """q : (N, 4) (w, x, y, z) body→world in the source frames → (N, 4) body FRD → world NED."""
    out = np.array(q, dtype=np.float64)
    if world == "ENU":
        out = quat_mul(_Q_NED_ENU, out)
    if body == "FLU":
        out = quat_mul(out, _Q_FLU_FRD)
    return out


def euler_zyx_to_quat(roll: NDArray[np.float64], pitch: NDArray[np.float64],
                      yaw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Roll, pitch, yaw (N,) rad (aerospace Z-Y-X sequence, body FRD→world NED) → (N, 4) (w, x, y, z)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=1)


def quat_to_yaw(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N, 4) (w, x, y, z) body→world → yaw (N,) rad of the Z-Y-X sequence."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def rotate(q: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rotate body vectors v (N, 3) by quaternions q (N, 4) body→world → (N, 3) world."""
    qv = np.concatenate([np.zeros((v.shape[0], 1)), v], axis=1)
    conj = q * np.array([1.0, -1.0, -1.0, -1.0])
    return quat_mul(quat_mul(q, qv), conj)[:, 1:]
